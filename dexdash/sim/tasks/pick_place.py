"""`pick_place`: the right hand picks a can and puts it into a bowl."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS
from dexdash.sim.rotations import yaw_quat
from dexdash.sim.tasks.base import Fixture, FreeBody, TableRegion, Task
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import OPEN_HAND, Phase, PhaseExpert, Pose, curled_hand, palm_quat
from dexdash.sim.workcell import TABLE_TOP_Z_M, world_geom_kw

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

OBS_BOWL_POS = "bowl_pos"


@dataclass
class PickPlace(Task):
    """The right hand moves a can into a bowl: success once the can rests inside it."""

    name: ClassVar[str] = "pick_place"
    description: ClassVar[str] = "The right hand picks up a can and puts it into a bowl."
    default_horizon: ClassVar[int] = 300
    failure_tags: ClassVar[tuple[str, ...]] = (*Task.failure_tags, "missed bowl")
    extra_obs_keys: ClassVar[tuple[str, ...]] = (OBS_BOWL_POS,)
    can: TableObject = TableObject.cylinder(0.028, 0.05, mass_kg=0.12, rgba=(0.85, 0.2, 0.55, 1))
    bowl_radius_m: float = 0.095
    bowl_wall_height_m: float = 0.045
    can_region: TableRegion = TableRegion((0.47, 0.57), (-0.22, -0.12), (-np.pi, np.pi))
    bowl_region: TableRegion = TableRegion((0.45, 0.55), (0.02, 0.10))

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        self.can.add(spec, "can", xy=(0.5, -0.15))
        bowl = spec.worldbody.add_body(name="bowl", pos=[0.5, 0.06, TABLE_TOP_Z_M], mocap=True)
        colour = [0.35, 0.75, 0.55, 1]
        bowl.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0, 0, 0.004],
            size=[self.bowl_radius_m, 0.004, 0],
            **world_geom_kw(colour),
        )
        n_walls = 16
        wall_half_len = self.bowl_radius_m * np.tan(np.pi / n_walls) * 1.05
        for k in range(n_walls):
            angle = 2 * np.pi * k / n_walls
            bowl.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[
                    self.bowl_radius_m * np.cos(angle),
                    self.bowl_radius_m * np.sin(angle),
                    self.bowl_wall_height_m / 2,
                ],
                quat=list(yaw_quat(angle)),
                size=[0.006, wall_half_len, self.bowl_wall_height_m / 2],
                **world_geom_kw(colour),
            )

    def bind(self, model: mujoco.MjModel) -> None:
        self._can = FreeBody.bind(model, "can_joint")
        self._bowl = Fixture.bind(model, "bowl")

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._can.place_at_random(data, rng, self.can_region, self.can.rest_z_m)
        self._bowl.place_at_random(data, rng, self.bowl_region)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {**self._can.obs(data), OBS_BOWL_POS: self._bowl.pos(data).copy()}

    def is_success(self, data: mujoco.MjData) -> bool:
        can = self._can.pos(data)
        bowl = self._bowl.pos(data)
        inside = np.linalg.norm(can[:2] - bowl[:2]) < self.bowl_radius_m - self.can.radius_m
        low = can[2] < self.can.rest_z_m + 0.03
        return bool(inside and low)

    def expert(self, env: BimanualEnv) -> PickPlaceExpert:
        return PickPlaceExpert(env, self)


class PickPlaceExpert(PhaseExpert[PickPlace]):
    """The right hand comes down over the can, palm down and fingers pointing at the bowl,
    cages it between the curled fingers and the thumb, carries it over the bowl, lets go."""

    # Finger curl (MCP, PIP, DIP) and thumb joints 12-15 of the grip, radians.
    grip = (1.0, 1.2, 1.2, (1.8, 0.0, 0.8, 0.8))
    # The palm site relative to the centre of the can's top: the curled fingers hook round
    # the can's far side and the thumb closes its near side.
    grasp_offset_m = np.array([0.0, -0.03, 0.0])
    lift_m = 0.14

    def plan(self) -> list[Phase]:
        task = self.task
        obs = task.object_obs(self.env.data)
        can, bowl = obs[OBS_OBJECT_POS], obs[OBS_BOWL_POS]
        y = np.array([0.0, 1.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        # Palm frame: fingers along +y (towards the bowl), palm face down.
        right_q = palm_quat(y, -z)
        left = self.held_poses()[1]

        def right_at(point: np.ndarray) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (Pose(point, right_q), left)

        can_top = can + z * task.can.half_height_m
        grasp = can_top + self.grasp_offset_m
        above = grasp + z * 0.10
        lifted = grasp + z * self.lift_m
        bowl_top = bowl + z * (2 * task.can.half_height_m + 0.03)
        over_bowl = bowl_top + self.grasp_offset_m + z * (self.lift_m - 0.02)
        place = bowl_top + self.grasp_offset_m
        mcp, pip, dip, thumb = self.grip
        grip = curled_hand(mcp, pip, dip, thumb)
        return [
            Phase(30, right_at(above), OPEN_HAND, OPEN_HAND),
            Phase(20, right_at(grasp), OPEN_HAND, OPEN_HAND),
            Phase(15, right_at(grasp), grip, OPEN_HAND),
            Phase(25, right_at(lifted), grip, OPEN_HAND),
            Phase(35, right_at(over_bowl), grip, OPEN_HAND),
            Phase(20, right_at(place), grip, OPEN_HAND),
            Phase(15, right_at(place), OPEN_HAND, OPEN_HAND),
            Phase(1000, right_at(place + z * 0.12), OPEN_HAND, OPEN_HAND),
        ]
