"""`wipe_plate`: the left hand lifts a plate off its rack, the right hand wipes it with a
sponge.

The coverage measure: the plate's marked area is the disc of radius `marked_radius_m`
on its top face, divided into the cells of a `cell_m` grid (in the plate's own frame)
whose centres lie in the disc. After each control step (`Task.after_step`), while the
sponge touches the plate, every cell whose centre lies within `footprint_m` of the
sponge's centre (projected onto the plate's face) is wiped; coverage = wiped cells /
cells. The wiped cells live in `data.userdata`, so they are part of the env's state.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS, RIGHT_POS_SLICE
from dexdash.sim.rotations import mat_to_quat, yaw_quat
from dexdash.sim.tasks.base import FreeBody, TableRegion, Task
from dexdash.sim.tasks.phases import CAGE_GRIP, OPEN_HAND, Phase, PhaseExpert, Pose, curled_hand
from dexdash.sim.workcell import TABLE_TOP_Z_M, world_geom_kw

if TYPE_CHECKING:
    from dexdash.sim.bimanual_env import BimanualEnv

OBS_SPONGE_POS = "sponge_pos"
OBS_WIPE_COVERAGE = "wipe_coverage"
# The direction the left hand slides in under the plate, palm up (the rack's rails run
# along it): the left arm reaches this palm-up pose without strain.
SLIDE_DIR = np.array([2.0, -1.0, 0.0]) / np.sqrt(5.0)
SLIDE_YAW_RAD = float(np.arctan2(SLIDE_DIR[1], SLIDE_DIR[0]))
# The right palm face down, fingers along +y (as pick_place's grasp).
RIGHT_PALM_DOWN_Q = mat_to_quat(
    np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
)


@dataclass
class WipePlate(Task):
    """The left hand holds a plate off the table while the right hand wipes it with a
    sponge: success once the coverage reaches `coverage_goal` with the plate held."""

    name: ClassVar[str] = "wipe_plate"
    description: ClassVar[str] = (
        "The left hand lifts a plate off its rack and holds it while the right hand wipes it "
        "with a sponge."
    )
    default_horizon: ClassVar[int] = 400
    failure_tags: ClassVar[tuple[str, ...]] = (*Task.failure_tags, "plate not wiped")
    extra_obs_keys: ClassVar[tuple[str, ...]] = (OBS_SPONGE_POS, OBS_WIPE_COVERAGE)
    plate_radius_m: float = 0.11
    plate_half_thickness_m: float = 0.006
    plate_mass_kg: float = 0.2
    rack_height_m: float = 0.15  # rail tops above the table
    rail_offset_m: float = 0.09  # each rail's centre beside the plate's centre
    sponge_half_m: tuple[float, float, float] = (0.02, 0.03, 0.04)
    marked_radius_m: float = 0.075
    cell_m: float = 0.015
    footprint_m: float = 0.03  # about the sponge's 4 x 6 cm face
    coverage_goal: float = 0.8
    held_clearance_m: float = 0.03  # above the rack's rails
    plate_region: TableRegion = TableRegion((0.60, 0.66), (0.10, 0.15), (-np.pi, np.pi))
    sponge_region: TableRegion = TableRegion((0.45, 0.54), (-0.22, -0.15), (-0.3, 0.3))

    def __post_init__(self) -> None:
        ticks = np.arange(-self.marked_radius_m, self.marked_radius_m + 1e-9, self.cell_m)
        grid = np.array([(x, y) for x in ticks for y in ticks])
        self.cells = grid[np.linalg.norm(grid, axis=1) <= self.marked_radius_m]

    @property
    def plate_rest_z_m(self) -> float:
        return TABLE_TOP_Z_M + self.rack_height_m + self.plate_half_thickness_m

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        spec.nuserdata = len(self.cells)
        plate = spec.worldbody.add_body(name="plate", pos=[0.5, 0.12, self.plate_rest_z_m])
        plate.add_freejoint(name="plate_joint")
        plate.add_geom(
            name="plate_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[self.plate_radius_m, self.plate_half_thickness_m, 0],
            mass=self.plate_mass_kg,
            # Its friction rules its contacts (priority): a glazed plate, that the sponge
            # slides over without being torn out of the fingers.
            friction=[0.4, 0.01, 0.001],
            priority=1,
            condim=4,
            **world_geom_kw([0.93, 0.93, 0.9, 1]),
        )
        plate.add_geom(  # the marked area, drawn only
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0, 0, self.plate_half_thickness_m],
            size=[self.marked_radius_m, 0.0005, 0],
            rgba=[0.55, 0.75, 0.9, 1],
            contype=0,
            conaffinity=0,
        )
        rack = spec.worldbody.add_body(name="rack", pos=[0.5, 0.12, TABLE_TOP_Z_M], mocap=True)
        rack.quat = list(yaw_quat(SLIDE_YAW_RAD))
        for side in (-1.0, 1.0):
            rack.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0, side * self.rail_offset_m, self.rack_height_m / 2],
                size=[0.06, 0.01, self.rack_height_m / 2],
                **world_geom_kw([0.5, 0.5, 0.55, 1]),
            )
        sponge = spec.worldbody.add_body(name="sponge", pos=[0.5, -0.18, self.sponge_rest_z_m])
        sponge.add_freejoint(name="sponge_joint")
        sponge.add_geom(
            name="sponge_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(self.sponge_half_m),
            mass=0.05,
            friction=[1.5, 0.02, 0.002],
            condim=4,
            **world_geom_kw([0.95, 0.85, 0.25, 1]),
        )

    @property
    def sponge_rest_z_m(self) -> float:
        return TABLE_TOP_Z_M + self.sponge_half_m[2]

    def bind(self, model: mujoco.MjModel) -> None:
        self._plate = FreeBody.bind(model, "plate_joint")
        self._sponge = FreeBody.bind(model, "sponge_joint")
        self._plate_geom = model.geom("plate_geom").id
        self._sponge_geom = model.geom("sponge_geom").id
        self._plate_body = model.body("plate").id
        self._sponge_body = model.body("sponge").id
        self._rack = int(model.body("rack").mocapid[0])
        # The left arm's and hand's geoms: what may hold the plate.
        left = [b for b in range(model.nbody) if model.body(b).name.startswith("left_")]
        self._left_geoms = np.flatnonzero(np.isin(model.geom_bodyid, left))
        self._sponge_geoms = np.array([self._sponge_geom])

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        x, y, yaw = self.plate_region.draw(rng)
        data.mocap_pos[self._rack] = (x, y, TABLE_TOP_Z_M)  # the rack stands under the plate
        self._plate.place(data, (x, y, self.plate_rest_z_m), yaw_rad=yaw)
        self._sponge.place_at_random(data, rng, self.sponge_region, self.sponge_rest_z_m)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            **self._plate.obs(data),
            OBS_SPONGE_POS: self._sponge.pos(data).copy(),
            OBS_WIPE_COVERAGE: np.array([self.coverage(data)]),
        }

    def coverage(self, data: mujoco.MjData) -> float:
        """The fraction of the marked cells wiped so far."""
        return float(np.mean(data.userdata))

    def _touching(self, data: mujoco.MjData, geoms: np.ndarray) -> bool:
        """Whether the plate touches one of `geoms` (ids, none of them the plate's)."""
        pairs = data.contact.geom[: data.ncon]  # (ncon, 2): each contact's geoms
        with_plate = (pairs == self._plate_geom).any(axis=1)
        return bool((with_plate & np.isin(pairs, geoms).any(axis=1)).any())

    def after_step(self, data: mujoco.MjData) -> None:
        if not self._touching(data, self._sponge_geoms):
            return
        rot = data.xmat[self._plate_body].reshape(3, 3)
        local = rot.T @ (data.xpos[self._sponge_body] - data.xpos[self._plate_body])
        near = np.linalg.norm(self.cells - local[:2], axis=1) <= self.footprint_m
        data.userdata[near] = 1.0

    def is_held(self, data: mujoco.MjData) -> bool:
        """Whether the plate is clear of the rack and the table and on the left hand."""
        clear = self._plate.pos(data)[2] > self.plate_rest_z_m + self.held_clearance_m
        return clear and self._touching(data, self._left_geoms)

    def is_success(self, data: mujoco.MjData) -> bool:
        return self.coverage(data) >= self.coverage_goal and self.is_held(data)

    def expert(self, env: BimanualEnv) -> WipePlateExpert:
        return WipePlateExpert(env, self)


class WipePlateExpert(PhaseExpert[WipePlate]):
    """The left palm, face up, slides under the plate between the rack's rails and lifts
    it; the right hand cages the sponge from above and rubs it over the plate's face in
    strokes that cover the marked disc."""

    far_side_m = 0.055  # where the sponge's far side goes, along the fingers
    depth_m = 0.01  # palm face below the sponge's top
    thumb_tucked = (0.3, 0.4, 1.8, 1.8)  # clear of the rails
    hold_pos_m = np.array([0.48, 0.02, TABLE_TOP_Z_M + 0.24])
    press_m = 0.003  # sponge face commanded below the plate's face
    stroke_steps = 18

    def plan(self) -> list[Phase]:
        task = self.task
        data = self.env.data
        plate = task.object_obs(data)[OBS_OBJECT_POS].copy()
        sponge = task._sponge.pos(data).copy()
        y = np.array([0.0, 1.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        palm_y = np.cross(z, SLIDE_DIR)
        left_q = mat_to_quat(np.column_stack([SLIDE_DIR, palm_y, z]))  # palm up

        # Left: under the plate's centre, the hand's middle line under it.
        under = plate - palm_y * 0.02 - z * (task.plate_half_thickness_m + 0.022)
        before = under - SLIDE_DIR * 0.32  # the fingertips short of the rim
        lifted = under + z * 0.06
        hold = self.hold_pos_m
        # Right: the sponge caged from above, as pick_place's can.
        top = sponge + z * (task.sponge_half_m[2] - self.depth_m)
        grasp = top - y * (self.far_side_m - task.sponge_half_m[1])
        grip = CAGE_GRIP
        left_hand = curled_hand(0.0, 0.0, 0.0, self.thumb_tucked)

        def left(point: np.ndarray) -> Pose:
            return Pose(point, left_q)

        def right(point: np.ndarray) -> Pose:
            return Pose(point, RIGHT_PALM_DOWN_Q)

        def both(r: Pose, lp: Pose) -> Callable[[], tuple[Pose, Pose]]:
            return lambda: (r, lp)

        phases = [
            Phase(24, both(right(grasp + z * 0.1), left(before + z * 0.06)), OPEN_HAND, left_hand),
            Phase(16, both(right(grasp), left(before)), OPEN_HAND, left_hand),
            Phase(12, both(right(grasp), left(before)), grip, left_hand),
            Phase(22, both(right(grasp + z * 0.2), left(under)), grip, left_hand),
            Phase(20, both(right(grasp + z * 0.2), left(lifted)), grip, left_hand),
            Phase(25, both(right(hold + np.array([0, -0.1, 0.2])), left(hold)), grip, left_hand),
        ]
        return phases + self._strokes(grip, left(hold), left_hand)

    def _strokes(self, grip: np.ndarray, left: Pose, left_hand: np.ndarray) -> list[Phase]:
        """Strokes across the plate, each aimed from the poses when it starts."""
        task = self.task
        data = self.env.data
        r = task.marked_radius_m
        # The palm's offset from the sponge as the first stroke starts, kept for them all:
        # re-measured, a sponge slipping in the fingers would send the hand after it.
        held: list[np.ndarray] = []

        def aim(u: float, v: float, lift_m: float) -> Callable[[], tuple[Pose, Pose]]:
            def targets() -> tuple[Pose, Pose]:
                plate = task._plate.pos(data)
                if not held:
                    palm = self.env.hold_action()[RIGHT_POS_SLICE]
                    held.append(palm - task._sponge.pos(data))
                face_z = plate[2] + task.plate_half_thickness_m
                goal = np.array([plate[0] + u, plate[1] + v, face_z + task.sponge_half_m[2]])
                goal[2] += lift_m - self.press_m
                return Pose(goal + held[0], RIGHT_PALM_DOWN_Q), left

            return targets

        # Strokes towards the robot's right (-y) only: the sponge is dragged against the
        # curled fingers, never out past the thumb; it is lifted for each return.
        lanes = np.arange(-r + 0.005, r, 0.025)
        phases = []
        for u in lanes:
            half = float(np.sqrt(max(r * r - u * u, 0.0))) + 0.015
            phases.append(Phase(10, aim(u, half, 0.02), grip, left_hand))
            phases.append(Phase(4, aim(u, half, 0.0), grip, left_hand))
            phases.append(Phase(self.stroke_steps, aim(u, -half, 0.0), grip, left_hand))
            phases.append(Phase(4, aim(u, -half, 0.02), grip, left_hand))
        phases.append(Phase(1000, aim(0.0, 0.0, 0.03), grip, left_hand))
        return phases
