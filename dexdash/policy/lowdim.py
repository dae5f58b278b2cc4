"""The low-dim interface of a checkpoint: which obs keys, their sizes, their normalisation.

Torch-free (only `load_weights` acts on a torch module), so a server checks it from metadata.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import CheckpointError
from dexdash.policy import config as cfg
from dexdash.policy.checkpoint import OBS_MODALITIES, Checkpoint
from dexdash.policy.normalize import ActionNormalizer, ObsNormalizer, flat_obs, obs_normalizer

if TYPE_CHECKING:
    from torch import nn


@dataclass(frozen=True, eq=False)
class LowDimSpec:
    """Observation keys (in feature order), their flat sizes and the obs/action normalisers."""

    obs_keys: tuple[str, ...]
    obs_dims: dict[str, int]
    obs_normalizer: ObsNormalizer
    action_normalizer: ActionNormalizer

    @property
    def obs_dim(self) -> int:
        return sum(self.obs_dims.values())

    def features(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The normalised, concatenated low-dim features (obs_dim,) float32 of one observation."""
        return self.obs_normalizer.normalize(flat_obs(obs, self.obs_keys, self.obs_dims))


def _check_modalities(ckpt: Checkpoint) -> None:
    for group in ("obs", "goal"):
        modalities = cfg.get(ckpt.config, f"observation.modalities.{group}", None) or {}
        for modality, keys in modalities.items():
            if keys and (group == "goal" or modality != "low_dim"):
                raise CheckpointError(
                    ckpt.path,
                    f"reads {group} {modality} observations ({', '.join(keys)}); dexdash "
                    f"policies take low_dim obs only (of {', '.join(OBS_MODALITIES)})",
                )


def feature_keys(ckpt: Checkpoint) -> tuple[str, ...]:
    """The obs keys in the order their features are concatenated: robomimic's, the key order
    of `shape_metadata["all_shapes"]` (which robomimic writes sorted), restricted to the
    config's observation keys; the config's order when the metadata has no shapes."""
    keys = ckpt.low_dim_keys
    shapes = ckpt.shape_metadata.get("all_shapes")
    if not shapes:
        return keys
    return tuple(k for k in shapes if k in keys)


def action_normalizer(ckpt: Checkpoint) -> ActionNormalizer:
    """robomimic 0.5's action map from `action_normalization_stats`, its keys concatenated in
    `train.action_keys` order (identity when there are no stats: robomimic 0.3 and 0.4)."""
    stats = ckpt.action_normalization_stats
    if not stats:
        return ActionNormalizer.identity(ckpt.action_dim)
    action_keys = list(cfg.get(ckpt.config, "train.action_keys", None) or [cfg.ACTION_KEY])
    missing = [k for k in action_keys if k not in stats]
    if missing:
        if len(stats) == 1 and action_keys == [cfg.ACTION_KEY]:
            action_keys = list(stats)  # one action vector, under another name
        else:
            raise CheckpointError(
                ckpt.path,
                f"action_normalization_stats has keys {', '.join(stats)}; train.action_keys "
                f"names {', '.join(missing)} too",
            )
    action_config = cfg.get(ckpt.config, "train.action_config", None) or {}
    parts = []
    for key in action_keys:
        fmt = (action_config.get(key) or {}).get("format")
        if fmt is not None:
            raise CheckpointError(
                ckpt.path,
                f"train.action_config[{key!r}].format is {fmt!r}: robomimic converts that "
                "action at run time, which dexdash does not; supported: plain action vectors",
            )
        try:
            parts.append(ActionNormalizer.from_stats(stats[key]))
        except ValueError as exc:
            raise CheckpointError(
                ckpt.path, f"action_normalization_stats[{key!r}]: {exc}"
            ) from None
    normalizer = ActionNormalizer.concat(parts)
    if normalizer.dim != ckpt.action_dim:
        raise CheckpointError(
            ckpt.path,
            f"action_normalization_stats have {normalizer.dim} dims in all; actions have "
            f"{ckpt.action_dim}",
        )
    return normalizer


def lowdim_spec(ckpt: Checkpoint) -> LowDimSpec:
    """The `LowDimSpec` of a checkpoint; CheckpointError for image or goal inputs, bad stats."""
    _check_modalities(ckpt)
    keys = feature_keys(ckpt)
    if not keys:
        raise CheckpointError(ckpt.path, "the config names no low_dim observation keys")
    dims = {k: ckpt.obs_dim(k) for k in keys}
    try:
        obs_norm = obs_normalizer(
            keys,
            dims,
            ckpt.obs_normalization_stats,
            float64_first=ckpt.robomimic_version == "0.3",
        )
    except ValueError as exc:
        raise CheckpointError(ckpt.path, f"obs_normalization_stats: {exc}") from None
    return LowDimSpec(keys, dims, obs_norm, action_normalizer(ckpt))


def load_weights(ckpt: Checkpoint, module: nn.Module, state_dict: Any, what: str) -> None:
    """`module.load_state_dict(state_dict)`, strict; CheckpointError listing mismatched keys."""
    if not isinstance(state_dict, Mapping):
        raise CheckpointError(ckpt.path, f"{what} is a {type(state_dict).__name__}; expected dict")
    expected = set(module.state_dict())
    got = set(state_dict)
    missing, unexpected = sorted(expected - got), sorted(got - expected)
    if missing or unexpected:

        def listing(names: list[str]) -> str:
            return ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")

        parts = [f"missing {listing(missing)}"] if missing else []
        parts += [f"unexpected {listing(unexpected)}"] if unexpected else []
        raise CheckpointError(
            ckpt.path,
            f"{what} does not match the network the config describes: {'; '.join(parts)}",
        )
    try:
        module.load_state_dict(dict(state_dict), strict=True)
    except RuntimeError as exc:
        detail = str(exc).strip().splitlines()
        raise CheckpointError(
            ckpt.path,
            f"{what} does not fit the network the config describes: "
            f"{'; '.join(line.strip() for line in detail[1:4]) or detail[0]}",
        ) from None
