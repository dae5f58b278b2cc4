"""A job's files under `runs/<job_id>/`: their layout, and the one place they are written.

    runs/<job_id>/stats.json                    the aggregate, as `dexdash eval --json_path`
    runs/<job_id>/episodes/episode_NNNN.hdf5    demo_N, robomimic's layout
    runs/<job_id>/videos/episode_NNNN.mp4       with video
    runs/<job_id>/errors/episode_NNNN.txt       a rollout exception's or a failure's traceback

An episode's HDF5 file carries its verdict as attributes: `success`, `label_source`,
`labelled_by`, the latest label's `failure_tags` (JSON), `progress` (-1: none given) and
`label_note` ("" for none), and the whole `label_history` (JSON, every entry with its tags,
progress and note), written by `label_attrs` from the same
history the store keeps, when the episode is first written and again by `relabel` after a
correction. Every file is written to a temporary name and renamed, so a reader (or a killed
process) never sees half a file.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.io import faults
from dexdash.io.durable import replace_durably, write_text_durably
from dexdash.jobs.records import ROBOT_STATS_KEY, EpisodeRow, LabelChange
from dexdash.jobs.store import Store

if TYPE_CHECKING:
    from dexdash.rollout.planned import EpisodeOutcome

__all__ = [
    "ROBOT_STATS_KEY",
    "STATS_NAME",
    "JobFiles",
    "episode_artifact_names",
    "job_stats",
    "label_attrs",
]

STATS_NAME = "stats.json"
ERRORS_DIR = "errors"  # tracebacks: for readers with the token (dexdash.api.redact)
_STATS_LOCK = ".stats.lock"


def episode_artifact_names(index: int) -> dict[str, str]:
    """The names (paths relative to `runs/<job_id>/`) of episode `index`'s files."""
    stem = f"episode_{index:04d}"
    return {
        "hdf5": f"episodes/{stem}.hdf5",
        "video": f"videos/{stem}.mp4",
        "error": f"{ERRORS_DIR}/{stem}.txt",
    }


def label_attrs(history: Sequence[LabelChange]) -> dict[str, Any]:
    """The verdict attributes of an episode's HDF5 group, from its label history (the
    latest entry is the verdict that counts)."""
    latest = history[-1]
    return {
        "success": bool(latest.label),
        "label_source": latest.source,
        "labelled_by": latest.by,
        # Always written (HDF5 has no null), so a relabel without them clears the old ones.
        "failure_tags": json.dumps(list(latest.tags)),
        "progress": -1 if latest.progress is None else int(latest.progress),
        "label_note": latest.note or "",
        "label_history": json.dumps([change.to_json() for change in history]),
    }


def job_stats(store: Store, job_id: str) -> dict[str, Any] | None:
    """`dexdash.rollout.averages.aggregate` over the job's completed episodes (their verdicts),
    the format of `dexdash eval --json_path`, with a robot agent's timing figures when the
    episodes ran on one and the early-stopping rule's state (`Early_Stop`) when the job has
    one, the failure tags' breakdown (`Failure_Tags`) once a label named one and its
    perturbation factors (`Perturb`) when it has them; None while none has completed."""
    from dexdash.rollout.averages import aggregate

    completed = store.episodes(job_id, status="completed")
    if not completed:
        return None
    stats = aggregate([e.to_episode_stats() for e in completed])
    timings = {
        e.index: e.stats[ROBOT_STATS_KEY]
        for e in completed
        if e.stats is not None and ROBOT_STATS_KEY in e.stats
    }
    if timings:
        from dexdash.robot.episode_timing import EpisodeTiming, with_robot_stats

        stats = with_robot_stats(stats, {i: EpisodeTiming.from_json(t) for i, t in timings.items()})
    labels = [(bool(e.verdict), e.label_history[-1].tags) for e in completed if e.label_history]
    if any(tags for _, tags in labels):  # the operators said why: `Failure_Tags`
        from dexdash.stats.tags import tag_breakdown

        stats["Failure_Tags"] = tag_breakdown(labels).as_json()
    perturb = store.get_job(job_id).plan.perturb
    if perturb:
        stats["Perturb"] = perturb
    early_stop = store.early_stop(job_id)
    if early_stop is not None:
        stats["Early_Stop"] = {k: v for k, v in early_stop.items() if k != "history"}
    return stats


