"""`RealSenseSource` against a stand-in for the pyrealsense2 module (the one thing that
cannot exist here), and through a real robot agent on loopback to `RealBimanualEnv`."""

from __future__ import annotations

import importlib.util
import json
import threading
import time

import numpy as np
import pytest

from dexdash.robot.agent import RobotAgent
from dexdash.robot.camera_obs import CameraRig, CapturePlan, ObsConfig
from dexdash.robot.drivers.sim import SimDriver
from dexdash.robot.errors import DriverUnavailable, RobotDriverError
from dexdash.robot.real_env import RealBimanualEnv
from dexdash.robot.realsense import RealSenseConfig, RealSenseSource
from dexdash.vision.pointcloud import WorkspaceBox
from tests.helpers.robot import run_dexdash

HEIGHT, WIDTH = 6, 8
FX, FY, PPX, PPY = 5.0, 6.0, 3.5, 2.5  # librealsense intrinsics: pixel centres at integers
DEPTH_SCALE_M = 0.00025  # the L515's depth unit
PLANE_DEPTH_M = 1.0
# The camera 1.75 m above the world origin looking straight down (OpenCV axes: z forward
# = world -z, x right = world +x, y down = world -y): the depth plane is the table top.
WORLD_T_CAM = (
    (1.0, 0.0, 0.0, 0.4),
    (0.0, -1.0, 0.0, 0.0),
    (0.0, 0.0, -1.0, 1.75),
    (0.0, 0.0, 0.0, 1.0),
)
WORKSPACE = WorkspaceBox(lo=(-1.0, -1.0, 0.7), hi=(2.0, 1.0, 0.8))


class _Frame:
    def __init__(self, data: np.ndarray) -> None:
        self._data = data

    def get_data(self) -> np.ndarray:  # pyrealsense2 gives a buffer; numpy reads either
        return self._data

    def __bool__(self) -> bool:
        return True


class _Frameset:
    def __init__(self, rs: FakeRealSense, timestamp_ms: float) -> None:
        self._rs, self._timestamp_ms = rs, timestamp_ms
        self.aligned_to: str | None = None

    def get_depth_frame(self) -> _Frame:
        assert self.aligned_to == "color", "the depth is read after aligning it to color"
        return _Frame(self._rs.depth_raw)

    def get_color_frame(self) -> _Frame:
        return _Frame(self._rs.rgb)

    def get_timestamp(self) -> float:
        return self._timestamp_ms

    def get_frame_timestamp_domain(self) -> str:
        return self._rs.domain


class _Align:
    def __init__(self, stream: str) -> None:
        self.stream = stream

    def process(self, frames: _Frameset) -> _Frameset:
        frames.aligned_to = self.stream
        return frames


class _Config:
    def __init__(self) -> None:
        self.device: str | None = None
        self.streams: list[tuple] = []

    def enable_device(self, serial: str) -> None:
        self.device = serial

    def enable_stream(self, stream: str, width: int, height: int, fmt: str, fps: int) -> None:
        self.streams.append((stream, width, height, fmt, fps))


class _Ns:
    def __init__(self, **values) -> None:
        self.__dict__.update(values)


class _Pipeline:
    def __init__(self, rs: FakeRealSense) -> None:
        self._rs = rs
        self.stopped = False

    def start(self, config: _Config) -> _Ns:
        self._rs.started_with = config
        intrinsics = _Ns(fx=FX, fy=FY, ppx=PPX, ppy=PPY, width=WIDTH, height=HEIGHT)
        sensor = _Ns(get_depth_scale=lambda: DEPTH_SCALE_M)
        device = _Ns(first_depth_sensor=lambda: sensor)
        color = _Ns(as_video_stream_profile=lambda: _Ns(get_intrinsics=lambda: intrinsics))
        return _Ns(get_device=lambda: device, get_stream=lambda stream: color)

    def wait_for_frames(self, timeout_ms: int) -> _Frameset:
        time.sleep(1 / 60)  # a 60 fps sensor
        if self._rs.broken:
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        return _Frameset(self._rs, self._rs.wall_s() * 1000 - self._rs.lag_ms)

    def stop(self) -> None:
        self.stopped = True


