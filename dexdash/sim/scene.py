"""The workcell (floor, table, lights, cameras) and the tasks evaluated in it.

A task adds its objects to the spec, samples their initial poses from a seeded generator,
reports its object observations and judges success from the simulator state alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import mujoco
import numpy as np

from dexdash.contract import OBS_OBJECT_POS, OBS_OBJECT_QUAT
from dexdash.errors import UnknownNameError
from dexdash.sim import robot

TABLE_TOP_Z_M = 0.75
TABLE_HALF_SIZE_M = (0.55, 0.75, 0.025)
TABLE_CENTRE_X_M = 0.4


def _yaw_quat(yaw_rad: float) -> np.ndarray:
    return np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])


def _world_geom_kw(rgba: Sequence[float], **extra: Any) -> dict[str, Any]:
    return {
        "rgba": list(rgba),
        "contype": robot.WORLD_CONTYPE,
        "conaffinity": robot.WORLD_CONAFFINITY,
        **extra,
    }


def add_workcell(spec: mujoco.MjSpec) -> None:
    """Floor, table, lights and the fixed cameras."""
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 1280
    # Offscreen rendering often runs on a CPU rasteriser (Mesa llvmpipe), where shadow maps,
    # multisampling and floor reflections cost 5-30x a plain frame: none of them here.
    spec.visual.quality.offsamples = 0
    # Capsules, cylinders and spheres are drawn with 16 x 10 facets, not MuJoCo's 28 x 16:
    # no visible difference at camera resolutions, and a 512x512 llvmpipe frame of these
    # 50 round geoms costs about 12 ms of CPU instead of 20.
    spec.visual.quality.numslices = 16
    spec.visual.quality.numstacks = 10
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.22, 0.24, 0.27],
        rgb2=[0.17, 0.19, 0.21],
        width=256,
        height=256,
    )
    spec.add_material(name="floor", textures=["", "grid"], texrepeat=[8, 8])
    spec.add_material(name="matte", specular=0.1, shininess=0.1)
    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[4, 4, 0.1],
        material="floor",
        **_world_geom_kw([1, 1, 1, 1]),
    )
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[TABLE_CENTRE_X_M, 0, TABLE_TOP_Z_M - TABLE_HALF_SIZE_M[2]],
        size=list(TABLE_HALF_SIZE_M),
        material="matte",
        **_world_geom_kw([0.62, 0.52, 0.42, 1], friction=[1.0, 0.005, 0.0001]),
    )
    for x in (TABLE_CENTRE_X_M - 0.5, TABLE_CENTRE_X_M + 0.5):
        for y in (-0.7, 0.7):
            world.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, y, (TABLE_TOP_Z_M - 0.05) / 2],
                size=[0.03, 0.03, (TABLE_TOP_Z_M - 0.05) / 2],
                rgba=[0.45, 0.38, 0.3, 1],
                contype=0,
                conaffinity=0,
            )
    world.add_light(pos=[0.4, 0, 3.0], dir=[0, 0, -1], diffuse=[0.3, 0.3, 0.3], castshadow=False)
    world.add_light(
        pos=[1.8, -1.0, 2.2], dir=[-1, 0.5, -0.8], diffuse=[0.25, 0.25, 0.25], castshadow=False
    )
    look_at(world, "agentview", eye=(1.75, 0.0, 1.7), target=(0.3, 0.0, 0.95), fovy=50)
    look_at(world, "top", eye=(0.45, 0.0, 2.45), target=(0.45, 0.0, 0.75), fovy=50, up=(1, 0, 0))


def look_at(
    parent: mujoco.MjsBody,
    name: str,
    *,
    eye: Sequence[float],
    target: Sequence[float],
    fovy: float,
    up: Sequence[float] = (0, 0, 1),
) -> None:
    """Add a fixed camera at `eye` looking at `target`."""
    eye_arr, target_arr = np.asarray(eye, float), np.asarray(target, float)
    forward = target_arr - eye_arr
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    parent.add_camera(name=name, pos=list(eye_arr), xyaxes=[*right, *cam_up], fovy=fovy)


class Task(Protocol):
    """What a task provides to the environment."""

    name: ClassVar[str]
    extra_obs_keys: ClassVar[tuple[str, ...]]
    default_horizon: ClassVar[int]  # control steps

    def add_objects(self, spec: mujoco.MjSpec) -> None: ...
    def bind(self, model: mujoco.MjModel) -> None: ...
    def sample(
        self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData
    ) -> None: ...
    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]: ...
    def is_success(self, data: mujoco.MjData) -> bool: ...


def _free_object_addr(model: mujoco.MjModel, joint: str) -> tuple[int, int]:
    jnt = model.joint(joint)
    return int(jnt.qposadr[0]), int(jnt.dofadr[0])


@dataclass
class LiftBox:
    """Bimanual lift of a box too wide for one hand: success once it is 10 cm up."""

    name: ClassVar[str] = "lift_box"
    extra_obs_keys: ClassVar[tuple[str, ...]] = ()
    default_horizon: ClassVar[int] = 200
    half_size_m: tuple[float, float, float] = (0.07, 0.16, 0.11)
    mass_kg: float = 0.4
    lift_height_m: float = 0.10
    x_range_m: tuple[float, float] = (0.48, 0.58)
    y_range_m: tuple[float, float] = (-0.04, 0.04)
    yaw_range_rad: tuple[float, float] = (-0.2, 0.2)

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        body = spec.worldbody.add_body(name="box", pos=[0.5, 0, self.rest_z_m])
        body.add_freejoint(name="box_joint")
        body.add_geom(
            name="box_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(self.half_size_m),
            mass=self.mass_kg,
            friction=[1.2, 0.01, 0.001],
            condim=4,
            **_world_geom_kw([0.93, 0.72, 0.2, 1]),
        )

    @property
    def rest_z_m(self) -> float:
        return TABLE_TOP_Z_M + self.half_size_m[2]

    def bind(self, model: mujoco.MjModel) -> None:
        self._qadr, _ = _free_object_addr(model, "box_joint")
        self._body = model.body("box").id

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        x = rng.uniform(*self.x_range_m)
        y = rng.uniform(*self.y_range_m)
        yaw = rng.uniform(*self.yaw_range_rad)
        data.qpos[self._qadr : self._qadr + 3] = (x, y, self.rest_z_m)
        data.qpos[self._qadr + 3 : self._qadr + 7] = _yaw_quat(yaw)

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            OBS_OBJECT_POS: data.qpos[self._qadr : self._qadr + 3].copy(),
            OBS_OBJECT_QUAT: data.qpos[self._qadr + 3 : self._qadr + 7].copy(),
        }

    def is_success(self, data: mujoco.MjData) -> bool:
        return bool(data.qpos[self._qadr + 2] >= self.rest_z_m + self.lift_height_m)


OBS_BOWL_POS = "bowl_pos"


@dataclass
class PickPlace:
    """The right hand moves a can into a bowl: success once the can rests inside it."""

    name: ClassVar[str] = "pick_place"
    extra_obs_keys: ClassVar[tuple[str, ...]] = (OBS_BOWL_POS,)
    default_horizon: ClassVar[int] = 300
    can_radius_m: float = 0.028
    can_half_height_m: float = 0.05
    can_mass_kg: float = 0.12
    bowl_radius_m: float = 0.095
    bowl_wall_height_m: float = 0.045
    can_x_range_m: tuple[float, float] = (0.47, 0.57)
    can_y_range_m: tuple[float, float] = (-0.22, -0.12)
    bowl_x_range_m: tuple[float, float] = (0.45, 0.55)
    bowl_y_range_m: tuple[float, float] = (0.02, 0.10)

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        can = spec.worldbody.add_body(name="can", pos=[0.5, -0.15, self.can_rest_z_m])
        can.add_freejoint(name="can_joint")
        can.add_geom(
            name="can_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[self.can_radius_m, self.can_half_height_m, 0],
            mass=self.can_mass_kg,
            friction=[1.5, 0.02, 0.002],
            condim=4,
            **_world_geom_kw([0.85, 0.2, 0.55, 1]),
        )
        bowl = spec.worldbody.add_body(name="bowl", pos=[0.5, 0.06, TABLE_TOP_Z_M], mocap=True)
        colour = [0.35, 0.75, 0.55, 1]
        bowl.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0, 0, 0.004],
            size=[self.bowl_radius_m, 0.004, 0],
            **_world_geom_kw(colour),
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
                quat=list(_yaw_quat(angle)),
                size=[0.006, wall_half_len, self.bowl_wall_height_m / 2],
                **_world_geom_kw(colour),
            )

    @property
    def can_rest_z_m(self) -> float:
        return TABLE_TOP_Z_M + self.can_half_height_m

    def bind(self, model: mujoco.MjModel) -> None:
        self._qadr, _ = _free_object_addr(model, "can_joint")
        self._mocap = int(model.body("bowl").mocapid[0])

    def sample(self, rng: np.random.Generator, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        x = rng.uniform(*self.can_x_range_m)
        y = rng.uniform(*self.can_y_range_m)
        data.qpos[self._qadr : self._qadr + 3] = (x, y, self.can_rest_z_m)
        data.qpos[self._qadr + 3 : self._qadr + 7] = _yaw_quat(rng.uniform(-np.pi, np.pi))
        data.mocap_pos[self._mocap] = (
            rng.uniform(*self.bowl_x_range_m),
            rng.uniform(*self.bowl_y_range_m),
            TABLE_TOP_Z_M,
        )

    def object_obs(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {
            OBS_OBJECT_POS: data.qpos[self._qadr : self._qadr + 3].copy(),
            OBS_OBJECT_QUAT: data.qpos[self._qadr + 3 : self._qadr + 7].copy(),
            OBS_BOWL_POS: data.mocap_pos[self._mocap].copy(),
        }

    def is_success(self, data: mujoco.MjData) -> bool:
        can = data.qpos[self._qadr : self._qadr + 3]
        bowl = data.mocap_pos[self._mocap]
        inside = np.linalg.norm(can[:2] - bowl[:2]) < self.bowl_radius_m - self.can_radius_m
        low = can[2] < TABLE_TOP_Z_M + self.can_half_height_m + 0.03
        return bool(inside and low)


TASK_TYPES: dict[str, type[LiftBox] | type[PickPlace]] = {
    LiftBox.name: LiftBox,
    PickPlace.name: PickPlace,
}
TASKS: tuple[str, ...] = tuple(TASK_TYPES)


def make_task(name: str) -> Task:
    try:
        return TASK_TYPES[name]()
    except KeyError:
        raise UnknownNameError("task", name, TASKS) from None


def build_model(task: Task) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
    """Compile the robot, the workcell and the task's objects into one model."""
    spec = robot.new_spec(f"dexdash_{task.name}")
    add_workcell(spec)
    robot.add_bimanual_robot(spec, base_z_m=TABLE_TOP_Z_M)
    task.add_objects(spec)
    return spec, spec.compile()
