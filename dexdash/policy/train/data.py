"""The samples `dexdash train` learns from: a robomimic HDF5's demos, windowed as robomimic's
SequenceDataset windows them.

The sample at step `t` of a demo holds observations `t-To+1 .. t` and actions
`t-To+1 .. t-To+Tp`, the first frame repeated before the demo's start and the last one after
its end (`To = Tp = 1` for bc).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dexdash.contract import ACTION_DIM, LOW_DIM_OBS_KEYS
from dexdash.errors import DatasetError
from dexdash.io.hdf5 import DatasetReader

__all__ = ["SequenceData", "read_demos", "sequence_index"]


POINTNET_POINTS = 1000  # DexCap's PointNet trains on a random 1000 points per cloud


@dataclass(frozen=True, eq=False)
class SequenceData:
    """All demos' normalised low-dim obs (N, D), vision obs (N, ...) by key (uint8 images,
    float32 clouds) and actions (N, A), and per-sample index windows."""

    obs: np.ndarray
    actions: np.ndarray
    obs_index: np.ndarray
    action_index: np.ndarray
    vision: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.obs_index.shape[0])

    def batch(
        self, rows: np.ndarray, *, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """obs (B, To, D), vision (B, To, ...) and actions (B, Tp, A) of samples `rows`.

        A cloud of more than 1000 points gives a random 1000 of them from `rng`, the same
        ones for the whole batch (as DexCap's PointNet draws one `randperm` per forward)."""
        index = self.obs_index[rows]
        vision = {}
        for key, values in self.vision.items():
            if values.ndim == 3 and values.shape[1] > POINTNET_POINTS:
                if rng is None:
                    raise ValueError("subsampling point clouds needs a generator")
                keep = np.sort(rng.choice(values.shape[1], POINTNET_POINTS, replace=False))
                vision[key] = values[index[:, :, None], keep[None, None, :]]
            else:
                vision[key] = values[index]
        return self.obs[index], vision, self.actions[self.action_index[rows]]


def sequence_index(
    lengths: list[int], *, observation_horizon: int, prediction_horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Global row indices of every sample's obs window (Ns, To) and action window (Ns, Tp)."""
    obs_windows, action_windows = [], []
    start = 0
    for n in lengths:
        t = np.arange(n)[:, None]
        first = t - observation_horizon + 1
        obs_rows = np.clip(first + np.arange(observation_horizon), 0, n - 1)
        action_rows = np.clip(first + np.arange(prediction_horizon), 0, n - 1)
        obs_windows.append(obs_rows + start)
        action_windows.append(action_rows + start)
        start += n
    return np.concatenate(obs_windows), np.concatenate(action_windows)


def _file_obs_keys(path: Path, demo: str) -> list[str]:
    with h5py.File(path, "r") as f:
        group = f["data"][demo].get("obs")
        return sorted(group.keys()) if isinstance(group, h5py.Group) else []


def _obs_keys(path: Path, demo: str, requested: list[str] | None) -> list[str]:
    available = _file_obs_keys(path, demo)
    if requested is not None:
        missing = [k for k in requested if k not in available]
        if missing:
            raise DatasetError(
                f"{path} {demo}: no obs key(s) {', '.join(missing)}; "
                f"it has: {', '.join(available) or '(none)'}"
            )
        return list(requested)
    keys = [k for k in LOW_DIM_OBS_KEYS if k in available]
    if not keys:
        raise DatasetError(
            f"{path} {demo}: none of the low-dim obs keys {', '.join(LOW_DIM_OBS_KEYS)} "
            f"is recorded (it has: {', '.join(available) or 'no obs group'}); "
            "record the dataset with observations"
        )
    return keys


def read_demos(path: Path, requested: list[str] | None) -> tuple[dict, list[str], list[Any]]:
    """The dataset's env args, its low-dim obs keys (`requested`, else every one dexdash
    records) and its demos; DatasetError for what cannot be trained on."""
    with DatasetReader(path) as reader:
        if not reader.demo_names:
            raise DatasetError(f"{path}: holds no demos to train on")
        keys = _obs_keys(path, reader.demo_names[0], requested)
        episodes = [reader.episode(name, obs_keys=keys) for name in reader.demo_names]
        env_args = reader.env_args
    for name, episode in zip(reader.demo_names, episodes, strict=True):
        if episode.actions.shape[1] != ACTION_DIM:
            raise DatasetError(
                f"{path} {name}: actions have {episode.actions.shape[1]} dims; "
                f"dexdash policies act in {ACTION_DIM}"
            )
        if len(episode) == 0:
            raise DatasetError(f"{path} {name}: has no steps")
    return env_args, keys, episodes
