"""Write and read robomimic HDF5 datasets and rollout files.

Layout (see FORMATS.md)::

    data/                  attrs: total (int), env_args (JSON str)
    data/demo_{i}/         attrs: num_samples (int), model_file (optional MJCF str), extras
        actions (N, A)  states (N, S)  rewards (N,)  dones (N,)
        obs/<key> (N, ...)  next_obs/<key> (N, ...)
    mask/<filter_key>      demo names as bytes

An episode's arrays are an `EpisodeData` (`dexdash.io.episode_data`, checked there).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dexdash.closing import Closing
from dexdash.errors import DatasetError
from dexdash.io.episode_data import RESERVED_ATTRS, EpisodeData, attr_value

__all__ = ["DatasetReader", "DatasetWriter", "EpisodeData", "read_env_args", "update_demo_attrs"]

_DEMO_RE = re.compile(r"demo_(\d+)")
_IMAGE_GZIP_LEVEL = 4
_MAX_LISTED = 20


def _listing(names: Sequence[str]) -> str:
    """`a, b, c` (at most _MAX_LISTED names), or `(none)`."""
    if not names:
        return "(none)"
    shown = ", ".join(names[:_MAX_LISTED])
    if len(names) > _MAX_LISTED:
        shown += f", ... ({len(names)} in all)"
    return shown


def _is_scalar_attr(value: Any) -> bool:
    return isinstance(value, str | bytes | int | float | bool) or (
        isinstance(value, np.generic) and value.dtype.kind in "biufS"
    )


def _is_image(array: np.ndarray) -> bool:
    return array.dtype == np.uint8 and array.ndim == 4 and array.shape[0] > 0


class DatasetWriter(Closing):
    """Writes demos into a new robomimic HDF5 file, flushing after each one."""

    def __init__(self, path: str | os.PathLike, *, env_args: dict, overwrite: bool = False) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        try:
            env_args_json = json.dumps(env_args)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"env_args must be JSON-serialisable: {exc}") from None
        if self.path.is_dir():
            raise DatasetError(f"{self.path} is a directory; expected an HDF5 file path")
        if self.path.exists() and not overwrite:
            raise DatasetError(
                f"{self.path} already exists; refusing to replace recorded data "
                "(pass overwrite=True, or --overwrite, to replace it)"
            )
        if not self.path.parent.is_dir():
            raise DatasetError(f"{self.path}: parent directory {self.path.parent} does not exist")
        try:
            self._file = h5py.File(self.path, "w" if overwrite else "w-")
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot create HDF5 file: {exc}") from None
        data = self._file.create_group("data")
        data.attrs["total"] = 0
        data.attrs["env_args"] = env_args_json
        self._file.flush()

    def _open_file(self) -> h5py.File:
        if self._file is None:
            raise DatasetError(f"{self.path}: writer is closed")
        return self._file

    def _data(self) -> h5py.Group:
        return self._open_file()["data"]

    def write_episode(self, index: int, episode: EpisodeData) -> str:
        """Write `episode` as `data/demo_{index}`, flush, and return the demo name."""
        data = self._data()
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
            raise DatasetError(f"demo index must be an int >= 0; got {index!r}")
        if not isinstance(episode, EpisodeData):
            raise DatasetError(f"expected an EpisodeData; got {type(episode).__name__}")
        name = f"demo_{int(index)}"
        if name in data:
            raise DatasetError(f"{self.path}: {name} already written; each index is written once")
        group = data.create_group(name)
        try:
            group.attrs["num_samples"] = len(episode)
            if episode.model_file is not None:
                group.attrs["model_file"] = episode.model_file
            for key, value in episode.attrs.items():
                group.attrs[key] = value
            group.create_dataset("actions", data=episode.actions)
            group.create_dataset("states", data=episode.states)
            group.create_dataset("rewards", data=episode.rewards)
            group.create_dataset("dones", data=episode.dones)
            for sub, observations in (("obs", episode.obs), ("next_obs", episode.next_obs)):
                if not observations:
                    continue
                obs_group = group.create_group(sub)
                for key, value in observations.items():
                    if _is_image(value):
                        obs_group.create_dataset(
                            key,
                            data=value,
                            chunks=(1, *value.shape[1:]),
                            compression="gzip",
                            compression_opts=_IMAGE_GZIP_LEVEL,
                        )
                    else:
                        obs_group.create_dataset(key, data=value)
        except BaseException:
            del data[name]
            raise
        data.attrs["total"] = int(data.attrs["total"]) + len(episode)
        self._open_file().flush()
        return name

    def write_mask(self, name: str, demo_names: Sequence[str]) -> None:
        """Write `mask/<name>`: a filter key (e.g. "train") over demos already written."""
        data = self._data()
        if not isinstance(name, str) or not name or "/" in name:
            raise DatasetError(
                f"mask name {name!r} is not allowed; names are non-empty str without '/'"
            )
        if isinstance(demo_names, str):
            raise DatasetError("demo_names must be a sequence of demo names, not one str")
        names = list(demo_names)
        missing = [str(n) for n in names if not isinstance(n, str) or n not in data]
        if missing:
            raise DatasetError(
                f"mask {name!r} names demos not in {self.path}: {_listing(missing)}; "
                f"written: {_listing(_sorted_demos(data.keys()))}"
            )
        masks = self._open_file().require_group("mask")
        if name in masks:
            raise DatasetError(f"{self.path}: mask {name!r} already written")
        masks.create_dataset(name, data=np.array([n.encode() for n in names], dtype="S"))
        self._open_file().flush()

    def close(self) -> None:
        """Flush and close the file; safe to call more than once."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _sorted_demos(keys: Any) -> list[str]:
    """The `demo_<int>` names among `keys`, in numeric order."""
    demos = [k for k in keys if _DEMO_RE.fullmatch(k)]
    return sorted(demos, key=lambda k: int(k[5:]))


