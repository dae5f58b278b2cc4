"""`RealSenseSource`: an Intel RealSense (DexCap's L515 on the chest) as a camera source.

It runs a librealsense pipeline with a depth (z16) and a color (rgb8) stream, aligns each
depth frame to its color frame (`rs.align(rs.stream.color)`), scales it to metres with the
device's depth scale, and keeps the newest frame from a thread of its own, so an observation
never waits for the sensor and never gets a frame that sat in a queue. Intrinsics come from
the color stream's profile, the camera's world pose from a configured extrinsic.

The calls it makes, as pyrealsense2 defines them: `rs.pipeline()`, `rs.config()`
(`enable_device(serial)`, `enable_stream(stream, width, height, format, fps)`),
`pipeline.start(config)` -> profile (`get_device().first_depth_sensor().get_depth_scale()`,
`get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()` with `fx fy ppx
ppy width height`), `pipeline.wait_for_frames(timeout_ms)`, `align.process(frames)`,
`get_depth_frame()` / `get_color_frame()` / `get_data()`, `get_timestamp()` (ms) and
`get_frame_timestamp_domain()`, `pipeline.stop()`.

pyrealsense2 is imported when a source is built (`pip install pyrealsense2`); tests pass a
stand-in module as `rs`. Lens distortion is not undone (the L515's color stream is close to
a pinhole; `colored_pointcloud` assumes one).
"""

from __future__ import annotations

import importlib
import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexdash.robot.cameras import CameraFrame
from dexdash.robot.errors import CameraError, DriverUnavailable, RobotDriverError

__all__ = ["RealSenseConfig", "RealSenseSource", "import_pyrealsense2"]

FIRST_FRAME_TIMEOUT_S = 5.0
_WAIT_MS = 1000


def import_pyrealsense2() -> Any:
    """The pyrealsense2 module, or DriverUnavailable that says how to get it."""
    try:
        return importlib.import_module("pyrealsense2")
    except ImportError as exc:
        raise DriverUnavailable(
            f"the realsense camera source needs the package pyrealsense2 (import failed: "
            f"{exc}); install it on the robot's computer with `pip install pyrealsense2` "
            "(Intel's RealSense SDK), or use --camera_source sim"
        ) from None


@dataclass(frozen=True)
class RealSenseConfig:
    """One RealSense: the name it is served as, its serial (None: the only one plugged
    in), its world pose (4 x 4, OpenCV axes, metres), and its stream modes."""

    world_T_cam: tuple[tuple[float, ...], ...]
    name: str = "agentview"
    serial: str | None = None
    color_size: tuple[int, int] = (640, 480)  # width, height
    depth_size: tuple[int, int] = (640, 480)
    fps: int = 30

    def __post_init__(self) -> None:
        pose = np.asarray(self.world_T_cam, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(f"world_T_cam must be 4 x 4 finite numbers; got shape {pose.shape}")
        if not np.allclose(pose[3], [0, 0, 0, 1]) or not np.allclose(
            pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-4
        ):
            raise ValueError("world_T_cam must be a rigid transform (rotation, then 0 0 0 1)")
        for label, size in (("color_size", self.color_size), ("depth_size", self.depth_size)):
            if len(size) != 2 or min(size) <= 0:
                raise ValueError(f"{label} is [width, height] in pixels; got {size!r}")
        if self.fps <= 0:
            raise ValueError(f"fps must be positive; got {self.fps}")

    @classmethod
    def from_file(
        cls, path: str | Path, *, name: str = "agentview", serial: str | None = None
    ) -> RealSenseConfig:
        """Read `{"world_T_cam": [[...] x 4], "color_size": [w, h], "depth_size": [w, h],
        "fps": n}` (only world_T_cam is required)."""
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"camera extrinsics {path}: not JSON ({exc})") from None
        known = ("world_T_cam", "color_size", "depth_size", "fps")
        if not isinstance(data, dict) or "world_T_cam" not in data:
            raise ValueError(f"camera extrinsics {path} needs a JSON object with 'world_T_cam'")
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"camera extrinsics {path}: unknown keys {unknown}; valid: {known}")
        values: dict[str, Any] = {"world_T_cam": tuple(tuple(r) for r in data["world_T_cam"])}
        for key in ("color_size", "depth_size"):
            if key in data:
                values[key] = tuple(int(v) for v in data[key])
        if "fps" in data:
            values["fps"] = int(data["fps"])
        return cls(name=name, serial=serial, **values)


