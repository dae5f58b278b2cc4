"""`packaging`: the right hand puts an object into a box, the left hand closes its lid."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBJECT_SETS, OBS_OBJECT_POS
from dexdash.sim.tasks.base import Fixture, FreeBody, TableRegion, Task
from dexdash.sim.tasks.objects import TableObject
from dexdash.sim.tasks.phases import CAGE_GRIP, OPEN_HAND, Phase, PhaseExpert, Pose, palm_quat
from dexdash.sim.workcell import TABLE_CENTRE_X_M, TABLE_TOP_Z_M, world_geom_kw

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

OBS_BOX_POS = "box_pos"
OBS_LID_ANGLE = "lid_angle"


@dataclass(frozen=True, kw_only=True)
class Item(TableObject):
    """One object that can be packed, by its `name`."""

    name: str
    mass_kg: float = 0.08


_GEOM = mujoco.mjtGeom
# The objects of the demonstrations, and others of new shapes and sizes, as DexCap
# evaluates packaging on unseen objects.
ITEMS: dict[str, tuple[Item, ...]] = {
    "train": (
        Item.cylinder(0.026, 0.038, name="can", rgba=(0.85, 0.2, 0.55, 1)),
        Item.box((0.024, 0.024, 0.036), name="carton", rgba=(0.95, 0.6, 0.15, 1)),
        Item.box((0.02, 0.03, 0.036), name="block", rgba=(0.3, 0.7, 0.9, 1)),
    ),
    "unseen": (
        Item(
            geom=_GEOM.mjGEOM_CAPSULE,
            size=(0.024, 0.016, 0),
            half_height_m=0.04,  # its radius and half length
            name="capsule",
            rgba=(0.6, 0.85, 0.3, 1),
        ),
        Item.cylinder(0.031, 0.034, name="wide_can", rgba=(0.9, 0.35, 0.3, 1)),
        Item.box((0.032, 0.018, 0.04), name="brick", rgba=(0.95, 0.9, 0.75, 1)),
    ),
}
assert tuple(ITEMS) == OBJECT_SETS


@dataclass
class Packaging(Task):
    """An object of the episode's set goes into a box whose hinged lid is then closed:
    success while the object is inside the box and the lid is shut."""

    name: ClassVar[str] = "packaging"
    description: ClassVar[str] = (
        "The right hand puts an object into a box and the left hand closes the box's lid."
    )
    default_horizon: ClassVar[int] = 300
    failure_tags: ClassVar[tuple[str, ...]] = (*Task.failure_tags, "lid not closed")
    extra_obs_keys: ClassVar[tuple[str, ...]] = (OBS_BOX_POS, OBS_LID_ANGLE)
    object_sets: ClassVar[tuple[str, ...]] = OBJECT_SETS
    objects: str = "train"
    inner_half_m: float = 0.065  # the box's inside, square
    wall_m: float = 0.006
    wall_height_m: float = 0.095
    lid_open_rad: float = 1.9  # 0 is shut; past pi/2 the open lid rests on its stop
    lid_max_rad: float = 2.0
    closed_tol_rad: float = 0.1
    object_region: TableRegion = TableRegion((0.46, 0.55), (-0.21, -0.13), (-0.4, 0.4))
    box_region: TableRegion = TableRegion((0.47, 0.55), (0.06, 0.12))
    items: tuple[Item, ...] = field(init=False)

    def __post_init__(self) -> None:
        self.items = ITEMS[self.objects]

    @property
    def hinge_y_m(self) -> float:
        """The hinge's offset from the box centre, along y (the box's left wall)."""
        return self.inner_half_m + self.wall_m

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        # userdata[0]: the index of the episode's object, so that the env's state says
        # which object is in play (a replay from `reset_to` observes the right one).
        spec.nuserdata = 1
        for k, item in enumerate(self.items):
            body = spec.worldbody.add_body(name=f"item_{k}", pos=list(self._parking(k, item)))
            body.add_freejoint(name=f"item_{k}_joint")
            body.add_geom(name=f"item_{k}_{item.name}", **item.geom_kw())
        self._add_box(spec)

    def _add_box(self, spec: mujoco.MjSpec) -> None:
        box = spec.worldbody.add_body(name="package", pos=[0.5, 0.1, TABLE_TOP_Z_M], mocap=True)
        colour = [0.72, 0.55, 0.36, 1]
        half, wall, height = self.inner_half_m, self.wall_m, self.wall_height_m
        outer = half + wall
        box.add_geom(
            type=_GEOM.mjGEOM_BOX, pos=[0, 0, 0.003], size=[outer, outer, 0.003],
            **world_geom_kw(colour),
        )  # fmt: skip
        for axis in (0, 1):
            for sign in (-1.0, 1.0):
                pos = [0.0, 0.0, height / 2]
                pos[axis] = sign * (half + wall / 2)
                size = [outer, outer, height / 2]
                size[axis] = wall / 2
                box.add_geom(type=_GEOM.mjGEOM_BOX, pos=pos, size=size, **world_geom_kw(colour))
        lid = box.add_body(name="lid", pos=[0, self.hinge_y_m, height])
        lid.add_joint(
            name="lid_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[-1, 0, 0],
            range=[0, self.lid_max_rad],
            damping=0.01,
        )
        lid.add_geom(
            name="lid_geom",
            type=_GEOM.mjGEOM_BOX,
            pos=[0, -outer, 0.004],
            size=[outer + 0.003, outer, 0.004],
            mass=0.05,
            **world_geom_kw([0.8, 0.63, 0.42, 1]),
        )

    def _parking(self, k: int, item: Item) -> tuple[float, float, float]:
        """Where the objects not in play wait: on the floor under the table's back half,
        which hides them from the fixed cameras."""
        return (TABLE_CENTRE_X_M - 0.3, -0.3 + 0.15 * k, item.half_height_m)

    def bind(self, model: mujoco.MjModel) -> None:
        self._items = [FreeBody.bind(model, f"item_{k}_joint") for k in range(len(self.items))]
        self._box = Fixture.bind(model, "package")
        self._lid_adr = int(model.joint("lid_hinge").qposadr[0])

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        active = int(rng.integers(len(self.items)))
        data.userdata[0] = active
        for k, (body, item) in enumerate(zip(self._items, self.items, strict=True)):
            body.place(data, self._parking(k, item), yaw_rad=0.0)
        item = self.items[active]
        self._items[active].place_at_random(data, rng, self.object_region, item.rest_z_m)
        self._box.place_at_random(data, rng, self.box_region)
        data.qpos[self._lid_adr] = self.lid_open_rad

    def active(self, data: mujoco.MjData) -> int:
        """The index in `items` of the episode's object."""
        return int(data.userdata[0])

    def item(self, data: mujoco.MjData) -> Item:
        """The episode's object."""
        return self.items[self.active(data)]

    def item_body(self, data: mujoco.MjData) -> FreeBody:
        """The episode's object's free joint."""
        return self._items[self.active(data)]

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            **self.item_body(data).obs(data),
            OBS_BOX_POS: self._box.pos(data).copy(),
            OBS_LID_ANGLE: data.qpos[self._lid_adr : self._lid_adr + 1].copy(),
        }

    def is_success(self, data: mujoco.MjData) -> bool:
        obj = self.item_body(data).pos(data)
        box = self._box.pos(data)
        inside = bool(np.all(np.abs(obj[:2] - box[:2]) < self.inner_half_m))
        below_rim = obj[2] < box[2] + self.wall_height_m
        shut = data.qpos[self._lid_adr] < self.closed_tol_rad
        return bool(inside and below_rim and shut)

    def expert(self, env: BimanualEnv) -> PackagingExpert:
        return PackagingExpert(env, self)


