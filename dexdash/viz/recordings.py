"""Finished episodes for replay: found on disk, loaded from their HDF5 `states` into poses.

A recording's body poses are computed once, when it is first shown (`env.reset_to` each
stored state, then read `xpos`/`xquat`), so playing, pausing and scrubbing only index them.
An episode recorded with its point cloud (`obs/pointcloud`) keeps it too, subsampled for
display, so that the replay shows the cloud the policy saw at the replayed step.
"""

from __future__ import annotations

import os
import re
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexdash.errors import DatasetError, DexdashError
from dexdash.viz.channel import EpisodeKey
from dexdash.viz.models import ModelCache, ViewModel
from dexdash.viz.observations import POINTCLOUD_KEY, cloud_for_display

__all__ = ["Recording", "RecordingRef", "Recordings", "load_recording", "scan_runs_dir"]

# runs/<job_id>/episodes/episode_NNNN.hdf5 (dexdash.jobs.worker.episode_artifact_names)
EPISODES_DIR = "episodes"
_EPISODE_FILE_RE = re.compile(r"episode_(\d+)\.hdf5")
MAX_LOADED = 8


@dataclass(frozen=True)
class RecordingRef:
    """Where a finished episode is stored: an HDF5 file and, when it holds several, a demo."""

    key: EpisodeKey
    path: Path
    demo: str | None = None
    mtime_s: float = 0.0


@dataclass(frozen=True, eq=False)
class Recording:
    """A finished episode's body poses at each stored state (states[t]: before action t)."""

    ref: RecordingRef
    view_model: ViewModel
    body_pos_world_m: np.ndarray  # (N, n_body, 3) float32
    body_quat_world_wxyz: np.ndarray  # (N, n_body, 4) float32
    rewards: np.ndarray  # (N,)
    success: bool | None  # the episode's verdict (its `success` attr), when stored
    # The point cloud before each action, when recorded: per state, (n, 3) float32 world
    # metres and (n, 3) uint8 colours, at most MAX_CLOUD_POINTS (`cloud_for_display`).
    clouds: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None

    def __len__(self) -> int:
        return int(self.body_pos_world_m.shape[0])


def load_recording(ref: RecordingRef, models: ModelCache) -> Recording:
    """Read `ref`'s states and turn each into body poses with the episode's own model."""
    from dexdash.io.hdf5 import DatasetReader

    with DatasetReader(ref.path) as reader:
        demo = ref.demo
        if demo is None:  # the worker writes episode i as demo_i, alone in its file
            demo = f"demo_{ref.key.episode_index}"
            if demo not in reader.demo_names and len(reader) == 1:
                demo = reader.demo_names[0]
        try:
            episode = reader.episode(demo, obs_keys=[POINTCLOUD_KEY])
        except DatasetError:  # recorded without observations, or without a cloud
            episode = reader.episode(demo, obs_keys=[])
        env_args = reader.env_args
    states = episode.states
    if len(episode) == 0 or states.shape[1] == 0:
        raise DexdashError(
            f"{ref.path} {demo}: no simulator states to replay "
            f"({len(episode)} steps, state size {states.shape[1]})"
        )
    view_model = models.for_recording(env_args, episode.model_file, states[0])
    n_body = view_model.model.nbody
    pos = np.empty((len(states), n_body, 3), dtype=np.float32)
    quat = np.empty((len(states), n_body, 4), dtype=np.float32)
    with view_model.lock:
        env = view_model.env
        for t, state in enumerate(states):
            env.reset_to({"states": state})
            pos[t] = env.data.xpos
            quat[t] = env.data.xquat
    success = episode.attrs.get("success")
    cloud = episode.obs.get(POINTCLOUD_KEY)
    clouds = None
    if cloud is not None and len(cloud) == len(states):
        clouds = tuple(cloud_for_display(c) for c in cloud)
    return Recording(
        ref=ref,
        view_model=view_model,
        body_pos_world_m=pos,
        body_quat_world_wxyz=quat,
        rewards=episode.rewards,
        success=None if success is None else bool(success),
        clouds=clouds,
    )


def scan_runs_dir(runs_dir: Path) -> list[RecordingRef]:
    """Every `runs/<job_id>/episodes/episode_NNNN.hdf5`, newest first."""
    refs = []
    try:
        jobs = list(os.scandir(runs_dir))
    except FileNotFoundError:
        return []
    for job in jobs:
        if not job.is_dir():
            continue
        try:
            files = list(os.scandir(os.path.join(job.path, EPISODES_DIR)))
        except (FileNotFoundError, NotADirectoryError):
            continue
        for f in files:
            match = _EPISODE_FILE_RE.fullmatch(f.name)
            if match is None:
                continue
            try:
                mtime_s = f.stat().st_mtime
            except FileNotFoundError:  # replaced meanwhile
                continue
            key = EpisodeKey(job.name, int(match.group(1)))
            refs.append(RecordingRef(key, Path(f.path), None, mtime_s))
    refs.sort(key=lambda r: (r.mtime_s, r.key), reverse=True)
    return refs


def _plain_name(name: str) -> bool:
    """A single path component (job ids come from HTTP requests: no `..`, no `/`)."""
    return bool(name) and name not in (".", "..") and "/" not in name and "\\" not in name


class Recordings:
    """The finished episodes the viewer can replay, and the ones loaded (last `MAX_LOADED`).

    Loading runs on one background thread; `get()` returns the future of a recording."""

    def __init__(self, models: ModelCache, runs_dir: str | os.PathLike | None = None) -> None:
        self.runs_dir = None if runs_dir is None else Path(runs_dir)
        self._models = models
        self._added: dict[EpisodeKey, RecordingRef] = {}
        self._scanned: dict[EpisodeKey, RecordingRef] = {}
        self._loaded: OrderedDict[EpisodeKey, tuple[RecordingRef, Future[Recording]]] = (
            OrderedDict()
        )
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dexdash-replay")
        self.version = 0

    def add(self, ref: RecordingRef) -> None:
        with self._lock:
            self._added[ref.key] = ref
            self.version += 1

    def rescan(self) -> None:
        """Look for episode files under the runs directory again."""
        if self.runs_dir is None:
            return
        found = {r.key: r for r in scan_runs_dir(self.runs_dir)}
        with self._lock:
            if found.keys() != self._scanned.keys():
                self.version += 1
            self._scanned = found

    def refs(self) -> list[RecordingRef]:
        """All known recordings, newest first."""
        with self._lock:
            merged = {**self._scanned, **self._added}
        return sorted(merged.values(), key=lambda r: (r.mtime_s, r.key), reverse=True)

    def find(self, key: EpisodeKey) -> RecordingRef | None:
        """The recording of `key`: added, scanned, or its file in the runs directory."""
        with self._lock:
            ref = self._added.get(key) or self._scanned.get(key)
        if ref is None and self.runs_dir is not None and _plain_name(key.job_id):
            path = (
                self.runs_dir / key.job_id / EPISODES_DIR / f"episode_{key.episode_index:04d}.hdf5"
            )
            if path.is_file():
                ref = RecordingRef(key, path, None, path.stat().st_mtime)
        return ref

    def get(self, ref: RecordingRef) -> Future[Recording]:
        """The (possibly still loading) recording of `ref`; a changed file loads again."""
        with self._lock:
            held = self._loaded.get(ref.key)
            if held is not None and held[0] == ref:
                self._loaded.move_to_end(ref.key)
                return held[1]
            future = self._executor.submit(load_recording, ref, self._models)
            self._loaded[ref.key] = (ref, future)
            while len(self._loaded) > MAX_LOADED:
                self._loaded.popitem(last=False)
            return future

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
