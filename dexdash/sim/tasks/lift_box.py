"""`lift_box`: both palms squeeze a box too wide for one hand and lift it together."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import ACTION_DIM, OBS_EEF_POS, OBS_EEF_QUAT, OBS_OBJECT_POS, OBS_OBJECT_QUAT
from dexdash.sim import hand
from dexdash.sim.rotations import angle_between, slerp, yaw_of
from dexdash.sim.tasks.base import LiftTask, TableRegion
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import HAND_SLICES, PALM_SLICES, curled_hand, palm_quat
from dexdash.sim.workcell import TABLE_TOP_Z_M

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv


@dataclass
class LiftBox(LiftTask):
    """Bimanual lift of a box too wide for one hand: success once it is 10 cm up."""

    body_name: ClassVar[str] = "box"
    name: ClassVar[str] = "lift_box"
    description: ClassVar[str] = "Both palms squeeze a wide box and lift it 10 cm together."
    default_horizon: ClassVar[int] = 200
    box: TableObject = TableObject.box(
        (0.07, 0.16, 0.11), mass_kg=0.4, rgba=(0.93, 0.72, 0.2, 1), friction=(1.2, 0.01, 0.001)
    )
    lift_height_m: float = 0.10
    region: TableRegion = TableRegion((0.48, 0.58), (-0.04, 0.04), (-0.2, 0.2))

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        self.box.add(spec, "box", xy=(0.5, 0))

    @property
    def lifted(self) -> TableObject:
        return self.box

    def expert(self, env: BimanualEnv) -> LiftBoxExpert:
        return LiftBoxExpert(env, self)


class LiftBoxExpert:
    """Palms press the box's two long sides, fingers down, then lift it together.

    Reactive: each action follows from the observation alone (box pose, palm poses), moving
    the palms towards the stage's targets at a capped speed. Demonstrations are then a
    function of what a learned policy sees, which makes them learnable by imitation.
    """

    approach_gap_m = 0.06  # palm face to box side before squeezing
    palm_height_m = TABLE_TOP_Z_M + 0.19  # fingertips end just above the table
    squeeze_m = 0.025  # how far inside the box side the palms are commanded
    contact_m = 0.035  # a palm this close to its box side presses on it
    lift_m = 0.18
    approach_step_m = 0.02  # per control step: 0.4 m/s
    max_turn_rad = 0.1

    def __init__(self, env: BimanualEnv, task: LiftBox) -> None:
        self.half_width_m = task.box.size[1]
        self.rest_z_m = task.box.rest_z_m
        self.hand = hand.from_sim(
            curled_hand(0.2, 0.2, 0.1, (0.0, 0.0, 0.0, 0.0)), env.hand_convention
        )

    def start_episode(self) -> None:
        """Nothing to reset: the expert keeps no state between steps."""

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        centre = obs[OBS_OBJECT_POS]
        yaw = yaw_of(obs[OBS_OBJECT_QUAT])
        x_box = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        y_box = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        # Palm frame: x along the fingers (down), z out of the palm face, towards the box.
        quats = (
            palm_quat(-z, y_box),
            palm_quat(-z, -y_box),
        )
        palms = obs[OBS_EEF_POS].reshape(2, 3)
        palm_quats = obs[OBS_EEF_QUAT].reshape(2, 4)
        signs = (-1.0, 1.0)  # right palm on the box's -y side, left on its +y side
        lateral = [sign * float((p - centre) @ y_box) for sign, p in zip(signs, palms, strict=True)]
        at_height = all(abs(p[2] - self.palm_height_m) < 0.02 for p in palms)
        aligned = all(abs(float((p - centre) @ x_box)) < 0.03 for p in palms) and all(
            angle_between(q, t) < 0.15 for q, t in zip(palm_quats, quats, strict=True)
        )
        gripping = all(d < self.half_width_m + self.contact_m for d in lateral)
        lifted = centre[2] > self.rest_z_m + 0.015
        lifting = lifted or (gripping and at_height and aligned)
        squeezing = lifting or (at_height and aligned)
        offset = -self.squeeze_m if squeezing else self.approach_gap_m
        action = np.empty(ACTION_DIM)
        for k, ((pos_sl, quat_sl), sign) in enumerate(zip(PALM_SLICES, signs, strict=True)):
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
            angle = angle_between(palm_quats[k], quats[k])
            frac = 1.0 if angle <= self.max_turn_rad else self.max_turn_rad / angle
            action[quat_sl] = slerp(palm_quats[k], quats[k], frac)
        for hand_sl in HAND_SLICES:
            action[hand_sl] = self.hand
        return action
