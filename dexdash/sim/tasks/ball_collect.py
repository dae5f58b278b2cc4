"""`ball_collect`: the right hand picks a ball up and drops it into a basket."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS
from dexdash.sim.rotations import yaw_of, yaw_quat
from dexdash.sim.tasks.base import Fixture, FreeBody, TableRegion, Task
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import CAGE_GRIP, OPEN_HAND, Phase, PhaseExpert, Pose, palm_down_quat
from dexdash.sim.workcell import TABLE_TOP_Z_M, world_geom_kw

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

OBS_BASKET_POS = "basket_pos"
OBS_BASKET_QUAT = "basket_quat"


@dataclass
class BallCollect(Task):
    """The right hand puts a ball into a square basket: success once the ball's centre is
    inside the basket's walls (at least one ball radius from each inner face, less 2 mm)
    and below the rim."""

    name: ClassVar[str] = "ball_collect"
    description: ClassVar[str] = "The right hand picks up a ball and drops it into a basket."
    default_horizon: ClassVar[int] = 250
    failure_tags: ClassVar[tuple[str, ...]] = (*Task.failure_tags, "missed basket")
    extra_obs_keys: ClassVar[tuple[str, ...]] = (OBS_BASKET_POS, OBS_BASKET_QUAT)
    # Its rolling friction (metres) stops a ball nudged at 0.2 m/s within 3 cm.
    ball: TableObject = TableObject.sphere(
        0.033, mass_kg=0.06, rgba=(0.85, 0.9, 0.2, 1), friction=(1.2, 0.005, 0.002), condim=6
    )
    basket_inner_half_m: float = 0.075
    basket_wall_height_m: float = 0.06
    basket_wall_half_thickness_m: float = 0.005
    ball_region: TableRegion = TableRegion((0.48, 0.58), (-0.22, -0.1))
    basket_region: TableRegion = TableRegion((0.45, 0.55), (0.02, 0.1), (-0.4, 0.4))

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        self.ball.add(spec, "ball", xy=(0.5, -0.15))
        basket = spec.worldbody.add_body(name="basket", pos=[0.5, 0.06, TABLE_TOP_Z_M], mocap=True)
        colour = [0.55, 0.36, 0.22, 1]
        inner, t, h = (
            self.basket_inner_half_m,
            self.basket_wall_half_thickness_m,
            self.basket_wall_height_m,
        )
        basket.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, 0.004],
            size=[inner + 2 * t, inner + 2 * t, 0.004],
            **world_geom_kw(colour),
        )
        for k in range(4):
            angle = k * np.pi / 2
            basket.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[(inner + t) * np.cos(angle), (inner + t) * np.sin(angle), h / 2],
                quat=list(yaw_quat(angle)),
                size=[t, inner + 2 * t, h / 2],
                **world_geom_kw(colour),
            )

    def bind(self, model: mujoco.MjModel) -> None:
        self._ball = FreeBody.bind(model, "ball_joint")
        self._basket = Fixture.bind(model, "basket")

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._ball.place_at_random(data, rng, self.ball_region, self.ball.rest_z_m)
        self._basket.place_at_random(data, rng, self.basket_region)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            **self._ball.obs(data),
            OBS_BASKET_POS: self._basket.pos(data).copy(),
            OBS_BASKET_QUAT: self._basket.quat(data).copy(),
        }

    def is_success(self, data: mujoco.MjData) -> bool:
        ball = self._ball.pos(data)
        offset = ball - self._basket.pos(data)
        yaw = yaw_of(self._basket.quat(data))
        # The ball's centre in the basket's frame.
        local_x = np.cos(yaw) * offset[0] + np.sin(yaw) * offset[1]
        local_y = -np.sin(yaw) * offset[0] + np.cos(yaw) * offset[1]
        limit = self.basket_inner_half_m - self.ball.radius_m + 0.002
        inside = max(abs(local_x), abs(local_y)) < limit
        below_rim = offset[2] < self.basket_wall_height_m
        return bool(inside and below_rim)

    def expert(self, env: BimanualEnv) -> BallCollectExpert:
        return BallCollectExpert(env, self)


class BallCollectExpert(PhaseExpert[BallCollect]):
    """The right hand comes down over the ball, palm down and fingers pointing away from
    the robot (clear of the basket beside the ball), cages it between the curled fingers
    and the thumb, carries it over the basket and lets it drop in. The grasp is aimed where
    the ball is when the hand starts to come down, so a ball nudged on the way is caught."""

    # The palm site relative to the top of the ball: back along the fingers, a little above
    # (a palm pressing on the top would push the ball away).
    grasp_offset_m = np.array([-0.045, 0.0, 0.005])
    lift_m = 0.16
    # How high the ball's bottom is over the rim when the hand opens.
    drop_clearance_m = 0.03

    def plan(self) -> list[Phase]:
        task = self.task
        right_q = palm_down_quat(0.0)  # fingers along +x
        left = self.held_poses()[1]
        z = np.array([0.0, 0.0, 1.0])

        def over_ball() -> np.ndarray:
            """The grasp pose's palm site, over where the ball is now."""
            ball = task.object_obs(self.env.data)[OBS_OBJECT_POS]
            return ball + z * task.ball.radius_m + self.grasp_offset_m

        aimed: list[np.ndarray] = []  # the grasp, fixed when the hand starts to come down

        def aim() -> np.ndarray:
            aimed[:] = [over_ball()]
            return aimed[0]

        def right_at(where: Callable[[], np.ndarray]) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (Pose(where(), right_q), left)

        basket = task.object_obs(self.env.data)[OBS_BASKET_POS]
        rim = z * (task.basket_wall_height_m + self.drop_clearance_m)
        release = basket + rim + z * 2 * task.ball.radius_m + self.grasp_offset_m
        grip = CAGE_GRIP
        return [
            Phase(30, right_at(lambda: over_ball() + z * 0.10), OPEN_HAND, OPEN_HAND),
            Phase(20, right_at(aim), OPEN_HAND, OPEN_HAND),
            Phase(15, right_at(lambda: aimed[0]), grip, OPEN_HAND),
            Phase(25, right_at(lambda: aimed[0] + z * self.lift_m), grip, OPEN_HAND),
            Phase(35, right_at(lambda: release), grip, OPEN_HAND),
            Phase(15, right_at(lambda: release), OPEN_HAND, OPEN_HAND),
            Phase(1000, right_at(lambda: release + z * 0.08), OPEN_HAND, OPEN_HAND),
        ]
