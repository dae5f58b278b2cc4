"""Per-key affine normalisation, `x_norm = (x - offset) / scale`, read from and written to
robomimic's stats dicts.

robomimic writes obs stats as `{"mean", "std"}` (v0.3) or `{"offset", "scale"}` (v0.4) and
action stats as `{"offset", "scale"}`; both forms mean the same affine map and both are read.
A scale below `MIN_SCALE` (a constant dimension) is replaced by 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MIN_SCALE = 1e-6


@dataclass(frozen=True, eq=False)
class Normalizer:
    """The affine map of one flat feature vector (float32 offset and scale of equal shape)."""

    offset: np.ndarray
    scale: np.ndarray

    @classmethod
    def identity(cls, dim: int) -> Normalizer:
        return cls(np.zeros(dim, np.float32), np.ones(dim, np.float32))

    @classmethod
    def from_arrays(cls, offset: Any, scale: Any) -> Normalizer:
        offset = np.asarray(offset, dtype=np.float32).reshape(-1)
        scale = np.asarray(scale, dtype=np.float32).reshape(-1)
        if offset.shape != scale.shape:
            raise ValueError(f"offset shape {offset.shape} != scale shape {scale.shape}")
        scale = np.where(np.abs(scale) < MIN_SCALE, np.float32(1.0), scale).astype(np.float32)
        return cls(offset, scale)

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> Normalizer:
        """From `{"mean", "std"}` or `{"offset", "scale"}` (lists or arrays, any leading 1s)."""
        if "offset" in stats and "scale" in stats:
            return cls.from_arrays(stats["offset"], stats["scale"])
        if "mean" in stats and "std" in stats:
            return cls.from_arrays(stats["mean"], stats["std"])
        raise ValueError(
            f"normalization stats have keys {sorted(stats)}; expected mean/std or offset/scale"
        )

    @classmethod
    def concat(cls, parts: Sequence[Normalizer]) -> Normalizer:
        return cls(
            np.concatenate([p.offset for p in parts]).astype(np.float32),
            np.concatenate([p.scale for p in parts]).astype(np.float32),
        )

    @property
    def dim(self) -> int:
        return int(self.offset.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, np.float32) - self.offset) / self.scale).astype(np.float32)

    def unnormalize(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, np.float64) * self.scale + self.offset


# The smallest std a trained policy normalises an observation dimension by. A dimension that
# barely moves in the demonstrations (a hand held at one pose, a box's roll at rest) would
# otherwise turn simulation noise of a fraction of a millimetre into several standard
# deviations at run time, and the policy would act on inputs it has never seen.
MIN_OBS_STD = 0.01


def mean_std_stats(x: np.ndarray, *, min_std: float = MIN_OBS_STD) -> dict[str, list]:
    """robomimic v0.3 obs stats of samples `x` (N, D): `{"mean", "std"}` as (1, D) lists,
    the std floored at `min_std`."""
    x = np.asarray(x, np.float64).reshape(x.shape[0], -1)
    return {
        "mean": x.mean(axis=0, keepdims=True).tolist(),
        "std": np.maximum(x.std(axis=0, keepdims=True), min_std).tolist(),
    }


def min_max_stats(x: np.ndarray) -> dict[str, list]:
    """robomimic v0.4 action stats mapping `x` (N, D) onto [-1, 1]: `{"offset", "scale"}`."""
    x = np.asarray(x, np.float64).reshape(x.shape[0], -1)
    low, high = x.min(axis=0, keepdims=True), x.max(axis=0, keepdims=True)
    return {"offset": ((high + low) / 2).tolist(), "scale": ((high - low) / 2).tolist()}


def obs_normalizer(
    obs_keys: Sequence[str],
    dims: Mapping[str, int],
    stats: Mapping[str, Mapping[str, Any]] | None,
) -> Normalizer:
    """The normaliser of the concatenation of `obs_keys` (identity for keys without stats)."""
    parts = []
    for key in obs_keys:
        if stats and key in stats:
            part = Normalizer.from_stats(stats[key])
            if part.dim != dims[key]:
                raise ValueError(
                    f"normalization stats of {key!r} have {part.dim} dims; the key has {dims[key]}"
                )
            parts.append(part)
        else:
            parts.append(Normalizer.identity(dims[key]))
    return Normalizer.concat(parts)


def flat_obs(
    obs: Mapping[str, Any], obs_keys: Sequence[str], dims: Mapping[str, int]
) -> np.ndarray:
    """The concatenation of `obs[k]` for `obs_keys`, checked against their dims (float32)."""
    missing = [k for k in obs_keys if k not in obs]
    if missing:
        raise ValueError(
            f"observation lacks key(s) {', '.join(missing)} the policy needs; "
            f"it has: {', '.join(sorted(obs)) or '(none)'}"
        )
    parts = []
    for key in obs_keys:
        value = np.asarray(obs[key], np.float32).reshape(-1)
        if value.shape[0] != dims[key]:
            raise ValueError(
                f"observation {key!r} has {value.shape[0]} values; the policy expects {dims[key]}"
            )
        parts.append(value)
    return np.concatenate(parts)
