"""Safe reading and writing of robomimic checkpoint dicts (`.pth`).

Files are always opened with `torch.load(path, map_location="cpu", weights_only=True)`: a
file that holds pickled Python objects other than tensors and plain containers is refused,
and nothing in it runs. `trust_checkpoint=True` lifts that for files the user vouches for.
`read_checkpoint(path)` reads the same dict without torch, weights as shape-and-dtype stubs
(`dexdash.policy.checkpoint.torch_file`): what a server checks before it queues a job. torch
is imported only when a file is loaded or saved.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import CheckpointError
from dexdash.policy.algos import ALGOS, SUPPORTED_ALGOS
from dexdash.policy.base import CheckpointInfo
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.normalize import ROBOMIMIC_VERSIONS
from dexdash.policy.checkpoint.torch_file import (
    LEGACY_MAGIC,
    ZIP_MAGIC,
    ArchiveTooLarge,
    UnsafePickleError,
    check_archive,
    read_torch_file,
)

REQUIRED_KEYS = ("model", "config", "algo_name", "env_metadata", "shape_metadata")
OBS_MODALITIES = ("low_dim", "rgb", "depth", "scan")
# The top-level key under which dexdash's training records what robomimic's keys cannot (its
# version, the robomimic form it wrote, GroupNorm groups); robomimic ignores unknown keys.
DEXDASH_KEY = "dexdash"

_GLOBAL_RE = re.compile(r"GLOBAL ([\w.]+)")


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A validated robomimic checkpoint dict, with `config` parsed from its JSON string."""

    path: Path
    algo_name: str
    config: dict[str, Any]
    model: dict[str, Any]
    env_metadata: dict[str, Any]
    shape_metadata: dict[str, Any]
    obs_normalization_stats: dict[str, Any] | None
    action_normalization_stats: dict[str, Any] | None
    raw: dict[str, Any]

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """Every observation key the policy reads, low-dim ones first."""
        modalities = cfg.get(self.config, "observation.modalities.obs", None)
        if isinstance(modalities, Mapping):
            keys: list[str] = []
            for modality in OBS_MODALITIES:
                keys += [k for k in modalities.get(modality) or () if k not in keys]
            for modality, names in modalities.items():
                if modality not in OBS_MODALITIES:
                    keys += [k for k in names or () if k not in keys]
            return tuple(keys)
        return tuple(self.shape_metadata.get("all_obs_keys") or ())

    @property
    def low_dim_keys(self) -> tuple[str, ...]:
        """The low-dim observation keys in the order their features are concatenated."""
        keys = cfg.get(self.config, "observation.modalities.obs.low_dim", None)
        if keys is None:
            return self.obs_keys
        return tuple(keys)

    @property
    def dexdash_metadata(self) -> dict[str, Any]:
        """What dexdash's training recorded in the file (`DEXDASH_KEY`); {} for others'."""
        value = self.raw.get(DEXDASH_KEY)
        return dict(value) if isinstance(value, Mapping) else {}

    @property
    def robomimic_version(self) -> str:
        """The robomimic version whose checkpoint form this file has ("0.3", "0.4", "0.5"):
        what dexdash recorded when it wrote the file, else read from its form: 0.5 wraps the
        weights (`model["nets"]`), 0.4 stores them bare and records `use_depths`, 0.3 has
        neither. The versions apply the observation stats differently (`ObsNormalizer`)."""
        written = self.dexdash_metadata.get("robomimic_version")
        if written in ROBOMIMIC_VERSIONS:
            return str(written)
        if "nets" in self.model:
            return "0.5"
        return "0.4" if "use_depths" in self.shape_metadata else "0.3"

    @property
    def flavor(self) -> str:
        """Whose code wrote the file: "dexcap" for DexCap's robomimic fork (its diffusion
        policy executes another window of each chunk), else "robomimic" (robomimic or
        dexdash). The fork's files (of an algorithm it writes) are told by what they lack:
        an `env_metadata` (it saves {}), `variable_state`, optimizer state and dexdash's
        record."""
        if (
            ALGOS[self.algo_name].dexcap
            and not self.env_metadata
            and "variable_state" not in self.raw
            and "optimizers" not in self.model
            and not self.dexdash_metadata
        ):
            return "dexcap"
        return "robomimic"

    @property
    def action_dim(self) -> int:
        return int(self.shape_metadata["ac_dim"])

    @property
    def horizon(self) -> int | None:
        value = cfg.get(self.config, "experiment.rollout.horizon", None)
        return None if value is None else int(value)

    def obs_shape(self, key: str) -> tuple[int, ...]:
        """The shape of `key` from `shape_metadata["all_shapes"]` (images: (3, H, W))."""
        shapes = self.shape_metadata.get("all_shapes") or {}
        if key not in shapes:
            raise CheckpointError(
                self.path,
                f"shape_metadata.all_shapes has no entry for obs key {key!r}; "
                f"it has: {', '.join(shapes) or '(none)'}",
            )
        return tuple(int(d) for d in shapes[key])

    def obs_dim(self, key: str) -> int:
        """The flat size of `key` from `shape_metadata["all_shapes"]`."""
        return math.prod(self.obs_shape(key))

    def info(self, source: str | None = None) -> CheckpointInfo:
        """The `CheckpointInfo` of this file (`source` defaults to its path)."""
        return CheckpointInfo(
            source=str(self.path) if source is None else source,
            path=self.path,
            algo_name=self.algo_name,
            env_metadata=dict(self.env_metadata),
            obs_keys=self.obs_keys,
            horizon=self.horizon,
            config=self.config,
            shape_metadata=self.shape_metadata,
            action_dim=self.action_dim,
        )


