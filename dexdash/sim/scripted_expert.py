"""Scripted experts that solve each task from the simulator state, for demonstrations.

An expert is a sequence of timed phases; each phase moves the palms from where the
previous one left them to a target pose (linear in position, slerp in orientation) and
sets the hand joints. Targets are computed from the object poses the expert reads from the
simulator when the phase starts, so the script adapts to each sampled initial state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dexdash.contract import (
    ACTION_DIM,
    LEFT_HAND_SLICE,
    LEFT_POS_SLICE,
    LEFT_QUAT_SLICE,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    OBS_OBJECT_POS,
    OBS_OBJECT_QUAT,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
    RIGHT_QUAT_SLICE,
)
from dexdash.errors import UnknownNameError
from dexdash.sim import hand, scene
from dexdash.sim.bimanual_env import BimanualEnv


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    """A rotation matrix (columns = frame axes in world) as a wxyz quaternion with w >= 0."""
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(9))
    return quat if quat[0] >= 0 else -quat


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions, the shorter way round."""
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def yaw_of(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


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


class PhaseExpert:
    """Runs a task's phase list against a live env; the Policy protocol of dexdash."""

    def __init__(self, env: BimanualEnv) -> None:
        self.env = env
        self._phases: list[Phase] = []

    def plan(self) -> list[Phase]:
        raise NotImplementedError

    def start_episode(self) -> None:
        self._phases = self.plan()
        self._phase_idx = -1
        self._phase_t = 0
        start = self.env.hold_action()
        self._from = (
            Pose(start[RIGHT_POS_SLICE], start[RIGHT_QUAT_SLICE]),
            Pose(start[LEFT_POS_SLICE], start[LEFT_QUAT_SLICE]),
        )
        self._to = self._from
        self._hands = (OPEN_HAND, OPEN_HAND)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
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
        action = np.empty(ACTION_DIM)
        for k, (pos_sl, quat_sl) in enumerate(
            ((RIGHT_POS_SLICE, RIGHT_QUAT_SLICE), (LEFT_POS_SLICE, LEFT_QUAT_SLICE))
        ):
            action[pos_sl] = (1 - s) * self._from[k].pos + s * self._to[k].pos
            action[quat_sl] = slerp(self._from[k].quat, self._to[k].quat, s)
        conv = self.env.hand_convention
        action[RIGHT_HAND_SLICE] = hand.from_sim(self._hands[0], conv)
        action[LEFT_HAND_SLICE] = hand.from_sim(self._hands[1], conv)
        return action

    def act_batch(self, obs_list: list[dict[str, np.ndarray]]) -> np.ndarray:
        if len(obs_list) != 1:
            raise ValueError("a scripted expert drives one env; batch size must be 1")
        return self(obs_list[0])[None]

    def _object(self) -> tuple[np.ndarray, float]:
        obs = self.env.task.object_obs(self.env.data)
        return obs[OBS_OBJECT_POS].copy(), yaw_of(obs[OBS_OBJECT_QUAT])


class LiftBoxExpert:
    """Palms press the box's two long sides, fingers down, then lift it together.

    Reactive: each action follows from the observation alone (box pose, palm poses), moving
    the palms towards the stage's targets at a capped speed. Demonstrations are then a
    function of what a learned policy sees, which makes them learnable by imitation.
    """

    approach_gap_m = 0.06  # palm face to box side before squeezing
    palm_height_m = scene.TABLE_TOP_Z_M + 0.19  # fingertips end just above the table
    squeeze_m = 0.025  # how far inside the box side the palms are commanded
    contact_m = 0.035  # a palm this close to its box side presses on it
    lift_m = 0.18
    approach_step_m = 0.02  # per control step: 0.4 m/s
    max_turn_rad = 0.1

    def __init__(self, env: BimanualEnv) -> None:
        self.env = env
        task = env.task
        assert isinstance(task, scene.LiftBox)
        self.half_width_m = task.half_size_m[1]
        self.rest_z_m = task.rest_z_m
        self.hand = hand.from_sim(
            curled_hand(0.2, 0.2, 0.1, (0.0, 0.0, 0.0, 0.0)), env.hand_convention
        )

    def start_episode(self) -> None:
        """Nothing to reset: the expert keeps no state between steps."""

    def act_batch(self, obs_list: list[dict[str, np.ndarray]]) -> np.ndarray:
        return np.stack([self(obs) for obs in obs_list])

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        centre = obs[OBS_OBJECT_POS]
        yaw = yaw_of(obs[OBS_OBJECT_QUAT])
        x_box = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        y_box = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        # Palm frame: x along the fingers (down), z out of the palm face, towards the box.
        quats = (
            mat_to_quat(np.column_stack([-z, np.cross(y_box, -z), y_box])),
            mat_to_quat(np.column_stack([-z, np.cross(-y_box, -z), -y_box])),
        )
        palms = obs[OBS_EEF_POS].reshape(2, 3)
        palm_quats = obs[OBS_EEF_QUAT].reshape(2, 4)
        signs = (-1.0, 1.0)  # right palm on the box's -y side, left on its +y side
        lateral = [sign * float((p - centre) @ y_box) for sign, p in zip(signs, palms, strict=True)]
        at_height = all(abs(p[2] - self.palm_height_m) < 0.02 for p in palms)
        aligned = all(abs(float((p - centre) @ x_box)) < 0.03 for p in palms) and all(
            _angle(q, t) < 0.15 for q, t in zip(palm_quats, quats, strict=True)
        )
        gripping = all(d < self.half_width_m + self.contact_m for d in lateral)
        lifted = centre[2] > self.rest_z_m + 0.015
        lifting = lifted or (gripping and at_height and aligned)
        squeezing = lifting or (at_height and aligned)
        offset = -self.squeeze_m if squeezing else self.approach_gap_m
        action = np.empty(ACTION_DIM)
        for k, (pos_sl, quat_sl, sign) in enumerate(
            (
                (RIGHT_POS_SLICE, RIGHT_QUAT_SLICE, -1.0),
                (LEFT_POS_SLICE, LEFT_QUAT_SLICE, 1.0),
            )
        ):
            target = centre + sign * (self.half_width_m + offset) * y_box
            target[2] = self.palm_height_m
            if lifting:
                # Rise while the palms keep pressing inwards.
                target[2] = self.palm_height_m + self.lift_m
            elif not squeezing:
                # Line up beside the box at a capped speed.
                step = target - palms[k]
                norm = float(np.linalg.norm(step))
                if norm > self.approach_step_m:
                    target = palms[k] + step * (self.approach_step_m / norm)
            action[pos_sl] = target
            angle = _angle(palm_quats[k], quats[k])
            frac = 1.0 if angle <= self.max_turn_rad else self.max_turn_rad / angle
            action[quat_sl] = slerp(palm_quats[k], quats[k], frac)
        action[RIGHT_HAND_SLICE] = self.hand
        action[LEFT_HAND_SLICE] = self.hand
        return action


def _angle(q1: np.ndarray, q2: np.ndarray) -> float:
    """The rotation angle (radians) between two unit quaternions."""
    return float(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2))))))


