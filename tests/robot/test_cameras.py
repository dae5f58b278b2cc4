"""Images and point clouds from a robot agent's cameras: `dexdash robot-agent --driver sim`
(its `sim` camera source) as a subprocess on loopback, driven by `RealBimanualEnv`."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from dexdash.contract import LOW_DIM_OBS_KEYS
from dexdash.robot.cameras import CameraFrame, sim_cameras
from dexdash.robot.errors import ProtocolError
from dexdash.robot.real_env import RealBimanualEnv
from dexdash.sim import BimanualEnv
from dexdash.vision.pointcloud import WorkspaceBox, backproject, colored_pointcloud

CAMERA_KWARGS = {
    "camera_names": ["agentview", "right_wrist"],
    "camera_height": 48,
    "camera_width": 64,
    "pointcloud": True,
    "pointcloud_camera": "agentview",
    "pointcloud_points": 500,
}


@pytest.fixture
def env(agent):
    real = RealBimanualEnv(agent.address, "lift_box", **CAMERA_KWARGS)
    yield real
    real.close()


def test_images_and_the_cloud_arrive_with_their_shapes_and_capture_times(env):
    env.seed(3)
    obs = env.reset()
    assert sorted(obs) == sorted(
        [*LOW_DIM_OBS_KEYS, "agentview_image", "right_wrist_image", "pointcloud"]
    )
    for camera in ("agentview", "right_wrist"):
        image = obs[f"{camera}_image"]
        assert image.shape == (48, 64, 3) and image.dtype == np.uint8 and image.std() > 1
    cloud = obs["pointcloud"]
    assert cloud.shape == (500, 6) and cloud.dtype == np.float32
    assert cloud[:, 2].min() >= 0.74  # cropped to the table workspace
    assert cloud[:, 3:].min() >= 0.0 and cloud[:, 3:].max() <= 1.0
    for _ in range(3):
        obs, _, _, info = env.step(env.hold_action())
        assert not info["dropped"] and not info["late_frame"]
    ages = env.observation_ages_s()
    assert sorted(ages) == sorted(obs)
    # Every reading is a little old when sent (the frames are rendered after the robot is
    # read), none is from the future; the frames are newer than the robot's reading.
    assert all(0.0 <= age < 1.0 for age in ages.values()), ages
    assert ages["agentview_image"] <= ages["robot0_eef_pos"]
    timing = env.episode_timing()
    assert timing.late_frames == 0 and len(timing.frame_age_s) == 4  # reset + 3 steps
    assert timing.late_dropped == 0


def test_the_stand_ins_frames_are_the_simulators(env):
    sim = BimanualEnv("lift_box", **CAMERA_KWARGS)
    sim.seed(5)
    expected = sim.reset()
    env.seed(5)
    obs = env.reset()
    for key in ("agentview_image", "right_wrist_image", "pointcloud"):
        # Same scene, renderer, seed and cloud subsampler: the same pixels and points.
        np.testing.assert_array_equal(obs[key], expected[key], err_msg=key)


def test_a_render_request_is_answered_by_the_cameras(env):
    frame = env.render(height=30, width=40, camera_name="top")
    assert frame.shape == (30, 40, 3) and frame.dtype == np.uint8 and frame.any()


def test_a_camera_the_agent_lacks_is_refused_with_the_names_it_has(start_agent):
    agent = start_agent("--cameras", "agentview")
    with pytest.raises(
        ProtocolError, match=r"unknown camera 'top' on this robot agent; its cameras: agentview"
    ):
        RealBimanualEnv(agent.address, camera_names=["agentview", "top"])
    with pytest.raises(ProtocolError, match=r"unknown camera 'left_wrist'.*: agentview"):
        RealBimanualEnv(agent.address, pointcloud=True, pointcloud_camera="left_wrist")
    env = RealBimanualEnv(agent.address, camera_names=["agentview"])  # the one it has
    try:
        assert env.reset()["agentview_image"].shape == (128, 128, 3)
        with pytest.raises(ProtocolError, match=r"unknown camera 'top'.*: agentview"):
            env.render(camera_name="top")
    finally:
        env.close()


def test_an_agent_without_cameras_says_so(start_agent):
    agent = start_agent("--camera_source", "none")
    with pytest.raises(ProtocolError, match=r"this robot agent has no cameras, so not 'top'"):
        RealBimanualEnv(agent.address, camera_names=["top"])
    env = RealBimanualEnv(agent.address)  # low-dim only still works
    try:
        assert sorted(env.reset()) == sorted(LOW_DIM_OBS_KEYS)
    finally:
        env.close()


def test_a_stale_frame_makes_a_late_observation(start_agent):
    # Every frame reaches the observation 0.15 s after capture; the deadline is 0.1 s.
    agent = start_agent("--camera_latency_s", "0.15", "--deadline_s", "0.1")
    env = RealBimanualEnv(agent.address, camera_names=["agentview"], camera_height=32)
    try:
        start_x = env.reset()["robot0_eef_pos"][0]
        assert env.observation_ages_s()["agentview_image"] >= 0.15
        action = env.hold_action()
        for _ in range(3):
            action[0] += 0.005
            obs, _, _, info = env.step(action)
            # The action answered an observation whose frame was late: dropped as late.
            assert info["dropped"] and info["late_frame"] and info["obs_to_action_s"] >= 0.15
        timing = env.episode_timing()
        assert (timing.steps, timing.late_dropped, timing.late_frames) == (3, 3, 4)
        assert min(timing.frame_age_s) >= 0.15
        assert timing.row()["late_frames"] == 4
        # Dropped actions are not executed: the right palm holds.
        assert obs["robot0_eef_pos"][0] == pytest.approx(start_x, abs=1e-3)
    finally:
        env.close()
    # Low-dim observations of the same agent are on time: the camera is not read for them.
    env = RealBimanualEnv(agent.address)
    try:
        env.reset()
        _, _, _, info = env.step(env.hold_action())
        assert not info["dropped"] and env.episode_timing().late_frames == 0
    finally:
        env.close()


def test_a_frame_fits_another_size_with_its_intrinsics():
    # 6 x 12 pixels whose values name their row and column; fitted to 4 x 4, the centred
    # 6 x 6 square is kept (columns 3..8) and sampled at its nearest pixels.
    rows, cols = np.mgrid[0:6, 0:12]
    rgb = np.stack([rows, cols, np.zeros_like(rows)], axis=-1).astype(np.uint8)
    intrinsics = np.array([[10.0, 0.0, 6.0], [0.0, 10.0, 3.0], [0.0, 0.0, 1.0]])
    frame = CameraFrame(
        rgb=rgb,
        depth_m=np.ones((6, 12), dtype=np.float32),
        intrinsics=intrinsics,
        world_T_cam=np.eye(4),
        capture_time_s=1.0,
    )
    fitted = frame.fitted(4, 4)
    assert fitted.rgb.shape == (4, 4, 3) and fitted.depth_m.shape == (4, 4)
    np.testing.assert_array_equal(fitted.rgb[:, 0, 0], [0, 2, 3, 5])
    np.testing.assert_array_equal(fitted.rgb[0, :, 1], [3, 5, 6, 8])
    # A point projects to the same place in both images (continuous pixel coordinates).
    point = np.array([0.13, -0.07, 1.0])
    u, v = (intrinsics @ point)[:2]
    u_fit, v_fit = (fitted.intrinsics @ point)[:2]
    np.testing.assert_allclose([u_fit, v_fit], [(u - 3) * 4 / 6, v * 4 / 6])
    assert fitted.capture_time_s == 1.0 and frame.fitted(6, 12) is frame
    # The fitted depth back-projects through the fitted intrinsics onto the same plane.
    assert np.allclose(backproject(fitted.depth_m, fitted.intrinsics)[:, 2], 1.0)


# A camera 1 m above a green floor looking straight down (its image's up is world +y), and
# a red 10 cm cube whose top is at z = 0.1, at x = 0.3, y = 0.2.
LOOKING_DOWN = """
<mujoco>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom type="plane" size="2 2 0.1" rgba="0.1 0.8 0.1 1"/>
    <geom type="box" pos="0.3 0.2 0.05" size="0.05 0.05 0.05" rgba="1 0 0 1"/>
    <camera name="down" pos="0 0 1" xyaxes="1 0 0 0 1 0" fovy="60"/>
  </worldbody>
