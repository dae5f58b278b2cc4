"""Camera geometry of the MuJoCo scene: intrinsics, poses, and the colored point cloud."""

from __future__ import annotations

import mujoco
import numpy as np

from dexdash.sim import workcell
from dexdash.vision.pointcloud import WorkspaceBox, colored_pointcloud, intrinsics_from_fovy

# The points a point-cloud policy sees: the table top (1 cm below it, so its surface is in)
# and 60 cm above it, as DexCap crops its chest camera's cloud to the workspace.
TABLE_WORKSPACE = WorkspaceBox(
    lo=(
        workcell.TABLE_CENTRE_X_M - workcell.TABLE_HALF_SIZE_M[0],
        -workcell.TABLE_HALF_SIZE_M[1],
        workcell.TABLE_TOP_Z_M - 0.01,
    ),
    hi=(
        workcell.TABLE_CENTRE_X_M + workcell.TABLE_HALF_SIZE_M[0],
        workcell.TABLE_HALF_SIZE_M[1],
        workcell.TABLE_TOP_Z_M + 0.6,
    ),
)
# MuJoCo's camera frame looks along -z with y up; OpenCV's looks along +z with y down.
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def camera_intrinsics(model: mujoco.MjModel, camera: str, height: int, width: int) -> np.ndarray:
    """The 3x3 pinhole matrix of a MuJoCo camera (fovy is the vertical field of view)."""
    return intrinsics_from_fovy(float(model.cam_fovy[model.camera(camera).id]), height, width)


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera: str) -> np.ndarray:
    """The 4x4 world pose of a MuJoCo camera, in OpenCV axes (x right, y down, z forward)."""
    cam_id = model.camera(camera).id
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ _GL_TO_CV
    pose[:3, 3] = data.cam_xpos[cam_id]
    return pose


def render_rgbd(
    renderer: mujoco.Renderer, data: mujoco.MjData, camera: str
) -> tuple[np.ndarray, np.ndarray]:
    """One color (H x W x 3 uint8) and one depth (H x W float32, metres) render of `camera`."""
    renderer.update_scene(data, camera=camera)
    rgb = renderer.render().copy()
    renderer.enable_depth_rendering()
    try:
        renderer.update_scene(data, camera=camera)
        depth = renderer.render().astype(np.float32)
    finally:
        renderer.disable_depth_rendering()
    return rgb, depth


def render_colored_pointcloud(
    renderer: mujoco.Renderer,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    *,
    camera: str,
    n_points: int,
    rng: np.random.Generator,
    workspace: WorkspaceBox = TABLE_WORKSPACE,
) -> np.ndarray:
    """The colored cloud (n_points x 6 float32) `camera` sees of `workspace`."""
    rgb, depth = render_rgbd(renderer, data, camera)
    height, width = depth.shape
    return colored_pointcloud(
        depth,
        rgb,
        intrinsics=camera_intrinsics(model, camera, height, width),
        world_T_cam=camera_pose(model, data, camera),
        workspace=workspace,
        n_points=n_points,
        rng=rng,
    )