class RealSenseSource:
    """The newest aligned rgb + depth frame of one RealSense, on the agent's clock."""

    has_depth = True

    def __init__(
        self,
        config: RealSenseConfig,
        *,
        rs: Any = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        first_frame_timeout_s: float = FIRST_FRAME_TIMEOUT_S,
    ) -> None:
        self.config = config
        self._rs = import_pyrealsense2() if rs is None else rs
        self._clock, self._wall_clock = clock, wall_clock
        self._first_frame_timeout_s = first_frame_timeout_s
        self._world_T_cam = np.asarray(config.world_T_cam, dtype=np.float64)
        rs = self._rs
        rs_config = rs.config()
        if config.serial is not None:
            rs_config.enable_device(config.serial)
        rs_config.enable_stream(rs.stream.depth, *config.depth_size, rs.format.z16, config.fps)
        rs_config.enable_stream(rs.stream.color, *config.color_size, rs.format.rgb8, config.fps)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(rs_config)
        except RuntimeError as exc:
            which = f"serial {config.serial}" if config.serial else "any serial"
            raise CameraError(f"cannot start the RealSense ({which}): {exc}") from None
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        # librealsense puts pixel centres at integers; dexdash samples them at u + 0.5.
        self.intrinsics = np.array(
            [[intr.fx, 0.0, intr.ppx + 0.5], [0.0, intr.fy, intr.ppy + 0.5], [0.0, 0.0, 1.0]]
        )
        self._align = rs.align(rs.stream.color)
        self._latest: CameraFrame | None = None
        self._error: BaseException | None = None
        self._changed = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"realsense-{config.name}", daemon=True
        )
        self._thread.start()

    @property
    def name(self) -> str:
        return self.config.name

    def _capture_time(self, frames: Any, arrival_s: float) -> float:
        """The frame's capture time on the agent clock: from its timestamp when librealsense
        gives it in host time (global or system time domain), else its arrival."""
        domain = frames.get_frame_timestamp_domain()
        host_domains = (
            self._rs.timestamp_domain.global_time,
            self._rs.timestamp_domain.system_time,
        )
        if domain not in host_domains:
            return arrival_s
        age_s = self._wall_clock() - float(frames.get_timestamp()) / 1000.0
        return arrival_s - min(max(age_s, 0.0), 1.0)  # a clock step never makes it future

    def _frame(self, frames: Any, arrival_s: float) -> CameraFrame | None:
        aligned = self._align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            return None
        depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(
            self.depth_scale_m
        )
        return CameraFrame(
            rgb=np.array(np.asanyarray(color.get_data()), dtype=np.uint8),
            depth_m=depth_m,
            intrinsics=self.intrinsics,
            world_T_cam=self._world_T_cam,
            capture_time_s=self._capture_time(frames, arrival_s),
        )

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                frames = self._pipeline.wait_for_frames(_WAIT_MS)
                frame = self._frame(frames, self._clock())
                if frame is not None:
                    with self._changed:
                        self._latest = frame
                        self._changed.notify_all()
        except BaseException as exc:  # kept for capture() to raise, and printed now
            if self._stop.is_set():
                return
            print(
                f"dexdash robot-agent: RealSense {self.name} stopped: {type(exc).__name__}: {exc}",
                file=sys.stderr,
                flush=True,
            )
            with self._changed:
                self._error = exc
                self._changed.notify_all()

    def capture(self, *, height: int, width: int, depth: bool) -> CameraFrame:
        """The newest frame at the sensor's mode (waiting for the first one)."""
        with self._changed:
            self._changed.wait_for(
                lambda: self._latest is not None or self._error is not None,
                timeout=self._first_frame_timeout_s,
            )
            if self._error is not None:
                raise RobotDriverError(
                    f"the RealSense {self.name} delivers no frames: "
                    f"{type(self._error).__name__}: {self._error}"
                )
            if self._latest is None:
                raise RobotDriverError(
                    f"no frame from the RealSense {self.name} within "
                    f"{self._first_frame_timeout_s:g} s"
                )
            return self._latest

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2 * _WAIT_MS / 1000)
        self._pipeline.stop()
