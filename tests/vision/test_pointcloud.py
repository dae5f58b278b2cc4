"""Colored point clouds from depth + color: metric, cropped, subsampled from a seed."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.vision.pointcloud import (
    WorkspaceBox,
    backproject,
    colored_pointcloud,
    intrinsics_from_fovy,
    subsample,
)


def test_backprojection_of_a_plane_is_that_plane():
    k = intrinsics_from_fovy(60.0, 48, 64)
    depth = np.full((48, 64), 2.0)
    pts = backproject(depth, k)
    assert pts.shape == (48 * 64, 3)
    np.testing.assert_allclose(pts[:, 2], 2.0)
    # The vertical field of view spans +-tan(30 deg) * depth (pixel centres: a half pixel in).
    half_h = 2.0 * np.tan(np.deg2rad(30.0))
    assert pts[:, 1].min() == pytest.approx(-half_h * (1 - 1 / 48), rel=1e-9)
    assert pts[:, 1].max() == pytest.approx(half_h * (1 - 1 / 48), rel=1e-9)
    # OpenCV axes: row 0 is up (negative y), column 0 is left (negative x).
    assert pts[0, 1] < 0 and pts[0, 0] < 0


def test_the_cloud_is_in_the_world_cropped_and_colored():
    k = intrinsics_from_fovy(90.0, 20, 20)
    depth = np.full((20, 20), 1.0)
    depth[:, :10] = 0.0  # no depth on the left half: dropped
    rgb = np.zeros((20, 20, 3), np.uint8)
    rgb[:, 10:] = (255, 128, 0)
    # Camera 3 m above the origin looking straight down: OpenCV z is world -z.
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (0.0, 0.0, 3.0)
    box = WorkspaceBox(lo=(0.0, -2.0, 1.5), hi=(0.5, 2.0, 2.5))
    cloud = colored_pointcloud(
        depth,
        rgb,
        intrinsics=k,
        world_T_cam=pose,
        workspace=box,
        n_points=30,
        rng=np.random.default_rng(0),
    )
    assert cloud.shape == (30, 6) and cloud.dtype == np.float32
    np.testing.assert_allclose(cloud[:, 2], 2.0, atol=1e-6)
    assert (cloud[:, 0] >= 0).all() and (cloud[:, 0] <= 0.5).all()
    np.testing.assert_allclose(cloud[:, 3:], np.tile([1.0, 128 / 255, 0.0], (30, 1)), atol=1e-6)


def test_subsample_is_seeded_without_replacement_and_pads_short_clouds():
    points = np.arange(100, dtype=np.float32).reshape(50, 2)
    a = subsample(points, 10, np.random.default_rng(7))
    np.testing.assert_array_equal(a, subsample(points, 10, np.random.default_rng(7)))
    assert len(np.unique(a[:, 0])) == 10
    short = subsample(points[:3], 8, np.random.default_rng(0))
    assert short.shape == (8, 2)
    np.testing.assert_array_equal(short[:3], points[:3])
    assert set(short[:, 0]) <= set(points[:3, 0])
    assert not subsample(points[:0], 4, np.random.default_rng(0)).any()
    with pytest.raises(ValueError, match="positive"):
        subsample(points, 0, np.random.default_rng(0))


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(ValueError, match="lo < hi"):
        WorkspaceBox(lo=(0, 0, 1), hi=(1, 1, 0))
    with pytest.raises(ValueError, match="aligned to the depth image"):
        colored_pointcloud(
            np.ones((4, 4)),
            np.zeros((4, 5, 3), np.uint8),
            intrinsics=np.eye(3),
            world_T_cam=np.eye(4),
            workspace=WorkspaceBox((0, 0, 0), (1, 1, 1)),
            n_points=2,
            rng=np.random.default_rng(0),
        )
    with pytest.raises(ValueError, match="H x W image"):
        backproject(np.ones(4), np.eye(3))
