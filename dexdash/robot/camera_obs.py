"""What a controller's observations take from the agent's cameras: images, a point cloud,
and when each was captured.

`ObsConfig` is what the client's hello asks for. `CameraRig.plan(obs)` checks it against
the cameras the agent has (a `CameraError` names them) and says which to capture, with
depth or without; `capture(plan)` reads one frame per camera (on the driver thread);
`arrays(plan, frames, rng)` turns them into observation arrays, with each one's capture
time on the agent's clock:

- `<camera>_image`: uint8 camera_height x camera_width x 3 (`CameraFrame.fitted`);
- `pointcloud`: (pointcloud_points, 6) float32, world xyz in metres then rgb in [0, 1], from
  `pointcloud_camera`'s frame at its own size, cropped to the workspace box and subsampled
  with the episode's generator (`dexdash.vision.pointcloud.colored_pointcloud`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexdash.contract import OBS_POINTCLOUD, image_obs_key
from dexdash.robot.cameras import CameraFrame, CameraSource
from dexdash.robot.errors import CameraError
from dexdash.robot.protocol import require
from dexdash.sim.options import MAX_CAMERA_SIZE, MAX_POINTCLOUD_POINTS
from dexdash.vision.pointcloud import WorkspaceBox, colored_pointcloud

__all__ = ["CameraRig", "CapturePlan", "ObsConfig", "cloud_rng"]


def cloud_rng(seed: int | None) -> np.random.Generator:
    """The point-cloud subsampler of an episode reset with `seed`: the generator
    `BimanualEnv.seed` gives its own, so the stand-in's clouds are the simulator's."""
    return np.random.default_rng(None if seed is None else [seed, 1])


@dataclass(frozen=True)
class ObsConfig:
    """The observation a client asks for (the low-dim keys are always there)."""

    camera_names: tuple[str, ...] = ()
    camera_height: int = 128
    camera_width: int = 128
    pointcloud: bool = False
    pointcloud_camera: str = "agentview"
    pointcloud_points: int = 1024

    def __post_init__(self) -> None:
        for name in ("camera_height", "camera_width"):
            value = getattr(self, name)
            if not 1 <= value <= MAX_CAMERA_SIZE:
                raise ValueError(f"{name} must be in 1..{MAX_CAMERA_SIZE}; got {value}")
        if not 1 <= self.pointcloud_points <= MAX_POINTCLOUD_POINTS:
            raise ValueError(
                f"pointcloud_points must be in 1..{MAX_POINTCLOUD_POINTS}; "
                f"got {self.pointcloud_points}"
            )
        if len(set(self.camera_names)) != len(self.camera_names):
            raise ValueError(f"camera_names repeats a camera: {list(self.camera_names)}")

    @classmethod
    def from_hello(cls, hello: Mapping[str, Any]) -> ObsConfig:
        names = require(hello, "camera_names", list)
        if not all(isinstance(n, str) for n in names):
            raise ValueError(f"camera_names must be a list of str; got {names!r}")
        return cls(
            camera_names=tuple(names),
            camera_height=require(hello, "camera_height", int),
            camera_width=require(hello, "camera_width", int),
            pointcloud=require(hello, "pointcloud", bool),
            pointcloud_camera=require(hello, "pointcloud_camera", str),
            pointcloud_points=require(hello, "pointcloud_points", int),
        )


@dataclass(frozen=True)
class CapturePlan:
    """The frames one observation needs: (camera, with depth) in capture order."""

    obs: ObsConfig
    cameras: tuple[tuple[str, bool], ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        """The observation keys the frames give."""
        images = tuple(image_obs_key(c) for c in self.obs.camera_names)
        return (*images, OBS_POINTCLOUD) if self.obs.pointcloud else images


class CameraRig:
    """The agent's camera sources by name, and the cloud's workspace box."""

    def __init__(
        self, sources: Iterable[CameraSource] = (), *, workspace: WorkspaceBox | None = None
    ) -> None:
        from dexdash.sim.render import TABLE_WORKSPACE

        self._sources: dict[str, CameraSource] = {}
        for source in sources:
            if source.name in self._sources:
                raise ValueError(f"two camera sources are named {source.name!r}")
            self._sources[source.name] = source
        self.workspace = TABLE_WORKSPACE if workspace is None else workspace

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._sources)

    def _source(self, camera: str) -> CameraSource:
        source = self._sources.get(camera)
        if source is None:
            if not self._sources:
                raise CameraError(
                    f"this robot agent has no cameras, so not {camera!r} (start it with "
                    "--camera_source sim or realsense); ask for no camera_names and no "
                    "pointcloud"
                )
            raise CameraError(
                f"unknown camera {camera!r} on this robot agent; its cameras: "
                f"{', '.join(self._sources)}"
            )
        return source

    def plan(self, obs: ObsConfig) -> CapturePlan:
        """What `obs` needs captured; a CameraError for a camera the agent lacks."""
        depth = {camera: False for camera in obs.camera_names}
        for camera in depth:
            self._source(camera)
        if obs.pointcloud:
            if not self._source(obs.pointcloud_camera).has_depth:
                with_depth = [n for n, s in self._sources.items() if s.has_depth]
                raise CameraError(
                    f"camera {obs.pointcloud_camera!r} gives no depth, which the point cloud "
                    f"needs; cameras with depth: {', '.join(with_depth) or 'none'}"
                )
            depth[obs.pointcloud_camera] = True
        return CapturePlan(obs=obs, cameras=tuple(depth.items()))

    def capture(self, plan: CapturePlan) -> dict[str, CameraFrame]:
        """One frame per camera of `plan` (on the driver thread)."""
        height, width = plan.obs.camera_height, plan.obs.camera_width
        return {
            camera: self._sources[camera].capture(height=height, width=width, depth=depth)
            for camera, depth in plan.cameras
        }

    def arrays(
        self, plan: CapturePlan, frames: Mapping[str, CameraFrame], rng: np.random.Generator
    ) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """The observation arrays of `frames`, and the capture time of each (agent clock)."""
        obs = plan.obs
        values: dict[str, np.ndarray] = {}
        times: dict[str, float] = {}
        for camera in obs.camera_names:
            frame = frames[camera]
            key = image_obs_key(camera)
            values[key] = frame.fitted(obs.camera_height, obs.camera_width).rgb
            times[key] = frame.capture_time_s
        if obs.pointcloud:
            frame = frames[obs.pointcloud_camera]
            if frame.depth_m is None:
                raise CameraError(f"camera {obs.pointcloud_camera!r} sent a frame without depth")
            values[OBS_POINTCLOUD] = colored_pointcloud(
                frame.depth_m,
                frame.rgb,
                intrinsics=frame.intrinsics,
                world_T_cam=frame.world_T_cam,
                workspace=self.workspace,
                n_points=obs.pointcloud_points,
                rng=rng,
            )
            times[OBS_POINTCLOUD] = frame.capture_time_s
        return values, times

    def render(self, camera: str, height: int, width: int) -> np.ndarray:
        """An RGB frame (height x width x 3 uint8) of `camera` (on the driver thread)."""
        if not (1 <= height <= MAX_CAMERA_SIZE and 1 <= width <= MAX_CAMERA_SIZE):
            raise ValueError(
                f"a render is 1..{MAX_CAMERA_SIZE} pixels a side; got {height} x {width}"
            )
        frame = self._source(camera).capture(height=height, width=width, depth=False)
        return frame.fitted(height, width).rgb

    def close(self) -> None:
        """Close every source (on the driver thread); the first failure is raised."""
        failure: BaseException | None = None
        for source in self._sources.values():
            try:
                source.close()
            except Exception as exc:
                failure = failure or exc
        if failure is not None:
            raise failure