def _unsafe_detail(message: str) -> str:
    found = sorted(set(_GLOBAL_RE.findall(message)))
    return f" (it references {', '.join(found)})" if found else ""


def _refused(detail: str) -> str:
    return (
        "needs unsafe unpickling: it holds pickled Python objects other than tensors "
        f"and plain containers{detail}, which could run code when loaded; it was refused and "
        "nothing in it ran. Load it only if you trust where it came from "
        "(trust_checkpoint=True, or --trust-checkpoint)"
    )


def _check_file(path: Path) -> None:
    """Raise CheckpointError unless `path` is a readable torch.save file (by its magic)."""
    if not path.exists():
        raise CheckpointError(path, "no such file")
    if path.is_dir():
        raise CheckpointError(path, "is a directory; expected a .pth checkpoint file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(LEGACY_MAGIC))
    except OSError as exc:
        raise CheckpointError(path, f"cannot read the file: {exc.strerror or exc}") from None
    if not (head.startswith(ZIP_MAGIC) or head == LEGACY_MAGIC):
        raise CheckpointError(
            path,
            "not a torch checkpoint file (neither a torch.save zip archive nor a legacy "
            "torch.save file)",
        )
    if head.startswith(ZIP_MAGIC):
        try:
            with zipfile.ZipFile(path) as archive:
                check_archive(archive)  # before torch (or anything) expands a member
        except ArchiveTooLarge as exc:
            raise CheckpointError(path, f"refused unread: {exc}") from None
        except (zipfile.BadZipFile, OSError) as exc:
            raise CheckpointError(path, f"not a torch checkpoint file ({exc})") from None


def _torch_load(path: Path, *, trust_checkpoint: bool) -> Any:
    import torch

    _check_file(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=not trust_checkpoint)
    except Exception as exc:  # torch.load raises many kinds for a bad file
        message = str(exc)
        if not trust_checkpoint and "Weights only load failed" in message:
            raise CheckpointError(path, _refused(_unsafe_detail(message))) from None
        first_line = message.strip().splitlines()[0] if message.strip() else type(exc).__name__
        raise CheckpointError(
            path, f"not a torch checkpoint file (torch.load failed: {first_line})"
        ) from None


def _read_without_torch(path: Path) -> Any:
    _check_file(path)
    try:
        return read_torch_file(path)
    except UnsafePickleError as exc:
        raise CheckpointError(path, _refused(f" ({exc})")) from None
    except OSError as exc:
        raise CheckpointError(path, f"cannot read the file: {exc.strerror or exc}") from None
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(
            path, f"not a torch checkpoint file (it does not unpickle: {first_line})"
        ) from None


def _parse_config(path: Path, raw: Any) -> dict[str, Any]:
    if isinstance(raw, Mapping):
        return dict(raw)
    if not isinstance(raw, str):
        raise CheckpointError(
            path, f"'config' is a {type(raw).__name__}; expected a JSON string (or a dict)"
        )
    try:
        config = json.loads(raw)
    except ValueError as exc:
        raise CheckpointError(path, f"'config' is not valid JSON: {exc}") from None
    if not isinstance(config, dict):
        raise CheckpointError(path, f"'config' is a JSON {type(config).__name__}; expected object")
    return config


def _mapping(path: Path, data: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = data[key]
    if not isinstance(value, Mapping):
        raise CheckpointError(path, f"{key!r} is a {type(value).__name__}; expected a dict")
    return dict(value)


def checkpoint_from_dict(path: str | os.PathLike, data: Any) -> Checkpoint:
    """Validate a loaded checkpoint dict (keys, algorithm, action size) and wrap it."""
    path = Path(path)
    if not isinstance(data, Mapping):
        raise CheckpointError(
            path, f"holds a {type(data).__name__}; expected a robomimic checkpoint dict"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(
            path,
            f"missing key(s) {', '.join(missing)}; a robomimic checkpoint has "
            f"{', '.join(REQUIRED_KEYS)} (it has: {', '.join(map(str, data)) or '(none)'})",
        )
    algo_name = data["algo_name"]
    if algo_name not in SUPPORTED_ALGOS:
        raise CheckpointError(
            path, f"unsupported algo_name {algo_name!r}; supported: {', '.join(SUPPORTED_ALGOS)}"
        )
    config = _parse_config(path, data["config"])
    config_algo = config.get("algo_name", algo_name)
    if config_algo != algo_name:
        raise CheckpointError(
            path, f"algo_name is {algo_name!r} but the config says {config_algo!r}"
        )
    shape_metadata = _mapping(path, data, "shape_metadata")
    ac_dim = shape_metadata.get("ac_dim")
    if ac_dim is None:
        raise CheckpointError(path, "shape_metadata has no 'ac_dim'")
    if int(ac_dim) != ACTION_DIM:
        raise CheckpointError(
            path, f"action dim is {ac_dim}; dexdash envs take {ACTION_DIM}-dim actions"
        )
    stats = {}
    for key in ("obs_normalization_stats", "action_normalization_stats"):
        value = data.get(key)
        if value is not None and not isinstance(value, Mapping):
            raise CheckpointError(path, f"{key!r} is a {type(value).__name__}; expected a dict")
        stats[key] = None if value is None else dict(value)
    return Checkpoint(
        path=path,
        algo_name=algo_name,
        config=config,
        model=_mapping(path, data, "model"),
        env_metadata=_mapping(path, data, "env_metadata"),
        shape_metadata=shape_metadata,
        obs_normalization_stats=stats["obs_normalization_stats"],
        action_normalization_stats=stats["action_normalization_stats"],
        raw=dict(data),
    )


def load_checkpoint(path: str | os.PathLike, *, trust_checkpoint: bool = False) -> Checkpoint:
    """Open a robomimic `.pth` safely and validate it; CheckpointError names what is wrong."""
    path = Path(path)
    return checkpoint_from_dict(path, _torch_load(path, trust_checkpoint=trust_checkpoint))


def read_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """`load_checkpoint` without torch: the same checks, the weights as `TensorStub`s."""
    path = Path(path)
    return checkpoint_from_dict(path, _read_without_torch(path))


def _plain(value: Any) -> Any:
    """Stats as nested lists of floats (what `weights_only=True` reads back)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if hasattr(value, "detach") and hasattr(value, "tolist"):  # a torch.Tensor
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_checkpoint(
    path: str | os.PathLike,
    *,
    algo_name: str,
    config: Mapping[str, Any],
    model: Mapping[str, Any],
    env_metadata: Mapping[str, Any],
    shape_metadata: Mapping[str, Any],
    obs_normalization_stats: Mapping[str, Any] | None = None,
    action_normalization_stats: Mapping[str, Any] | None = None,
    variable_state: Mapping[str, Any] | None = None,
    dexdash_metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write a robomimic checkpoint dict atomically (temp file, then rename); return the path.

    `config` is stored as a JSON string and the stats as nested lists, so the file opens with
    `torch.load(weights_only=True)` here and in robomimic.
    """
    path = Path(path)
    data: dict[str, Any] = {
        "model": dict(model),
        "config": json.dumps(config),
        "algo_name": algo_name,
        "env_metadata": _plain(env_metadata),
        "shape_metadata": _plain(shape_metadata),
    }
    if obs_normalization_stats is not None:
        data["obs_normalization_stats"] = _plain(obs_normalization_stats)
    if action_normalization_stats is not None:
        data["action_normalization_stats"] = _plain(action_normalization_stats)
    if variable_state is not None:
        data["variable_state"] = _plain(variable_state)
    if dexdash_metadata is not None:
        data[DEXDASH_KEY] = _plain(dexdash_metadata)
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(data, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
