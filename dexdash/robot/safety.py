"""The limits a robot agent enforces on every command, whatever its client sends.

Per arm: the commanded palm position is clamped into a workspace box (world frame), and the
palm may move at most `max_eef_speed_m_s` (and turn at most `max_eef_rot_speed_rad_s`) per
control period from the previous command the agent sent; per hand, the joint targets are
clamped to the LEAP joint ranges. Commands are in the `radians` hand convention (the agent
converts the client's convention first). Every clamp is counted and reported.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.contract import (
    ACTION_DIM,
    HAND_DOF,
    LEFT_HAND_SLICE,
    LEFT_POS_SLICE,
    LEFT_QUAT_SLICE,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
    RIGHT_QUAT_SLICE,
    SIDES,
)

POS_SLICES = {"right": RIGHT_POS_SLICE, "left": LEFT_POS_SLICE}
QUAT_SLICES = {"right": RIGHT_QUAT_SLICE, "left": LEFT_QUAT_SLICE}
HAND_SLICES = {"right": RIGHT_HAND_SLICE, "left": LEFT_HAND_SLICE}

DEFAULT_MAX_EEF_SPEED_M_S = 0.5
DEFAULT_MAX_EEF_ROT_SPEED_RAD_S = 2.0


def _vec(name: str, value: Any, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (size,) or not np.isfinite(array).all():
        raise ValueError(f"{name} must be {size} finite numbers; got {value!r}")
    return array


@dataclass(frozen=True)
class ArmLimits:
    """One arm's workspace box (world frame, metres) and hand joint ranges (radians)."""

    workspace_lo_m: np.ndarray
    workspace_hi_m: np.ndarray
    hand_lo_rad: np.ndarray
    hand_hi_rad: np.ndarray

    def __post_init__(self) -> None:
        for name, size in (
            ("workspace_lo_m", 3),
            ("workspace_hi_m", 3),
            ("hand_lo_rad", HAND_DOF),
            ("hand_hi_rad", HAND_DOF),
        ):
            object.__setattr__(self, name, _vec(name, getattr(self, name), size))
        if np.any(self.workspace_lo_m > self.workspace_hi_m):
            raise ValueError(
                f"workspace_lo_m {self.workspace_lo_m} exceeds workspace_hi_m "
                f"{self.workspace_hi_m} on some axis"
            )
        if np.any(self.hand_lo_rad > self.hand_hi_rad):
            raise ValueError("hand_lo_rad exceeds hand_hi_rad for some joint")


def _default_arm(side: str) -> ArmLimits:
    from dexdash.sim import robot
    from dexdash.sim.bimanual_env import WORKSPACE_HI_M, WORKSPACE_LO_M

    ranges = {hb.joint: hb.joint_range for hb in robot.hand_bodies(side)}
    lo, hi = np.array([ranges[k] for k in range(HAND_DOF)]).T
    return ArmLimits(WORKSPACE_LO_M.copy(), WORKSPACE_HI_M.copy(), lo, hi)


@dataclass(frozen=True)
class SafetyLimits:
    """Both arms' limits and the end-effector speed limits.

    The defaults are the simulator's: its workspace box and the LEAP model's joint ranges.
    """

    arms: Mapping[str, ArmLimits] = field(
        default_factory=lambda: {s: _default_arm(s) for s in SIDES}
    )
    max_eef_speed_m_s: float = DEFAULT_MAX_EEF_SPEED_M_S
    max_eef_rot_speed_rad_s: float = DEFAULT_MAX_EEF_ROT_SPEED_RAD_S

    def __post_init__(self) -> None:
        if sorted(self.arms) != sorted(SIDES):
            raise ValueError(
                f"limits need one entry per arm ({', '.join(SIDES)}); got {sorted(self.arms)}"
            )
        for name in ("max_eef_speed_m_s", "max_eef_rot_speed_rad_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a number > 0; got {value!r}")

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SafetyLimits:
        """Limits from JSON: `{"max_eef_speed_m_s": .., "max_eef_rot_speed_rad_s": ..,
        "right": {"workspace_lo_m": [x, y, z], ...}, "left": {...}}`; keys left out keep
        the defaults."""
        known = {"max_eef_speed_m_s", "max_eef_rot_speed_rad_s", *SIDES}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown limit keys {unknown}; valid: {', '.join(sorted(known))}")
        arms = {}
        for side in SIDES:
            base = _default_arm(side)
            given = dict(data.get(side, {}))
            bad = sorted(set(given) - set(ArmLimits.__dataclass_fields__))
            if bad:
                raise ValueError(
                    f"unknown {side} arm limit keys {bad}; valid: "
                    f"{', '.join(ArmLimits.__dataclass_fields__)}"
                )
            arms[side] = ArmLimits(**{**base.__dict__, **given})
        speeds = {
            k: float(data[k]) for k in ("max_eef_speed_m_s", "max_eef_rot_speed_rad_s") if k in data
        }
        return cls(arms=arms, **speeds)

    @classmethod
    def from_file(cls, path: str) -> SafetyLimits:
        with open(path) as f:
            return cls.from_json(json.load(f))

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "max_eef_speed_m_s": self.max_eef_speed_m_s,
            "max_eef_rot_speed_rad_s": self.max_eef_rot_speed_rad_s,
        }
        for side, arm in self.arms.items():
            out[side] = {k: v.tolist() for k, v in arm.__dict__.items()}
        return out


