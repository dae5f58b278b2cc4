"""What the scripted experts share: the hand shapes they set, and `PhaseExpert`, an expert
written as a sequence of timed phases.

Each phase moves the palms from where the previous one left them to a target pose (linear
in position, slerp in orientation) and sets the hand joints. Targets are computed from the
object poses the expert reads from the simulator when the phase starts, so the script
adapts to each sampled initial state.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, TypeVar

import numpy as np

from dexdash import contract
from dexdash.sim import hand
from dexdash.sim.rotations import mat_to_quat, slerp

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

_T = TypeVar("_T")  # the task an expert solves

# The action's (position, quaternion) slices of the right palm, then the left; its hands'.
PALM_SLICES = (
    (contract.RIGHT_POS_SLICE, contract.RIGHT_QUAT_SLICE),
    (contract.LEFT_POS_SLICE, contract.LEFT_QUAT_SLICE),
)
HAND_SLICES = (contract.RIGHT_HAND_SLICE, contract.LEFT_HAND_SLICE)
OPEN_HAND = np.zeros(16)


def curled_hand(
    mcp: float, pip: float, dip: float, thumb: tuple[float, float, float, float]
) -> np.ndarray:
    """Joint angles of a hand whose three fingers share one curl, plus a thumb pose."""
    q = np.zeros(16)
    for base in (0, 4, 8):
        q[base + 1], q[base + 2], q[base + 3] = mcp, pip, dip
    q[12:16] = thumb
    return q


# Fingers and thumb curled round an object of 5-7 cm under the palm: it is caged between the
# curled fingers and the thumb (radians: MCP, PIP, DIP of each finger, then thumb 12-15).
CAGE_GRIP = curled_hand(1.0, 1.2, 1.2, (1.8, 0.0, 0.8, 0.8))


def palm_quat(fingers: np.ndarray, face: np.ndarray) -> np.ndarray:
    """The palm orientation (wxyz) whose fingers point along `fingers` and whose face looks
    along `face` (world unit vectors, at right angles): the palm frame's x and z."""
    return mat_to_quat(np.column_stack([fingers, np.cross(face, fingers), face]))


def palm_down_quat(fingers_yaw_rad: float) -> np.ndarray:
    """The palm orientation (wxyz) with the face down and the fingers pointing along the
    horizontal direction at `fingers_yaw_rad` about the world z (0: along +x)."""
    fingers = np.array([np.cos(fingers_yaw_rad), np.sin(fingers_yaw_rad), 0.0])
    return palm_quat(fingers, np.array([0.0, 0.0, -1.0]))


@dataclass(frozen=True)
class Pose:
    pos: np.ndarray
    quat: np.ndarray


@dataclass(frozen=True)
class Phase:
    """Move to the poses `targets()` returns over `steps` control steps, with these hands."""

    steps: int
    targets: Callable[[], tuple[Pose, Pose]]  # (right, left)
    right_hand: np.ndarray  # 16 joint angles (radians), hardware order
    left_hand: np.ndarray


class PhaseExpert(abc.ABC, Generic[_T]):
    """Runs the phase list `plan()` makes at the start of each episode against a live env,
    for its `task` (the subclass names the task's type: `PhaseExpert[PickPlace]`)."""

    def __init__(self, env: BimanualEnv, task: _T) -> None:
        self.env = env
        self.task = task
        self._phases: list[Phase] = []

    @abc.abstractmethod
    def plan(self) -> list[Phase]:
        """The episode's phases, from the state after `env.reset()`."""

    def held_poses(self) -> tuple[Pose, Pose]:
        """The right and left palm poses that hold the arms where they are now."""
        held = self.env.hold_action()
        right, left = (Pose(held[pos_sl], held[quat_sl]) for pos_sl, quat_sl in PALM_SLICES)
        return right, left

    def start_episode(self) -> None:
        self._phases = self.plan()
        self._phase_idx = -1
        self._phase_t = 0
        self._from = self.held_poses()
        self._to = self._from
        self._hands = (OPEN_HAND, OPEN_HAND)

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        if self._phase_idx < 0 or (
            self._phase_t >= self._phases[self._phase_idx].steps
            and self._phase_idx + 1 < len(self._phases)
        ):
            self._phase_idx += 1
            self._phase_t = 0
            phase = self._phases[self._phase_idx]
            self._from = self._to
            self._to = phase.targets()
            self._hands = (phase.right_hand, phase.left_hand)
        phase = self._phases[self._phase_idx]
        self._phase_t += 1
        s = min(1.0, self._phase_t / phase.steps)
        s = s * s * (3 - 2 * s)  # smoothstep: no jerk at phase boundaries
        action = np.empty(contract.ACTION_DIM)
        for k, (pos_sl, quat_sl) in enumerate(PALM_SLICES):
            action[pos_sl] = (1 - s) * self._from[k].pos + s * self._to[k].pos
            action[quat_sl] = slerp(self._from[k].quat, self._to[k].quat, s)
            action[HAND_SLICES[k]] = hand.from_sim(self._hands[k], self.env.hand_convention)
        return action
