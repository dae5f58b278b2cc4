"""Camera sources of a robot agent: where image and point-cloud observations come from.

A `CameraSource` gives `CameraFrame`s: an RGB image, the depth aligned to it (or None), the
pinhole intrinsics, the camera's world pose and the capture time on the agent's clock
(`time.monotonic()`). Frames use OpenCV camera axes (x right, y down, z forward) and sample
pixel (v, u) at its centre (u + 0.5, v + 0.5), as `dexdash.vision.pointcloud.backproject`
does, so one back-projection serves every source.

- `SimCameraSource`: a camera of the agent's MuJoCo twin (the `sim` driver's scene),
  rendered on the driver thread at the size the client asks for, rgb and depth.
- `dexdash.robot.realsense.RealSenseSource`: an Intel RealSense (DexCap's chest L515)
  through pyrealsense2, at the sensor's own mode; `CameraFrame.fitted` crops and scales
  its frames to the client's size.

`open_cameras(kind, ...)` builds the sources `dexdash robot-agent --camera_source` names.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from dexdash.errors import UnknownNameError
from dexdash.robot.errors import CameraError

if TYPE_CHECKING:
    import mujoco

    from dexdash.robot.drivers.base import Driver

__all__ = [
    "CAMERA_SOURCES",
    "CameraFrame",
    "CameraSource",
    "SimCameraSource",
    "open_cameras",
    "sim_cameras",
]

CAMERA_SOURCES = ("sim", "realsense", "none")

SceneFn = Callable[[], "tuple[mujoco.MjModel, mujoco.MjData]"]


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One capture: `rgb` (H x W x 3 uint8), `depth_m` aligned to it (H x W float32, metres,
    0 where unknown) or None, `intrinsics` (3 x 3), `world_T_cam` (4 x 4, OpenCV axes) and
    `capture_time_s` (the agent's `time.monotonic()` when the sensor saw the scene)."""

    rgb: np.ndarray
    depth_m: np.ndarray | None
    intrinsics: np.ndarray
    world_T_cam: np.ndarray
    capture_time_s: float

    def __post_init__(self) -> None:
        if self.rgb.dtype != np.uint8 or self.rgb.ndim != 3 or self.rgb.shape[2] != 3:
            raise ValueError(
                f"a frame's rgb is H x W x 3 uint8; got {self.rgb.shape} {self.rgb.dtype}"
            )
        if self.depth_m is not None and (
            self.depth_m.dtype != np.float32 or self.depth_m.shape != self.rgb.shape[:2]
        ):
            raise ValueError(
                f"a frame's depth is float32 aligned to its rgb {self.rgb.shape[:2]}; got "
                f"{self.depth_m.shape} {self.depth_m.dtype}"
            )
        if self.intrinsics.shape != (3, 3) or self.world_T_cam.shape != (4, 4):
            raise ValueError(
                f"intrinsics are 3 x 3 and world_T_cam 4 x 4; got {self.intrinsics.shape} "
                f"and {self.world_T_cam.shape}"
            )

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    def fitted(self, height: int, width: int) -> CameraFrame:
        """The frame at `height` x `width`: the centred crop of that aspect ratio, scaled
        by nearest-neighbour sampling (depth is never blended across an edge), with the
        intrinsics of the new pixels. The frame itself when it already has that size."""
        if (height, width) == (self.height, self.width):
            return self
        if height <= 0 or width <= 0:
            raise ValueError(f"a frame size is positive; got {height} x {width}")
        crop_h, crop_w = self.height, self.width
        if crop_w * height > crop_h * width:  # wider than asked: crop the sides
            crop_w = max(1, round(crop_h * width / height))
        else:
            crop_h = max(1, round(crop_w * height / width))
        top, left = (self.height - crop_h) // 2, (self.width - crop_w) // 2
        scale_y, scale_x = height / crop_h, width / crop_w
        rows = top + np.minimum(((np.arange(height) + 0.5) / scale_y).astype(int), crop_h - 1)
        cols = left + np.minimum(((np.arange(width) + 0.5) / scale_x).astype(int), crop_w - 1)
        intrinsics = np.array(self.intrinsics, dtype=np.float64)
        # Pixel centres at u + 0.5: cropping shifts the principal point, scaling scales it.
        intrinsics[0, :] = [intrinsics[0, 0] * scale_x, 0.0, (intrinsics[0, 2] - left) * scale_x]
        intrinsics[1, :] = [0.0, intrinsics[1, 1] * scale_y, (intrinsics[1, 2] - top) * scale_y]
        return CameraFrame(
            rgb=np.ascontiguousarray(self.rgb[rows[:, None], cols[None, :]]),
            depth_m=None
            if self.depth_m is None
            else np.ascontiguousarray(self.depth_m[rows[:, None], cols[None, :]]),
            intrinsics=intrinsics,
            world_T_cam=self.world_T_cam,
            capture_time_s=self.capture_time_s,
        )


class CameraSource(Protocol):
    """A camera the agent reads frames from. The agent calls `capture` and `close` on its
    driver thread (a renderer's GL context and some camera SDKs belong to one thread)."""

    @property
    def name(self) -> str:
        """The camera's name in observations (`<name>_image`), e.g. "agentview"."""
        ...

    @property
    def has_depth(self) -> bool:
        """Whether its frames carry depth (a point cloud needs it)."""
        ...

    def capture(self, *, height: int, width: int, depth: bool) -> CameraFrame:
        """The newest frame. A source that renders (the simulator) renders at `height` x
        `width`, with depth when `depth`; a sensor returns its own mode (the agent fits it)."""
        ...

    def close(self) -> None: ...