class PickPlaceExpert(PhaseExpert):
    """The right hand comes down over the can, palm down and fingers pointing at the bowl,
    cages it between the curled fingers and the thumb, carries it over the bowl, lets go."""

    # Finger curl (MCP, PIP, DIP) and thumb joints 12-15 of the grip, radians.
    grip = (1.0, 1.2, 1.2, (1.8, 0.0, 0.8, 0.8))
    # The palm site relative to the centre of the can's top: the curled fingers hook round
    # the can's far side and the thumb closes its near side.
    grasp_offset_m = np.array([0.0, -0.03, 0.0])
    lift_m = 0.14

    def plan(self) -> list[Phase]:
        task = self.env.task
        assert isinstance(task, scene.PickPlace)
        can, _ = self._object()
        bowl = task.object_obs(self.env.data)[scene.OBS_BOWL_POS].copy()
        y = np.array([0.0, 1.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        # Palm frame: fingers along +y (towards the bowl), palm face down.
        right_q = mat_to_quat(np.column_stack([y, np.cross(-z, y), -z]))
        park = self.env.hold_action()
        left = Pose(park[LEFT_POS_SLICE], park[LEFT_QUAT_SLICE])

        def right_at(point: np.ndarray) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (Pose(point, right_q), left)

        can_top = can + z * task.can_half_height_m
        grasp = can_top + self.grasp_offset_m
        above = grasp + z * 0.10
        lifted = grasp + z * self.lift_m
        bowl_top = bowl + z * (2 * task.can_half_height_m + 0.03)
        over_bowl = bowl_top + self.grasp_offset_m + z * (self.lift_m - 0.02)
        place = bowl_top + self.grasp_offset_m
        open_h = OPEN_HAND
        mcp, pip, dip, thumb = self.grip
        grip = curled_hand(mcp, pip, dip, thumb)
        return [
            Phase(30, right_at(above), open_h, OPEN_HAND),
            Phase(20, right_at(grasp), open_h, OPEN_HAND),
            Phase(15, right_at(grasp), grip, OPEN_HAND),
            Phase(25, right_at(lifted), grip, OPEN_HAND),
            Phase(35, right_at(over_bowl), grip, OPEN_HAND),
            Phase(20, right_at(place), grip, OPEN_HAND),
            Phase(15, right_at(place), open_h, OPEN_HAND),
            Phase(1000, right_at(place + z * 0.12), open_h, OPEN_HAND),
        ]


EXPERTS: dict[str, type] = {
    scene.LiftBox.name: LiftBoxExpert,
    scene.PickPlace.name: PickPlaceExpert,
}


def make_expert(env: BimanualEnv) -> LiftBoxExpert | PhaseExpert:
    """The scripted expert of `env`'s task; call `start_episode()` after each `reset()`."""
    try:
        return EXPERTS[env.task.name](env)
    except KeyError:
        raise UnknownNameError("task with an expert", env.task.name, EXPERTS) from None
