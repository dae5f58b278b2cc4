"""Camera geometry: back-projecting a depth render into a world-frame point cloud."""

from __future__ import annotations

import mujoco
import numpy as np

from dexdash.sim import scene


def camera_intrinsics(model: mujoco.MjModel, camera: str, height: int, width: int) -> np.ndarray:
    """The 3x3 pinhole matrix of a MuJoCo camera (fovy is the vertical field of view)."""
    fovy_rad = np.deg2rad(model.cam_fovy[model.camera(camera).id])
    focal_px = 0.5 * height / np.tan(fovy_rad / 2)
    return np.array([[focal_px, 0, width / 2], [0, focal_px, height / 2], [0, 0, 1.0]])


def depth_to_pointcloud(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    depth_m: np.ndarray,
    *,
    camera: str,
    n_points: int,
    z_min_m: float = scene.TABLE_TOP_Z_M - 0.01,
    max_range_m: float = 4.0,
) -> np.ndarray:
    """World-frame points (n_points x 3, float32) seen by `camera`, table top and above.

    Points below the table top or beyond `max_range_m` are dropped; the rest are subsampled
    with a fixed stride pattern (deterministic), or repeated when fewer than `n_points`.
    """
    height, width = depth_m.shape
    intr = camera_intrinsics(model, camera, height, width)
    v, u = np.mgrid[0:height, 0:width]
    z = depth_m.astype(np.float64)
    # MuJoCo renders image row 0 at the top; the camera looks along -z with y up.
    x_cam = (u + 0.5 - intr[0, 2]) * z / intr[0, 0]
    y_cam = -(v + 0.5 - intr[1, 2]) * z / intr[1, 1]
    pts_cam = np.stack([x_cam, y_cam, -z], axis=-1).reshape(-1, 3)
    cam_id = model.camera(camera).id
    world_R_cam = data.cam_xmat[cam_id].reshape(3, 3)
    pts = pts_cam @ world_R_cam.T + data.cam_xpos[cam_id]
    keep = (z.reshape(-1) < max_range_m) & (pts[:, 2] >= z_min_m)
    pts = pts[keep]
    if len(pts) == 0:
        return np.zeros((n_points, 3), dtype=np.float32)
    idx = np.linspace(0, len(pts) - 1, n_points).round().astype(int)
    return pts[idx].astype(np.float32)