class JobFiles:
    """The files of job `job_id` under `runs_dir`."""

    def __init__(self, runs_dir: str | os.PathLike[str], job_id: str) -> None:
        self.dir = Path(runs_dir) / job_id

    @property
    def video_dir(self) -> Path:
        """Where the job's episode videos go (created on first use)."""
        path = self.dir / "videos"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def write_episode(
        self,
        outcome: EpisodeOutcome,
        *,
        env_args: Mapping[str, Any],
        history: Sequence[LabelChange],
    ) -> dict[str, str]:
        """Write a finished episode's HDF5 file (its verdict from `history`, none when it is
        empty: an unlabelled episode; a robot agent's timing figures as `robot_*`) and error
        file; the artifact names to record."""
        from dexdash.io.hdf5 import DatasetWriter

        stats = outcome.result.stats
        names = episode_artifact_names(stats.index)
        attrs = {**stats.hdf5_attrs(), **(label_attrs(history) if history else {})}
        if outcome.timing is not None:
            timing = outcome.timing.row()
            attrs.update({f"robot_{k}": v for k, v in timing.items() if v is not None})
        path = self.dir / names["hdf5"]
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            faults.check("artifacts", tmp)
            with DatasetWriter(tmp, env_args=dict(env_args), overwrite=True) as writer:
                writer.write_episode(stats.index, outcome.result.trajectory.to_episode_data(attrs))
            replace_durably(tmp, path)  # on disk before the store records the episode done
        except BaseException:
            tmp.unlink(missing_ok=True)  # a half-written file only takes space (a full disk)
            raise
        artifacts = {"hdf5": names["hdf5"]}
        if outcome.episode_video is not None:
            artifacts["video"] = Path(outcome.episode_video).relative_to(self.dir).as_posix()
        if stats.error is not None:
            artifacts["error"] = self.write_error(stats.index, stats.error)
        return artifacts

    def write_error(self, index: int, text: str) -> str:
        """Write episode `index`'s error file; its artifact name."""
        name = episode_artifact_names(index)["error"]
        faults.check("artifacts", self.dir / name)
        write_text_durably(self.dir / name, text)
        return name

    def relabel(self, episode: EpisodeRow) -> bool:
        """Bring the episode's HDF5 verdict attributes in line with its label history in the
        store (after a correction). The file is updated as a copy, then renamed. False when
        the episode has no file (removed by hand: the store still counts)."""
        from dexdash.errors import DatasetError
        from dexdash.io.hdf5 import update_demo_attrs

        name = episode.artifacts.get("hdf5")
        if name is None or not episode.label_history:
            return False
        path = self.dir / name
        if not path.is_file():
            return False
        tmp = path.with_name(f".{path.name}.relabel.tmp")
        shutil.copyfile(path, tmp)
        try:
            update_demo_attrs(tmp, episode.index, label_attrs(episode.label_history))
        except DatasetError:
            tmp.unlink(missing_ok=True)
            return False
        replace_durably(tmp, path)
        return True

    def write_stats(self, store: Store) -> None:
        """Rewrite `stats.json` from the store. Workers that finish episodes of one job at
        once take turns (a file lock), so the last writer has seen every episode."""
        self.dir.mkdir(parents=True, exist_ok=True)
        with open(self.dir / _STATS_LOCK, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            stats = job_stats(store, self.dir.name)
            if stats is not None:
                faults.check("artifacts", self.dir / STATS_NAME)
                write_text_durably(self.dir / STATS_NAME, json.dumps(stats, indent=4) + "\n")
