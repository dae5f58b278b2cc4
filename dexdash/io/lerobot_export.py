"""Export robomimic HDF5 episodes (dexdash's collect output, an eval's `--dataset_path`, a
job's episode files) as a LeRobotDataset, or as a tar of one (the server's export route).

Every episode becomes one LeRobot episode, in the order of the sources and their demos:
its features as `dexdash.io.lerobot_features` maps them, the task's one-sentence
description as its task string, `next.reward` / `next.done` / `next.success` per frame
(`next.success` is true on the last frame of a successful episode) and, per episode,
`success` with who gave the verdict (`label_source`, `labelled_by`), the operator's
`failure_tags` (a list, empty for none), `progress` (0-100) and `label_note` (None where
not given), the episode's `seed` and where it came from (`source`). Sources that do not
make one dataset (no actions, no steps, features of different shapes) are refused with the
reason, and nothing is written.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tarfile
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import DatasetError
from dexdash.io.hdf5 import DatasetReader, EpisodeData
from dexdash.io.lerobot_dataset import EpisodeFrames, LeRobotWriter
from dexdash.io.lerobot_features import ACTION, FeatureMap

__all__ = ["ExportResult", "export_lerobot", "iter_tar", "task_string"]

# The per-episode columns of the labels, always all present (None where a file has none).
LABEL_COLUMNS = (
    "success", "label_source", "labelled_by", "failure_tags", "progress", "label_note", "seed",
    "source",
)  # fmt: skip


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote."""

    root: Path
    n_episodes: int
    n_frames: int
    features: tuple[str, ...]
    tasks: tuple[str, ...]


def task_string(env_args: dict[str, Any]) -> str:
    """An episode's task string: the dexdash task's description, else the env's name."""
    name = str(env_args.get("env_name", ""))
    from dexdash.sim.tasks import task_names, task_type

    if name in task_names():
        return task_type(name).description
    if not name:
        raise DatasetError("the dataset's env_args name no env (env_name); pass the task string")
    return name


def _labels(episode: EpisodeData, source: str) -> dict[str, Any]:
    attrs = episode.attrs
    labels: dict[str, Any] = {key: attrs.get(key) for key in LABEL_COLUMNS[:-1]}
    if labels["success"] is not None:
        labels["success"] = bool(labels["success"])
    if labels["seed"] is not None:
        labels["seed"] = int(labels["seed"])
    # The HDF5 attributes have no null: no tags is "[]", no progress -1, no note "".
    labels["failure_tags"] = [str(t) for t in json.loads(labels["failure_tags"] or "[]")]
    progress = labels["progress"]
    labels["progress"] = None if progress is None or int(progress) < 0 else int(progress)
    labels["label_note"] = str(labels["label_note"]) if labels["label_note"] else None
    labels["source"] = source
    return labels


def _frames(episode: EpisodeData, feature_map: FeatureMap, task: str, source: str) -> EpisodeFrames:
    n = len(episode)
    labels = _labels(episode, source)
    last = np.arange(n) == n - 1
    features = {
        ACTION: episode.actions,
        **feature_map.to_features(episode.obs),
        "next.reward": episode.rewards,
        "next.done": last,
        "next.success": last & bool(labels["success"]),
    }
    return EpisodeFrames(features=features, task=task, labels=labels)


def _describe(feature_map: FeatureMap) -> str:
    parts = [f"observation.state {feature_map.state_sizes}"]
    if feature_map.env_keys:
        pairs = zip(feature_map.env_keys, feature_map.env_sizes, strict=True)
        env = ", ".join(f"{key} ({size})" for key, size in pairs)
        parts.append(f"observation.environment_state from {env}")
    images = zip(feature_map.cameras, feature_map.image_shapes, strict=True)
    parts += [f"{camera}_image {shape}" for camera, shape in images]
    return "; ".join(parts)


def _check_episode(episode: EpisodeData, where: str) -> None:
    if len(episode) == 0:
        raise DatasetError(f"{where} has no steps; every exported episode needs at least one")
    if episode.actions.shape[1] != ACTION_DIM:
        raise DatasetError(
            f"{where} has actions of shape {episode.actions.shape}; a LeRobot export of "
            f"dexdash data has the {ACTION_DIM}-dim bimanual action (N, {ACTION_DIM})"
        )
    if not episode.obs:
        raise DatasetError(
            f"{where} has no observations (recorded without them, e.g. collect --no_obs); "
            "the export needs robot0_eef_pos, robot0_eef_quat and robot0_eef_hand (an eval "
            "records them with --dataset_obs)"
        )


def export_lerobot(
    sources: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    task: str | None = None,
    overwrite: bool = False,
) -> ExportResult:
    """Write the demos of the HDF5 files `sources` as a LeRobotDataset at `out` (a new
    folder; with `overwrite` an existing one is replaced). `task` overrides the task string
    of every episode. The dataset is built beside `out` and renamed when whole."""
    out = Path(out)
    if not sources:
        raise DatasetError("no source to export; give one or more robomimic HDF5 files")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} already exists; pass overwrite (--overwrite) to replace it")
    if not out.parent.is_dir():
        raise DatasetError(f"{out}: parent directory {out.parent} does not exist")
    partial = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.partial")
    partial.mkdir()
    try:
        result = _write(sources, partial, task=task)
        if out.exists():
            shutil.rmtree(out)
        partial.rename(out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return ExportResult(out, result.n_episodes, result.n_frames, result.features, result.tasks)


def _write(sources: Sequence[str | os.PathLike], root: Path, *, task: str | None) -> ExportResult:
    writer: LeRobotWriter | None = None
    first: tuple[FeatureMap, str] | None = None
    tasks: list[str] = []
    for source in map(Path, sources):
        with DatasetReader(source) as reader:
            episode_task = task if task is not None else task_string(reader.env_args)
            for demo in reader.demo_names:
                where = f"{source.name} {demo}"
                episode = reader.episode(demo)
                _check_episode(episode, where)
                feature_map = FeatureMap.of_observations(episode.obs, where=where)
                if first is None:
                    first = (feature_map, where)
                    writer = LeRobotWriter(root, feature_map=feature_map)
                elif feature_map != first[0]:
                    raise DatasetError(
                        f"{where} has features {_describe(feature_map)}, but {first[1]} has "
                        f"{_describe(first[0])}; every episode of a LeRobotDataset has the "
                        "same features"
                    )
                assert writer is not None
                writer.write_episode(_frames(episode, feature_map, episode_task, where))
                if episode_task not in tasks:
                    tasks.append(episode_task)
    if writer is None or first is None:
        names = ", ".join(str(s) for s in sources)
        raise DatasetError(f"{names}: no demos to export (data/ holds no demo_<i>)")
    info = writer.close()
    return ExportResult(
        root, info["total_episodes"], info["total_frames"], tuple(info["features"]), tuple(tasks)
    )


class _Chunks(io.RawIOBase):
    """A write-only stream that keeps what is written until it is taken."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        self._parts.append(bytes(data))
        return len(data)

    def take(self) -> bytes:
        data, self._parts = b"".join(self._parts), []
        return data


def iter_tar(root: Path, *, arcname: str) -> Iterator[bytes]:
    """The folder `root` as an uncompressed tar stream (members under `arcname/`), one
    file at a time."""
    chunks = _Chunks()
    with tarfile.open(fileobj=chunks, mode="w|") as tar:
        for path in sorted(root.rglob("*")):
            tar.add(path, arcname=f"{arcname}/{path.relative_to(root).as_posix()}", recursive=False)
            yield chunks.take()
    yield chunks.take()