class _Renderers:
    """`mujoco.Renderer`s by model and size, shared by the cameras of one scene."""

    def __init__(self) -> None:
        self._model: mujoco.MjModel | None = None
        self._by_size: dict[tuple[int, int], mujoco.Renderer] = {}

    def get(self, model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
        import mujoco

        if model is not self._model:  # reset_to loaded another model: new renderers
            self.close()
            self._model = model
        key = (int(height), int(width))
        if key not in self._by_size:
            self._by_size[key] = mujoco.Renderer(model, height=key[0], width=key[1])
        return self._by_size[key]

    def close(self) -> None:
        for renderer in self._by_size.values():
            renderer.close()
        self._by_size.clear()
        self._model = None


class SimCameraSource:
    """Camera `camera` of the MuJoCo scene that `scene()` returns (model, data), rendered
    when captured. `latency_s` delays each frame after its capture (a slow camera: the
    frame is that much older when the observation is sent)."""

    has_depth = True

    def __init__(
        self,
        scene: SceneFn,
        camera: str,
        *,
        latency_s: float = 0.0,
        renderers: _Renderers | None = None,
    ) -> None:
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError(f"camera latency_s must be a number >= 0; got {latency_s!r}")
        model, _ = scene()
        names = [model.camera(i).name for i in range(model.ncam)]
        if camera not in names:
            raise UnknownNameError("camera", camera, names)
        self._scene = scene
        self._camera = camera
        self.latency_s = float(latency_s)
        self._renderers = renderers or _Renderers()

    @property
    def name(self) -> str:
        return self._camera

    def capture(self, *, height: int, width: int, depth: bool) -> CameraFrame:
        from dexdash.sim.render import camera_intrinsics, camera_pose, render_rgbd

        model, data = self._scene()
        captured = time.monotonic()
        renderer = self._renderers.get(model, height, width)
        if depth:
            rgb, depth_m = render_rgbd(renderer, data, self._camera)
        else:
            renderer.update_scene(data, camera=self._camera)
            rgb, depth_m = renderer.render().copy(), None
        frame = CameraFrame(
            rgb=rgb,
            depth_m=depth_m,
            intrinsics=camera_intrinsics(model, self._camera, height, width),
            world_T_cam=camera_pose(model, data, self._camera),
            capture_time_s=captured,
        )
        if self.latency_s > 0:
            time.sleep(self.latency_s)
        return frame

    def close(self) -> None:
        self._renderers.close()


def sim_cameras(
    scene: SceneFn, cameras: Sequence[str], *, latency_s: float = 0.0
) -> list[SimCameraSource]:
    """One `SimCameraSource` per name in `cameras`, sharing their renderers."""
    renderers = _Renderers()
    return [SimCameraSource(scene, c, latency_s=latency_s, renderers=renderers) for c in cameras]


def open_cameras(
    kind: str,
    *,
    driver: Driver,
    names: Sequence[str] | None = None,
    latency_s: float = 0.0,
    realsense_serial: str | None = None,
    extrinsics: str | None = None,
) -> list[CameraSource]:
    """The camera sources of `dexdash robot-agent --camera_source KIND` (see
    `CAMERA_SOURCES`): `sim` renders the sim driver's scene (`names`: which of its cameras;
    default all), `realsense` opens one RealSense served as `names[0]` (default
    "agentview") posed by the `extrinsics` JSON file, `none` gives no camera."""
    from dexdash.contract import CAMERAS

    if kind not in CAMERA_SOURCES:
        raise UnknownNameError("camera source", kind, CAMERA_SOURCES)
    if kind != "realsense" and (realsense_serial is not None or extrinsics is not None):
        raise CameraError(
            "--realsense_serial and --camera_extrinsics are for --camera_source realsense"
        )
    if kind != "sim" and latency_s:
        raise CameraError("--camera_latency_s is for --camera_source sim")
    if kind == "none":
        if names:
            raise CameraError("--cameras names the cameras of a camera source; this one is none")
        return []
    if kind == "sim":
        scene = getattr(driver, "scene", None)
        if scene is None:
            raise CameraError(
                f"--camera_source sim renders the sim driver's scene; the {driver.name} driver "
                "has none (use --camera_source realsense for the robot's cameras)"
            )
        return list(sim_cameras(scene, CAMERAS if names is None else names, latency_s=latency_s))
    from dexdash.robot.realsense import RealSenseConfig, RealSenseSource

    if names is not None and len(names) != 1:
        raise CameraError(f"--camera_source realsense serves one camera; --cameras gave {names}")
    if names and names[0] not in CAMERAS:  # the names envs and policies ask for
        raise UnknownNameError("camera", names[0], CAMERAS)
    if extrinsics is None:
        raise CameraError(
            "--camera_source realsense needs --camera_extrinsics FILE: a JSON file with the "
            'camera\'s world pose {"world_T_cam": 4 x 4 rows, OpenCV axes, metres}'
        )
    config = RealSenseConfig.from_file(
        extrinsics, name=names[0] if names else "agentview", serial=realsense_serial
    )
    return [RealSenseSource(config)]
