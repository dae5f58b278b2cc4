"""The files of `dexdash eval`: the HDF5 rollouts and the combined video in episode order,
the episode videos, the stats JSON and, when a run fails, its traceback."""

from __future__ import annotations

import json
import traceback
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.io.durable import write_text_durably
from dexdash.io.video import VideoWriter
from dexdash.rollout.planned import EpisodeOutcome
from dexdash.spec import EvalSpec

if TYPE_CHECKING:
    from dexdash.io.hdf5 import DatasetWriter

__all__ = ["EvalOutputs", "write_json", "write_traceback"]


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write `data` as indented JSON, atomically (a reader never sees half a file)."""
    write_text_durably(path, json.dumps(data, indent=4) + "\n")


def write_traceback(path: Path) -> None:
    """The exception being handled, as text at `path` (`--error_path`)."""
    try:
        path.write_text(traceback.format_exc())
    except OSError as exc:  # the original failure matters more; say why this one failed
        warnings.warn(f"could not write the traceback to {path}: {exc}", stacklevel=3)


class EvalOutputs:
    """The run's files: HDF5 demos and the combined video in index order, episode videos.

    Outcomes may arrive in any order; they are buffered until every lower index has been
    written, so `demo_i` is episode `i` and the file is valid after every written episode.
    With one worker running one episode at a time the combined video is written as the
    episodes run (`video_writers`); otherwise (several workers, batches), from the frames
    each outcome brings back.
    """

    def __init__(
        self, spec: EvalSpec, env_args: dict[str, Any], *, n_workers: int, batch_size: int = 1
    ) -> None:
        self.spec = spec
        self._next = 0
        self._pending: dict[int, EpisodeOutcome] = {}
        self._episode_videos: list[tuple[int, Path]] = []
        self._dataset: DatasetWriter | None = None
        self._video: VideoWriter | None = None
        self._streamed_video = n_workers == 1 and batch_size == 1
        try:
            if spec.dataset_path is not None:
                from dexdash.io.hdf5 import DatasetWriter  # h5py, for a run that writes one

                # As run_trained_agent.py does, an existing rollout file is replaced.
                self._dataset = DatasetWriter(spec.dataset_path, env_args=env_args, overwrite=True)
            if spec.video_path is not None:
                self._video = VideoWriter(spec.video_path, fps=spec.fps)
            if spec.per_episode_video is not None:
                spec.per_episode_video.mkdir(parents=True, exist_ok=True)
        except BaseException:
            self.close()
            raise

    @property
    def keep_frames(self) -> bool:
        """Whether episodes must bring their frames back (a combined video, several workers)."""
        return self._video is not None and not self._streamed_video

    def video_writers(self) -> tuple[VideoWriter, ...]:
        """The open combined-video writer, for the episodes of a one-worker run."""
        return (self._video,) if self._video is not None and self._streamed_video else ()

    @property
    def episode_videos(self) -> tuple[Path, ...]:
        return tuple(p for _, p in sorted(self._episode_videos))

    def add(self, outcome: EpisodeOutcome) -> None:
        index = outcome.result.stats.index
        if outcome.episode_video is not None:
            self._episode_videos.append((index, Path(outcome.episode_video)))
        self._pending[index] = outcome
        while self._next in self._pending:
            self._write(self._pending.pop(self._next))
            self._next += 1

    def _write(self, outcome: EpisodeOutcome) -> None:
        stats = outcome.result.stats
        if self._video is not None and not self._streamed_video:
            self._video.extend(outcome.frames)
        if self._dataset is not None:
            attrs = stats.hdf5_attrs()
            self._dataset.write_episode(
                stats.index, outcome.result.trajectory.to_episode_data(attrs)
            )

    def close(self) -> None:
        for closable in (self._dataset, self._video):
            if closable is not None:
                closable.close()