def _parse_env_args(path: Path, data: h5py.Group) -> dict:
    if "env_args" not in data.attrs:
        raise DatasetError(f"{path}: data has no 'env_args' attr; not a robomimic dataset")
    raw = data.attrs["env_args"]
    if isinstance(raw, bytes | np.bytes_):
        raw = bytes(raw).decode()
    try:
        env_args = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: data.attrs['env_args'] is not valid JSON: {exc}") from None
    if not isinstance(env_args, dict):
        raise DatasetError(
            f"{path}: data.attrs['env_args'] is a JSON {type(env_args).__name__}; "
            "expected an object"
        )
    return env_args


class DatasetReader(Closing):
    """Reads demos from a robomimic HDF5 file."""

    env_args: dict
    demo_names: list[str]
    total: int

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such file")
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: not a file")
        if not h5py.is_hdf5(self.path):
            raise DatasetError(f"{self.path}: not an HDF5 file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot open HDF5 file: {exc}") from None
        try:
            data = self._file.get("data")
            if not isinstance(data, h5py.Group):
                raise DatasetError(
                    f"{self.path}: no 'data' group; not a robomimic dataset "
                    f"(top level holds: {_listing(sorted(self._file.keys()))})"
                )
            self.env_args = _parse_env_args(self.path, data)
            self.demo_names = _sorted_demos(data.keys())
            if "total" in data.attrs:
                self.total = int(data.attrs["total"])
            else:
                self.total = sum(int(data[d]["actions"].shape[0]) for d in self.demo_names)
        except BaseException:
            self.close()
            raise

    def __len__(self) -> int:
        return len(self.demo_names)

    def _root(self) -> h5py.File:
        if self._file is None:
            raise DatasetError(f"{self.path}: reader is closed")
        return self._file

    def episode(self, demo: str | int, *, obs_keys: Sequence[str] | None = None) -> EpisodeData:
        """Load one demo by name ("demo_3") or index (3).

        `obs_keys=None` loads every observation key; `[]` loads none. A demo
        without `states`, `rewards` or `dones` (e.g. real-robot data) gets
        `states` of shape (N, 0) and zero rewards and dones. Demo attrs that are
        not scalars (arrays written by other tools) are left out of `attrs`.
        """
        data = self._root()["data"]
        name = f"demo_{demo}" if isinstance(demo, int | np.integer) else demo
        if name not in self.demo_names:
            raise DatasetError(
                f"{self.path}: unknown demo {demo!r}; valid: {_listing(self.demo_names)}"
            )
        group = data[name]
        where = f"{self.path} {name}"
        if "actions" not in group:
            raise DatasetError(f"{where}: no 'actions' dataset")
        actions = group["actions"][()]
        n = actions.shape[0]
        if "num_samples" in group.attrs and int(group.attrs["num_samples"]) != n:
            raise DatasetError(
                f"{where}: attr num_samples={int(group.attrs['num_samples'])} "
                f"but actions has shape {actions.shape}"
            )
        states = group["states"][()] if "states" in group else np.zeros((n, 0))
        rewards = group["rewards"][()] if "rewards" in group else np.zeros(n)
        dones = group["dones"][()] if "dones" in group else np.zeros(n, dtype=np.int64)

        obs_group = group.get("obs")
        next_group = group.get("next_obs")
        available = sorted(obs_group.keys()) if obs_group is not None else []
        if obs_keys is None:
            keys = available
        else:
            if isinstance(obs_keys, str):
                raise DatasetError("obs_keys must be a sequence of keys, not one str")
            keys = list(obs_keys)
            unknown = [k for k in keys if k not in available]
            if unknown:
                raise DatasetError(
                    f"{where}: unknown obs key(s) {', '.join(map(repr, unknown))}; "
                    f"valid: {_listing(available)}"
                )
        obs = {k: obs_group[k][()] for k in keys}
        next_obs = {
            k: next_group[k][()] for k in keys if next_group is not None and k in next_group
        }

        model_file = group.attrs.get("model_file")
        if isinstance(model_file, bytes | np.bytes_):
            model_file = bytes(model_file).decode()
        attrs = {
            k: v for k, v in group.attrs.items() if k not in RESERVED_ATTRS and _is_scalar_attr(v)
        }
        try:
            return EpisodeData(
                actions=actions,
                states=states,
                rewards=rewards,
                dones=dones,
                obs=obs,
                next_obs=next_obs,
                model_file=model_file,
                attrs=attrs,
            )
        except DatasetError as exc:
            raise DatasetError(f"{where}: {exc}") from None

    def mask(self, name: str) -> list[str]:
        """The demo names of filter key `name` (`mask/<name>`)."""
        root = self._root()
        masks = root.get("mask")
        valid = sorted(masks.keys()) if isinstance(masks, h5py.Group) else []
        if name not in valid:
            raise DatasetError(f"{self.path}: unknown mask {name!r}; valid: {_listing(valid)}")
        return [
            bytes(n).decode() if isinstance(n, bytes | np.bytes_) else str(n)
            for n in masks[name][()]
        ]

    def close(self) -> None:
        """Close the file; safe to call more than once."""
        if self._file is not None:
            self._file.close()
            self._file = None


def read_env_args(path: str | os.PathLike) -> dict:
    """The parsed `data.attrs["env_args"]` of the dataset at `path`."""
    with DatasetReader(path) as reader:
        return reader.env_args


def update_demo_attrs(path: str | os.PathLike, demo: str | int, attrs: dict[str, Any]) -> None:
    """Set per-demo attributes of an existing file in place (e.g. a corrected success label);
    the rest of the file is untouched."""
    name = demo if isinstance(demo, str) else f"demo_{int(demo)}"
    values = {key: attr_value(key, value) for key, value in attrs.items()}
    try:
        with h5py.File(path, "r+") as f:
            data = f.get("data")
            if data is None or name not in data:
                have = _sorted_demos(data.keys()) if data is not None else []
                raise DatasetError(f"{path}: no {name}; it holds {_listing(have)}")
            data[name].attrs.update(values)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot open the dataset for update: {exc}") from exc
