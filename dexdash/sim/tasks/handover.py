"""`handover`: the right hand picks a can up and hands it to the left hand."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS
from dexdash.sim.tasks.base import FreeBody, TableRegion, Task
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import (
    CAGE_GRIP,
    OPEN_HAND,
    Phase,
    PhaseExpert,
    Pose,
    palm_down_quat,
    palm_quat,
)
from dexdash.sim.workcell import TABLE_TOP_Z_M

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv


@dataclass
class Handover(Task):
    """The can passes from the right hand to the left and is held clear of the table.

    Success, from the contacts of the present state and the can's position: the can
    touches a geom of the left hand (its palm or fingers), touches no geom of the right arm
    or hand and none of the world body's (table, floor), and its centre is at least
    `held_height_m` above the table top.
    """

    name: ClassVar[str] = "handover"
    description: ClassVar[str] = (
        "The right hand picks up a can and hands it to the left hand, which holds it up."
    )
    default_horizon: ClassVar[int] = 300
    failure_tags: ClassVar[tuple[str, ...]] = (*Task.failure_tags, "failed handover")
    can: TableObject = TableObject.cylinder(0.028, 0.07, mass_kg=0.12, rgba=(0.95, 0.55, 0.15, 1))
    held_height_m: float = 0.15
    region: TableRegion = TableRegion((0.47, 0.57), (-0.22, -0.12), (-np.pi, np.pi))

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        self.can.add(spec, "can", xy=(0.5, -0.15))

    def bind(self, model: mujoco.MjModel) -> None:
        self._model = model
        self._can = FreeBody.bind(model, "can_joint")
        self._can_geom = int(model.geom("can_geom").id)
        left_palm = int(model.body("left_palm_body").id)
        right_base = int(model.body("right_base").id)
        # The geom ids the success rule reads: the left hand's (palm and fingers), the right
        # arm's and hand's, the world body's (table, floor).
        self.left_hand_geoms = frozenset(_geoms_under(model, left_palm))
        self.right_geoms = frozenset(_geoms_under(model, right_base))
        self.world_geoms = frozenset(np.flatnonzero(model.geom_bodyid == 0).tolist())

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._can.place_at_random(data, rng, self.region, self.can.rest_z_m)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return self._can.obs(data)

    def can_contacts(self, data: mujoco.MjData) -> frozenset[int]:
        """The geoms the can touches in the present state.

        Runs MuJoCo's collision pass (`mj_collision`, which sets `data.contact`) on the
        present geom poses: the contacts a physics step leaves are those of its last
        substep's start, 2 ms old, and a state restored with `reset_to` must be judged as
        it was when it was recorded. The next step computes its contacts afresh.
        """
        mujoco.mj_collision(self._model, data)
        pairs = data.contact.geom[: data.ncon]  # (ncon, 2): each contact's geoms
        touching = pairs[(pairs == self._can_geom).any(axis=1)]
        return frozenset(touching[touching != self._can_geom].tolist())

    def is_success(self, data: mujoco.MjData) -> bool:
        touching = self.can_contacts(data)
        high = self._can.pos(data)[2] >= TABLE_TOP_Z_M + self.held_height_m
        return bool(
            high
            and touching & self.left_hand_geoms
            and not touching & self.right_geoms
            and not touching & self.world_geoms
        )

    def expert(self, env: BimanualEnv) -> HandoverExpert:
        return HandoverExpert(env, self)


def _geoms_under(model: mujoco.MjModel, root: int) -> list[int]:
    """The geoms of body `root` and of every body below it."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[root] = True
    for body in range(root + 1, model.nbody):  # a parent's id is below its children's
        inside[body] = inside[model.body_parentid[body]]
    return np.flatnonzero(inside[model.geom_bodyid]).tolist()


class HandoverExpert(PhaseExpert[Handover]):
    """The right hand cages the can's top (palm down, as `pick_place`'s expert does) and
    carries it to the middle of the table; the left hand comes in from the left side, palm
    facing the can and fingers pointing away from the robot, and wraps its fingers round
    the can; the right hand lets go and moves away."""

    # The right palm site relative to the centre of the can's top: the can's axis is this
    # far ahead of it along the fingers, so the curled fingers hook round the far side.
    axis_ahead_m = 0.03
    lift_m = 0.14
    # Where the can's centre is handed over (world, metres).
    handover_pos_m = np.array([0.52, 0.0, TABLE_TOP_Z_M + 0.26])
    # The left palm site beside the can: its face this far from the can's side, the can's
    # axis this far ahead of it along the fingers (the fingers wrap round its far side).
    wrap_gap_m = 0.005
    wrap_ahead_m = 0.04
    approach_m = 0.08  # the left palm's start, beside its wrap pose

    def plan(self) -> list[Phase]:
        task = self.task
        x = np.array([1.0, 0.0, 0.0])
        y = np.array([0.0, 1.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        top = z * task.can.half_height_m
        can = task.object_obs(self.env.data)[OBS_OBJECT_POS]
        right_q = palm_down_quat(np.pi / 2)  # fingers along +y
        # Palm frame of the left: fingers along +x, the face towards -y (the can).
        left_q = palm_quat(x, -y)
        left_park = self.held_poses()[1]

        grasp = can + top - y * self.axis_ahead_m
        handover_r = self.handover_pos_m + top - y * self.axis_ahead_m
        away_r = handover_r + z * 0.10 - y * 0.12
        wrap_l = self.handover_pos_m + y * (task.can.radius_m + self.wrap_gap_m)
        wrap_l = wrap_l - x * self.wrap_ahead_m
        beside_l = wrap_l + y * self.approach_m

        def at(right: np.ndarray, left: Pose | np.ndarray) -> Callable[[], tuple[Pose, Pose]]:
            left_pose = left if isinstance(left, Pose) else Pose(left, left_q)
            return lambda: (Pose(right, right_q), left_pose)

        grip = CAGE_GRIP
        return [
            Phase(30, at(grasp + z * 0.10, left_park), OPEN_HAND, OPEN_HAND),
            Phase(20, at(grasp, left_park), OPEN_HAND, OPEN_HAND),
            Phase(15, at(grasp, left_park), grip, OPEN_HAND),
            Phase(25, at(grasp + z * self.lift_m, left_park), grip, OPEN_HAND),
            Phase(40, at(handover_r, beside_l), grip, OPEN_HAND),
            Phase(20, at(handover_r, wrap_l), grip, OPEN_HAND),
            Phase(15, at(handover_r, wrap_l), grip, grip),
            Phase(15, at(handover_r, wrap_l), OPEN_HAND, grip),
            Phase(25, at(away_r, wrap_l), OPEN_HAND, grip),
            Phase(1000, at(away_r, wrap_l), OPEN_HAND, grip),
        ]
