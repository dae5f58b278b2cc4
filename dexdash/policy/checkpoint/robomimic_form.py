"""The checkpoint robomimic's own training writes, per robomimic version, for dexdash's
training to write the same (torch-free).

robomimic's versions differ in what a checkpoint holds and how it is read:

- `model`: the bare state dict (0.3, 0.4); `{"nets", "optimizers", "lr_schedulers"}`, plus
  `"ema"` for a diffusion policy (0.5).
- obs stats: `{"mean", "std"}` applied in float64 (0.3) or float32 (0.4); `{"offset",
  "scale"}` in float32 (0.5).
- action stats: none, the actions are the network's output (0.3, 0.4); `{"offset", "scale"}`
  per `train.action_keys` (0.5).
- `shape_metadata` records `use_depths` from 0.4; `env_metadata` gets `"lang": None` in 0.5.
- diffusion policy exists from 0.5 on.

dexdash writes 0.5 by default and records what it wrote under `DEXDASH_KEY` (its version,
the form, the GroupNorm groups of a UNet, whether robomimic builds that UNet), which
robomimic ignores.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from dexdash.policy.algos import ALGOS
from dexdash.policy.algos import algo as algo_named
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.normalize import ROBOMIMIC_VERSIONS

__all__ = [
    "DEFAULT_VERSION",
    "check_version",
    "env_metadata",
    "model_entry",
    "shape_metadata",
    "variable_state",
    "version_config",
]

DEFAULT_VERSION = "0.5"
# `train` keys robomimic added in 0.5 (0.3 and 0.4 neither write nor read them).
_TRAIN_KEYS_SINCE_05 = (
    "action_keys",
    "action_config",
    "normalize_weights_by_ds_size",
    "max_grad_norm",
)


def check_version(version: str, algo: str) -> str:
    """`version` if dexdash writes that robomimic form of an `algo` checkpoint; ValueError
    saying what is allowed."""
    if version not in ROBOMIMIC_VERSIONS:
        raise ValueError(f"robomimic version {version!r}; allowed: {', '.join(ROBOMIMIC_VERSIONS)}")
    index = ROBOMIMIC_VERSIONS.index
    since = algo_named(algo).robomimic_since
    if index(version) < index(since):
        older = [a.name for a in ALGOS.values() if index(a.robomimic_since) <= index(version)]
        raise ValueError(
            f"robomimic {version} has no {algo} (added in {since}); write it as "
            f"robomimic {since}, or train {' or '.join(older)} for an older robomimic"
        )
    return version


def version_config(config: Mapping[str, Any], *, version: str, dataset: os.PathLike | str) -> dict:
    """`config` as robomimic `version`'s training writes it: `train.data` a list of
    `{"path"}` (0.5) or a path string (0.3, 0.4), which have no action keys either."""
    out = cfg.merge(config, None)
    if version == "0.5":
        out["train"]["data"] = [{"path": os.fspath(dataset)}]
        return out
    out["train"]["data"] = os.fspath(dataset)
    for key in _TRAIN_KEYS_SINCE_05:
        out["train"].pop(key, None)
    return out


def shape_metadata(
    action_dim: int,
    shapes: Mapping[str, Sequence[int]],
    *,
    version: str,
    images: bool = False,
) -> dict[str, Any]:
    """`shape_metadata` of obs `shapes` (images as (3, H, W)): keys sorted, as robomimic
    writes them (and robomimic concatenates features in this order)."""
    keys = sorted(shapes)
    meta: dict[str, Any] = {
        "ac_dim": int(action_dim),
        "all_shapes": {k: [int(d) for d in shapes[k]] for k in keys},
        "all_obs_keys": keys,
        "use_images": bool(images),
    }
    if version != "0.3":
        meta["use_depths"] = False
    return meta


def env_metadata(env_args: Mapping[str, Any], *, version: str) -> dict[str, Any]:
    """The dataset's env args as robomimic `version` stores them (0.5 adds `lang`)."""
    meta = dict(env_args)
    if version == "0.5":
        meta.setdefault("lang", None)
    return meta


def model_entry(
    nets: Mapping[str, Any],
    *,
    version: str,
    with_ema: bool = False,
    ema: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The checkpoint's `model`: the state dict bare (0.3, 0.4), or wrapped with (empty)
    optimizer and scheduler states and, `with_ema` (an algorithm that keeps them, e.g. a
    diffusion policy), its `ema` weights (None when EMA is off) (0.5)."""
    if version != "0.5":
        return dict(nets)
    entry: dict[str, Any] = {"nets": dict(nets), "optimizers": {}, "lr_schedulers": {}}
    if with_ema:
        entry["ema"] = None if ema is None else dict(ema)
    return entry


def variable_state(epoch: int) -> dict[str, Any]:
    """robomimic 0.5's `variable_state` after `epoch` (no validation or rollouts)."""
    return {
        "epoch": int(epoch),
        "best_valid_loss": None,
        "best_return": None,
        "best_success_rate": None,
    }