class FakeRealSense:
    """The part of the pyrealsense2 module `RealSenseSource` uses: one device whose frames
    are a flat depth plane and a known color image, stamped `lag_ms` before they arrive."""

    stream = _Ns(depth="depth", color="color")
    format = _Ns(z16="z16", rgb8="rgb8")
    timestamp_domain = _Ns(hardware_clock="hw", system_time="system", global_time="global")

    def __init__(self, *, domain: str = "global", lag_ms: float = 30.0) -> None:
        self.depth_raw = np.full((HEIGHT, WIDTH), round(PLANE_DEPTH_M / DEPTH_SCALE_M), np.uint16)
        self.depth_raw[0, 0] = 0  # a pixel with no depth reading
        rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
        self.rgb = np.stack([rows * 40, cols * 30, np.full_like(rows, 200)], -1).astype(np.uint8)
        self.domain, self.lag_ms = domain, lag_ms
        self.wall_s = time.time
        self.broken = False
        self.started_with: _Config | None = None
        self.pipelines: list[_Pipeline] = []

    def config(self) -> _Config:
        return _Config()

    def pipeline(self) -> _Pipeline:
        self.pipelines.append(_Pipeline(self))
        return self.pipelines[-1]

    def align(self, stream: str) -> _Align:
        return _Align(stream)