</mujoco>
"""


def test_a_sim_camera_frame_is_in_opencv_axes_and_world_metres():
    model = mujoco.MjModel.from_xml_string(LOOKING_DOWN)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    (camera,) = sim_cameras(lambda: (model, data), ["down"])
    try:
        before = time.monotonic()
        frame = camera.capture(height=60, width=80, depth=True)
        assert before <= frame.capture_time_s <= time.monotonic()
        assert frame.rgb.shape == (60, 80, 3) and frame.depth_m.shape == (60, 80)
        # OpenCV axes: z forward (world down), x right (world +x), y down (world -y).
        np.testing.assert_allclose(frame.world_T_cam[:3, :3], np.diag([1.0, -1.0, -1.0]))
        cloud = colored_pointcloud(
            frame.depth_m, frame.rgb, intrinsics=frame.intrinsics,
            world_T_cam=frame.world_T_cam, n_points=60 * 80, rng=np.random.default_rng(0),
            workspace=WorkspaceBox(lo=(-2.0, -2.0, -0.01), hi=(2.0, 2.0, 0.5)),
        )  # fmt: skip
        red = cloud[:, 3] > cloud[:, 4] + 0.3
        floor = cloud[:, 4] > cloud[:, 3] + 0.3
        assert red.sum() > 20 and floor.sum() > 1000
        # (A pixel on the cube's edge may blend both colors: nearly all, not all.)
        assert np.mean(np.abs(cloud[floor, 2]) < 2e-3) > 0.99
        top = red & (cloud[:, 2] > 0.09)  # the cube's top face, seen from above
        assert top.sum() > 20
        np.testing.assert_allclose(cloud[top, 2], 0.1, atol=2e-3)
        assert (np.abs(cloud[top, 0] - 0.3) <= 0.051).all()
        assert (np.abs(cloud[top, 1] - 0.2) <= 0.051).all()
        # A frame without depth is one render; a slow camera's frame is older when it comes.
        slow = sim_cameras(lambda: (model, data), ["down"], latency_s=0.05)[0]
        start = time.monotonic()
        plain = slow.capture(height=60, width=80, depth=False)
        assert plain.depth_m is None and time.monotonic() - plain.capture_time_s >= 0.05
        assert plain.capture_time_s - start < 0.05
        np.testing.assert_array_equal(plain.rgb, frame.rgb)
        slow.close()
    finally:
        camera.close()