@dataclass(frozen=True)
class Clamps:
    """What one command's safety filter changed: coordinates clamped to the workspace, arms
    slowed to the speed limit, hand joints clamped to their ranges."""

    workspace: int = 0
    speed: int = 0
    hand: int = 0

    @property
    def total(self) -> int:
        return self.workspace + self.speed + self.hand

    def to_json(self) -> dict[str, int]:
        return {"workspace": self.workspace, "speed": self.speed, "hand": self.hand}


def _unit(quat: np.ndarray) -> np.ndarray:
    quat = quat / np.linalg.norm(quat)
    return quat if quat[0] >= 0 else -quat


def limit_rotation(
    q_from: np.ndarray, q_to: np.ndarray, max_angle_rad: float
) -> tuple[np.ndarray, bool]:
    """`q_to`, or the rotation `max_angle_rad` from `q_from` towards it when it is further;
    also whether it was limited. Unit wxyz quaternions."""
    from dexdash.sim.rotations import slerp

    dot = abs(float(np.dot(q_from, q_to)))
    angle = 2.0 * math.acos(min(1.0, dot))
    if angle <= max_angle_rad:
        return q_to, False
    return _unit(slerp(q_from, q_to, max_angle_rad / angle)), True


class SafetyFilter:
    """Clamps commands to `limits`, with speeds measured from the previous command.

    `reset(command)` sets the reference (the robot's measured hold command after a reset or
    a hold); `apply(command)` returns the safe command, which becomes the next reference.
    """

    def __init__(self, limits: SafetyLimits, *, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0; got {period_s!r}")
        self.limits = limits
        self.max_step_m = limits.max_eef_speed_m_s * period_s
        self.max_turn_rad = limits.max_eef_rot_speed_rad_s * period_s
        self._reference: np.ndarray | None = None

    def reset(self, command: np.ndarray) -> None:
        self._reference = np.array(command, dtype=np.float64)

    def apply(self, command: np.ndarray) -> tuple[np.ndarray, Clamps]:
        cmd = np.array(command, dtype=np.float64)
        if cmd.shape != (ACTION_DIM,):
            raise ValueError(f"a command has shape ({ACTION_DIM},); got {cmd.shape}")
        # Without a reference (no reset yet) only the positional limits apply.
        ref = self._reference
        n_ws = n_speed = n_hand = 0
        for side in SIDES:
            arm = self.limits.arms[side]
            ps, qs, hs = POS_SLICES[side], QUAT_SLICES[side], HAND_SLICES[side]
            target = np.clip(cmd[ps], arm.workspace_lo_m, arm.workspace_hi_m)
            n_ws += int(np.count_nonzero(target != cmd[ps]))
            slowed = turned = False
            quat = _unit(cmd[qs])
            if ref is not None:
                step = target - ref[ps]
                dist = float(np.linalg.norm(step))
                slowed = dist > self.max_step_m
                if slowed:
                    target = ref[ps] + step * (self.max_step_m / dist)
                quat, turned = limit_rotation(_unit(ref[qs]), quat, self.max_turn_rad)
            # A reference outside the box (a robot placed there by hand) must not let the
            # speed limit carry the command out of it.
            cmd[ps] = np.clip(target, arm.workspace_lo_m, arm.workspace_hi_m)
            cmd[qs] = quat
            n_speed += int(slowed or turned)
            hand = np.clip(cmd[hs], arm.hand_lo_rad, arm.hand_hi_rad)
            n_hand += int(np.count_nonzero(hand != cmd[hs]))
            cmd[hs] = hand
        self._reference = cmd.copy()
        return cmd, Clamps(workspace=n_ws, speed=n_speed, hand=n_hand)
