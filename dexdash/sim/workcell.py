"""The workcell every task is set in: floor, table, lights and the fixed cameras.

`build_model` compiles the robot, standing on the table's back edge, the workcell and a
task's objects (`dexdash.sim.tasks`) into one model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from dexdash.contract import SIDES
from dexdash.sim import robot, robot_visuals

if TYPE_CHECKING:
    from dexdash.sim.tasks.base import Task

TABLE_TOP_Z_M = 0.75
TABLE_HALF_SIZE_M = (0.55, 0.75, 0.025)
TABLE_CENTRE_X_M = 0.4


def world_geom_kw(rgba: Sequence[float], **extra: Any) -> dict[str, Any]:
    """The keyword arguments of a world geom (the table, a task's objects): its colour, the
    world's collision classes (which touch the robot and each other) and `extra`."""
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
        **world_geom_kw([1, 1, 1, 1]),
    )
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[TABLE_CENTRE_X_M, 0, TABLE_TOP_Z_M - TABLE_HALF_SIZE_M[2]],
        size=list(TABLE_HALF_SIZE_M),
        material="matte",
        **world_geom_kw([0.62, 0.52, 0.42, 1], friction=[1.0, 0.005, 0.0001]),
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


def build_model(
    task: Task,
    *,
    robot_visual: str = "meshes",
    add: Callable[[mujoco.MjSpec], None] | None = None,
) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
    """Compile the robot (drawn as `robot_visual` says), the workcell, the task's objects
    and what `add` adds last (a perturbation's distractors) into one model."""
    spec = robot.new_spec(f"dexdash_{task.name}")
    add_workcell(spec)
    robot.add_bimanual_robot(spec, base_z_m=TABLE_TOP_Z_M)
    if robot_visuals.check_robot_visual(robot_visual) == "meshes":
        robot_visuals.add_robot_meshes(spec, SIDES)
    task.add_objects(spec)
    if add is not None:
        add(spec)
    return spec, spec.compile()
