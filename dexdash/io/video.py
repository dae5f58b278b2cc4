"""MP4 rollout videos (imageio-ffmpeg, H.264): frames of one or more cameras side by side.

A frame is every camera in `camera_names` rendered at `height` x `width` and concatenated
horizontally (robomimic's layout), so it is `height` x `width * len(camera_names)` x 3.
`VideoWriter` appends such frames to one file, written under a hidden temporary name and
renamed when closed, so that a process killed mid-episode leaves no truncated MP4 under the
video's name; `VideoSink` is the rollout's `FrameSink` that renders them from the env, hands
them to writers and, if asked, keeps them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.closing import Closing
from dexdash.errors import DexdashError

if TYPE_CHECKING:
    from dexdash.env import Env


__all__ = [
    "VideoSink",
    "VideoWriter",
    "episode_video_path",
    "render_frame",
]

CODEC = "libx264"
# x264's "veryfast" preset: files about the size of the default ("medium") at CRF 25 for
# these renders, at half the encoding CPU (4.2 vs 7.9 ms per 512x512 frame, measured here).
FFMPEG_PARAMS = ("-preset", "veryfast")
# H.264 in yuv420p needs even sizes; 2 keeps the frames' own size (the spec checks evenness).
MACRO_BLOCK_SIZE = 2


def episode_video_path(directory: str | os.PathLike, index: int) -> Path:
    """`DIR/episode_{index:04d}.mp4`: the `--per_episode_video` file of episode `index`."""
    return Path(directory) / f"episode_{index:04d}.mp4"


def render_frame(env: Env, camera_names: Sequence[str], *, height: int, width: int) -> np.ndarray:
    """The env's cameras rendered at `height` x `width`, side by side (uint8, H x W*n x 3)."""
    images = [
        env.render(mode="rgb_array", height=height, width=width, camera_name=cam)
        for cam in camera_names
    ]
    return np.concatenate(images, axis=1)


def partial_video_path(path: Path) -> Path:
    """Where the video `path` is written until it is complete: `.NAME.part.mp4` beside it
    (hidden, so never listed as a job's file; ffmpeg picks the container by the suffix)."""
    return path.with_name(f".{path.name}.part{path.suffix}")


class VideoWriter(Closing):
    """Appends RGB frames (all the same size) to an MP4 file at `fps`; the file appears
    under `path` complete, when the writer is closed."""

    def __init__(self, path: str | os.PathLike, *, fps: float) -> None:
        import imageio

        self.path = Path(path)
        self._partial = partial_video_path(self.path)
        self.fps = float(fps)
        self.n_frames = 0
        self._shape: tuple[int, ...] | None = None
        self._writer: Any = None  # imageio's FFMPEG writer, None once closed
        try:
            self._writer = imageio.get_writer(
                self._partial,
                format="FFMPEG",
                mode="I",
                fps=self.fps,
                codec=CODEC,
                macro_block_size=MACRO_BLOCK_SIZE,
                ffmpeg_params=list(FFMPEG_PARAMS),
            )
        except Exception as exc:
            raise DexdashError(f"{self.path}: cannot open a video writer: {exc}") from exc

    def append(self, frame: np.ndarray) -> None:
        """Append one uint8 (H, W, 3) frame; every frame of a file has the first one's size."""
        if self._writer is None:
            raise DexdashError(f"{self.path}: video writer is closed")
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise DexdashError(
                f"{self.path}: frames must be uint8 (H, W, 3); got {frame.dtype} {frame.shape}"
            )
        if self._shape is None:
            self._shape = frame.shape
        elif frame.shape != self._shape:
            raise DexdashError(
                f"{self.path}: frame of shape {frame.shape} after frames of shape {self._shape}"
            )
        self._writer.append_data(frame)
        self.n_frames += 1

    def extend(self, frames: Sequence[np.ndarray]) -> None:
        for frame in frames:
            self.append(frame)

    def close(self) -> None:
        """Finish the file and give it its name; safe to call more than once."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
            # A rename is enough against a killed process; no fsync, which can hold a
            # worker for seconds on a busy disk (episode files are flushed, videos not).
            os.replace(self._partial, self.path)


class VideoSink:
    """A `FrameSink`: renders `camera_names` at each call and appends the frame to `writers`.

    With `keep_frames` the frames are also kept in `frames` (a worker process sends them back
    to the process that writes the combined video).
    """

    def __init__(
        self,
        writers: Sequence[VideoWriter] = (),
        *,
        camera_names: Sequence[str],
        height: int,
        width: int,
        keep_frames: bool = False,
    ) -> None:
        self.writers = list(writers)
        self.camera_names = tuple(camera_names)
        self.height = int(height)
        self.width = int(width)
        self.keep_frames = bool(keep_frames)
        self.frames: list[np.ndarray] = []

    def on_frame(self, env: Env, step: int) -> None:
        frame = render_frame(env, self.camera_names, height=self.height, width=self.width)
        for writer in self.writers:
            writer.append(frame)
        if self.keep_frames:
            self.frames.append(frame)
