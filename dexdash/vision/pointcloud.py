"""Colored point clouds from an aligned depth + color image, as DexCap's policies read them.

One path for the simulated camera and the robot's RealSense: back-project the depth image
through the pinhole intrinsics (OpenCV camera frame: x right, y down, z forward), move the
points to the world frame, keep those inside the workspace box, and subsample a fixed
number. The result is `(n_points, 6)` float32: world-frame xyz in metres, then rgb in
[0, 1]. Numpy only, so the robot agent needs no MuJoCo.

DexCap subsamples with an unseeded `randperm`; here the subsample comes from a generator
the caller seeds (per episode), so the same seed gives the same points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "POINT_FEATURES",
    "WorkspaceBox",
    "backproject",
    "colored_pointcloud",
    "intrinsics_from_fovy",
    "subsample",
]

POINT_FEATURES = 6  # xyz + rgb


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box in the world frame (metres): the points a policy sees."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.lo) != 3 or len(self.hi) != 3:
            raise ValueError(f"workspace box needs 3 lo and 3 hi values; got {self.lo}, {self.hi}")
        if any(a >= b for a, b in zip(self.lo, self.hi, strict=True)):
            raise ValueError(f"workspace box needs lo < hi on x, y and z; got {self.lo}, {self.hi}")

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """A boolean mask of the points `xyz` (N x 3) inside the box."""
        return np.all((xyz >= np.asarray(self.lo)) & (xyz <= np.asarray(self.hi)), axis=1)


def intrinsics_from_fovy(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """The 3x3 pinhole matrix of a camera with square pixels and vertical field of view."""
    focal_px = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[focal_px, 0.0, width / 2], [0.0, focal_px, height / 2], [0.0, 0.0, 1.0]])


def backproject(depth_m: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Camera-frame points (H*W x 3, OpenCV axes) of a depth image in metres, row-major.

    Pixel (v, u) is sampled at its centre (u + 0.5, v + 0.5), as a renderer draws it.
    """
    if depth_m.ndim != 2:
        raise ValueError(f"depth must be an H x W image; got shape {depth_m.shape}")
    height, width = depth_m.shape
    v, u = np.mgrid[0:height, 0:width]
    z = depth_m.astype(np.float64)
    x = (u + 0.5 - intrinsics[0, 2]) * z / intrinsics[0, 0]
    y = (v + 0.5 - intrinsics[1, 2]) * z / intrinsics[1, 1]
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def subsample(points: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """`n_points` rows of `points`: a random subset without replacement when there are more,
    all of them plus random repeats when there are fewer, zeros when there are none."""
    if n_points <= 0:
        raise ValueError(f"n_points must be positive; got {n_points}")
    count = len(points)
    if count == 0:
        return np.zeros((n_points, points.shape[1]), dtype=points.dtype)
    if count >= n_points:
        idx = np.sort(rng.choice(count, size=n_points, replace=False))
    else:
        idx = np.concatenate([np.arange(count), rng.integers(0, count, size=n_points - count)])
    return points[idx]


def colored_pointcloud(
    depth_m: np.ndarray,
    rgb: np.ndarray,
    *,
    intrinsics: np.ndarray,
    world_T_cam: np.ndarray,
    workspace: WorkspaceBox,
    n_points: int,
    rng: np.random.Generator,
    max_range_m: float = 4.0,
) -> np.ndarray:
    """The colored cloud `(n_points, 6)` float32 (world xyz, rgb in [0, 1]) of one frame.

    `rgb` is the color image aligned to `depth_m` (H x W x 3, uint8); `world_T_cam` the 4x4
    pose of the camera (OpenCV axes) in the world. Pixels with no depth (0), beyond
    `max_range_m`, or outside `workspace` are dropped before subsampling.
    """
    if rgb.shape[:2] != depth_m.shape or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(
            f"color must be H x W x 3 aligned to the depth image {depth_m.shape}; got {rgb.shape}"
        )
    pts_cam = backproject(depth_m, intrinsics)
    z = pts_cam[:, 2]
    valid = (z > 0) & (z < max_range_m)
    xyz = pts_cam @ world_T_cam[:3, :3].T + world_T_cam[:3, 3]
    keep = valid & workspace.contains(xyz)
    colors = rgb.reshape(-1, 3)[keep].astype(np.float32) / 255.0
    cloud = np.concatenate([xyz[keep].astype(np.float32), colors], axis=1)
    return subsample(cloud, n_points, rng).astype(np.float32, copy=False)