def expected_cloud(rs: FakeRealSense) -> np.ndarray:
    """librealsense's own deprojection (rs2_deproject_pixel_to_point, no distortion) of the
    fake's pixels, moved to the world: every pixel with depth, row-major."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    z = rs.depth_raw * DEPTH_SCALE_M
    cam = np.stack([(u - PPX) / FX * z, (v - PPY) / FY * z, z], -1).reshape(-1, 3)
    pose = np.array(WORLD_T_CAM)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    keep = z.reshape(-1) > 0
    return np.concatenate([world[keep], rs.rgb.reshape(-1, 3)[keep] / 255.0], axis=1)


@pytest.fixture
def source():
    rs = FakeRealSense()
    config = RealSenseConfig(world_T_cam=WORLD_T_CAM, serial="f1234", color_size=(WIDTH, HEIGHT))
    camera = RealSenseSource(config, rs=rs)
    yield camera, rs
    camera.close()


def test_the_source_configures_aligned_streams_and_reads_the_intrinsics(source):
    camera, rs = source
    assert rs.started_with.device == "f1234"
    assert rs.started_with.streams == [
        ("depth", 640, 480, "z16", 30),
        ("color", WIDTH, HEIGHT, "rgb8", 30),
    ]
    np.testing.assert_allclose(
        camera.intrinsics, [[FX, 0, PPX + 0.5], [0, FY, PPY + 0.5], [0, 0, 1]]
    )
    frame = camera.capture(height=HEIGHT, width=WIDTH, depth=True)
    np.testing.assert_array_equal(frame.rgb, rs.rgb)
    assert frame.depth_m.dtype == np.float32 and frame.depth_m[0, 0] == 0.0
    np.testing.assert_allclose(frame.depth_m[1:, 1:], PLANE_DEPTH_M, rtol=1e-6)
    np.testing.assert_array_equal(frame.world_T_cam, WORLD_T_CAM)


def test_a_depth_plane_becomes_the_expected_colored_cloud(source):
    camera, rs = source
    rig = CameraRig([camera], workspace=WORKSPACE)
    expected = expected_cloud(rs)
    obs = ObsConfig(pointcloud=True, pointcloud_points=len(expected))
    plan = rig.plan(obs)
    assert plan == CapturePlan(obs=obs, cameras=(("agentview", True),))
    values, times = rig.arrays(plan, rig.capture(plan), np.random.default_rng(0))
    cloud = values["pointcloud"]
    # As many points as pixels with depth: all of them, in row-major order.
    assert cloud.shape == (HEIGHT * WIDTH - 1, 6) and cloud.dtype == np.float32
    np.testing.assert_allclose(cloud, expected, atol=1e-6)
    np.testing.assert_allclose(cloud[:, 2], 0.75, atol=1e-6)  # the plane, in the world
    # Cropped: a box that stops 5 cm from the camera's x keeps only the points beyond it.
    rig = CameraRig([camera], workspace=WorkspaceBox(lo=(0.45, -1, 0.7), hi=(2, 1, 0.8)))
    cropped, _ = rig.arrays(plan, rig.capture(plan), np.random.default_rng(0))
    assert (cropped["pointcloud"][:, 0] >= 0.45).all()
    assert times["pointcloud"] <= time.monotonic()


def test_frames_are_stamped_on_the_agent_clock():
    rs = FakeRealSense(domain="global", lag_ms=30.0)
    config = RealSenseConfig(world_T_cam=WORLD_T_CAM)
    # Host time (global domain): the capture is the arrival less the frame's age.
    camera = RealSenseSource(config, rs=rs, clock=lambda: 100.0, wall_clock=lambda: 5000.0)
    rs.wall_s = lambda: 5000.0
    try:
        assert camera.capture(height=1, width=1, depth=False).capture_time_s == pytest.approx(
            100.0 - 0.03
        )
    finally:
        camera.close()
    # The sensor's own clock: only the arrival is known.
    rs = FakeRealSense(domain="hw")
    camera = RealSenseSource(config, rs=rs, clock=lambda: 100.0)
    try:
        assert camera.capture(height=1, width=1, depth=False).capture_time_s == 100.0
    finally:
        camera.close()
    assert rs.pipelines[0].stopped


def test_a_camera_that_stops_is_a_driver_error_that_says_why(source):
    camera, rs = source
    camera.capture(height=1, width=1, depth=False)
    rs.broken = True
    with pytest.raises(
        RobotDriverError,
        match=r"RealSense agentview delivers no frames: RuntimeError: Frame didn't arrive",
    ):
        for _ in range(100):  # the thread notices at its next frame
            camera.capture(height=1, width=1, depth=False)
            time.sleep(0.02)


def test_an_agent_serves_the_realsense_to_the_real_env(source):
    camera, rs = source
    agent = RobotAgent(SimDriver("lift_box"), cameras=CameraRig([camera], workspace=WORKSPACE))
    server = agent.serve("127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        env = RealBimanualEnv(
            f"127.0.0.1:{agent.port}",
            camera_names=["agentview"],
            camera_height=3,
            camera_width=3,
            pointcloud=True,
            pointcloud_points=100,
        )
        try:
            env.seed(0)
            obs = env.reset()
            _, _, _, info = env.step(env.hold_action())
            obs = env.get_observation()
        finally:
            env.close()
    finally:
        agent.close()
        thread.join(timeout=10)
    image = obs["agentview_image"]
    # 6 x 8 fitted to 3 x 3: the centred 6 x 6 square (columns 1..6), every other pixel.
    assert image.shape == (3, 3, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(image, rs.rgb[1::2, [2, 4, 6]])
    cloud = obs["pointcloud"]
    assert cloud.shape == (100, 6) and cloud.dtype == np.float32
    np.testing.assert_allclose(cloud[:, 2], 0.75, atol=1e-6)  # more points asked than seen
    # Every point is one of the camera's (some twice).
    distances = np.linalg.norm(cloud[:, None, :] - expected_cloud(rs)[None], axis=-1)
    np.testing.assert_allclose(distances.min(axis=1), 0.0, atol=1e-6)
    assert not info["late_frame"]


def test_the_extrinsics_file_is_checked(tmp_path):
    path = tmp_path / "cam.json"
    path.write_text(json.dumps({"world_T_cam": WORLD_T_CAM, "fps": 15, "color_size": [960, 540]}))
    config = RealSenseConfig.from_file(path, name="chest", serial="123")
    assert (config.name, config.serial, config.fps, config.color_size) == (
        "chest",
        "123",
        15,
        (960, 540),
    )
    path.write_text(json.dumps({"world_T_cam": WORLD_T_CAM, "exposure": 3}))
    with pytest.raises(ValueError, match=r"unknown keys \['exposure'\]"):
        RealSenseConfig.from_file(path)
    path.write_text(
        json.dumps({"world_T_cam": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]})
    )
    with pytest.raises(ValueError, match="must be a rigid transform"):
        RealSenseConfig.from_file(path)


@pytest.mark.skipif(
    importlib.util.find_spec("pyrealsense2") is not None, reason="pyrealsense2 is installed"
)
def test_without_pyrealsense2_the_error_names_the_package(tmp_path):
    with pytest.raises(DriverUnavailable, match=r"needs the package pyrealsense2 .*pip install"):
        RealSenseSource(RealSenseConfig(world_T_cam=WORLD_T_CAM))
    extrinsics = tmp_path / "cam.json"
    extrinsics.write_text(json.dumps({"world_T_cam": WORLD_T_CAM}))
    result = run_dexdash(
        "robot-agent", "--driver", "sim", "--camera_source", "realsense",
        "--camera_extrinsics", str(extrinsics), timeout_s=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert "dexdash: error: the realsense camera source needs the package pyrealsense2" in (
        result.stderr
    )