class PackagingExpert(PhaseExpert[Packaging]):
    """The right hand cages the object from above, carries it over the box and lets it
    drop in, then leaves; the left palm pushes the open lid past upright and it falls
    shut, then presses it down."""

    far_side_m = 0.055  # where the object's far side goes, along the fingers from the palm
    depth_m = 0.01  # palm face below the object's top
    lift_m = 0.16

    def plan(self) -> list[Phase]:
        task = self.task
        obs = task.object_obs(self.env.data)
        obj, box = obs[OBS_OBJECT_POS], obs[OBS_BOX_POS]
        y = np.array([0.0, 1.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        right_q = palm_quat(y, -z)  # fingers along +y, face down
        left_q = palm_quat(-z, -y)  # fingers down
        left_park = self.held_poses()[1]

        item = task.item(self.env.data)
        top = obj + z * (item.half_height_m - self.depth_m)
        half_y = item.size[0] if item.geom != _GEOM.mjGEOM_BOX else item.size[1]
        offset = -y * (self.far_side_m - half_y)
        grasp = top + offset
        rim_z = box[2] + task.wall_height_m
        over_box = np.array([box[0], box[1], rim_z + 2 * item.half_height_m + 0.05])
        over_box = over_box + offset
        drop = over_box - z * 0.02
        hinge = box + np.array([0.0, task.hinge_y_m, task.wall_height_m])
        push_from = hinge + np.array([0.0, 0.17, 0.15])
        push_to = hinge + np.array([0.0, -0.03, 0.15])

        def both(right: Pose, left: Pose) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (right, left)

        def r(point: np.ndarray) -> Pose:
            return Pose(point, right_q)

        def left(point: np.ndarray) -> Pose:
            return Pose(point, left_q)

        grip = CAGE_GRIP
        right_out = r(grasp + z * 0.2)
        return [
            Phase(24, both(r(grasp + z * 0.1), left_park), OPEN_HAND, OPEN_HAND),
            Phase(16, both(r(grasp), left_park), OPEN_HAND, OPEN_HAND),
            Phase(12, both(r(grasp), left_park), grip, OPEN_HAND),
            Phase(22, both(r(grasp + z * self.lift_m), left_park), grip, OPEN_HAND),
            Phase(30, both(r(over_box), left(push_from + z * 0.05)), grip, OPEN_HAND),
            Phase(12, both(r(drop), left(push_from)), grip, OPEN_HAND),
            Phase(10, both(r(drop), left(push_from)), OPEN_HAND, OPEN_HAND),
            Phase(20, both(right_out, left(push_from)), OPEN_HAND, OPEN_HAND),
            Phase(32, both(right_out, left(push_to)), OPEN_HAND, OPEN_HAND),
            Phase(1000, both(right_out, left(push_to + z * 0.15)), OPEN_HAND, OPEN_HAND),
        ]
