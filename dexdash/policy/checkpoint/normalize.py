"""Normalisation of observations and actions as robomimic does it, read from and written to
its stats dicts.

robomimic stores per-key affine maps `x_norm = (x - offset) / scale`:

- observations: `{"offset", "scale"}` (robomimic 0.5) or `{"mean", "std"}` (0.3, 0.4): the
  same map, applied as its robomimic version applies it (`float64_first`): 0.4 and 0.5 cast
  the observation to float32 first and normalise in float32; 0.3 normalises in float64 and
  casts the result. A scale of 0
  (which robomimic never writes: it adds 1e-3 to every std) is read as 1 rather than divided
  by.
- actions: `{"offset", "scale"}` (0.5 only; 0.3/0.4 policies act unnormalised). robomimic
  multiplies the float32 network output by the float64 stats (`ActionNormalizer`): the
  action comes back float64, and a stored scale is used as it is, 0 included.

The writers produce what robomimic's own training writes: `obs_stats` in the form of a
given robomimic version, and `min_max_stats` with robomimic's rule for a dimension that never
moves (scale 1, offset its value), so that every normalised action lies in
[-0.999999, 0.999999].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ROBOMIMIC_VERSIONS",
    "ActionNormalizer",
    "ObsNormalizer",
    "flat_obs",
    "min_max_stats",
    "obs_normalizer",
    "obs_stats",
]

# The robomimic versions whose checkpoint forms dexdash writes (`dexdash train
# --robomimic_version`); the newest is the default.
ROBOMIMIC_VERSIONS = ("0.3", "0.4", "0.5")
# robomimic's min_max maps [min, max] onto this range, and treats a dimension whose range is
# below MIN_MAX_EPS as constant (`robomimic.utils.dataset`, action normalisation).
MIN_MAX_LIMIT = 0.999999
MIN_MAX_EPS = 1e-4
# The smallest std a trained policy normalises an observation dimension by. A dimension that
# barely moves in the demonstrations (a hand held at one pose, a box's roll at rest) would
# otherwise turn simulation noise of a fraction of a millimetre into several standard
# deviations at run time, and the policy would act on inputs it has never seen.
MIN_OBS_STD = 0.01


@dataclass(frozen=True, eq=False)
class ObsNormalizer:
    """The affine map of one flat feature vector. `float64_first`: robomimic 0.3's order
    (normalise in float64, then cast); else 0.4's and 0.5's (cast to float32, then
    normalise)."""

    offset: np.ndarray
    scale: np.ndarray
    float64_first: bool = False

    @classmethod
    def identity(cls, dim: int, *, float64_first: bool = False) -> ObsNormalizer:
        dtype = np.float64 if float64_first else np.float32
        return cls(np.zeros(dim, dtype), np.ones(dim, dtype), float64_first=float64_first)

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any], *, float64_first: bool = False) -> ObsNormalizer:
        """From `{"offset", "scale"}` (0.5) or `{"mean", "std"}` (0.3, 0.4), any leading 1s;
        `float64_first` for robomimic 0.3's files (see the class)."""
        if "offset" in stats and "scale" in stats:
            offset, scale = stats["offset"], stats["scale"]
        elif "mean" in stats and "std" in stats:
            offset, scale = stats["mean"], stats["std"]
        else:
            raise ValueError(
                f"normalization stats have keys {sorted(stats)}; expected offset/scale "
                "(robomimic 0.5) or mean/std (0.3, 0.4)"
            )
        dtype = np.float64 if float64_first else np.float32
        offset = np.asarray(offset, dtype=dtype).reshape(-1)
        scale = np.asarray(scale, dtype=dtype).reshape(-1)
        if offset.shape != scale.shape:
            raise ValueError(f"offset shape {offset.shape} != scale shape {scale.shape}")
        scale = np.where(scale == 0, dtype(1.0), scale).astype(dtype)
        return cls(offset, scale, float64_first=float64_first)

    @classmethod
    def concat(cls, parts: Sequence[ObsNormalizer], *, float64_first: bool) -> ObsNormalizer:
        """One map of the parts side by side; no parts (a policy that reads images only)
        is the map of no features."""
        dtype = np.float64 if float64_first else np.float32
        if not parts:
            return cls.identity(0, float64_first=float64_first)
        return cls(
            np.concatenate([p.offset for p in parts]).astype(dtype),
            np.concatenate([p.scale for p in parts]).astype(dtype),
            float64_first=float64_first,
        )

    @property
    def dim(self) -> int:
        return int(self.offset.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """The normalised float32 features of raw observation values `x`."""
        if self.float64_first:
            return ((np.asarray(x, np.float64) - self.offset) / self.scale).astype(np.float32)
        return (np.asarray(x, np.float32) - self.offset) / self.scale


@dataclass(frozen=True, eq=False)
class ActionNormalizer:
    """robomimic 0.5's action map: `action = output * scale + offset`, in float64."""

    offset: np.ndarray
    scale: np.ndarray

    @classmethod
    def identity(cls, dim: int) -> ActionNormalizer:
        return cls(np.zeros(dim), np.ones(dim))

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> ActionNormalizer:
        if "offset" not in stats or "scale" not in stats:
            raise ValueError(f"action stats have keys {sorted(stats)}; expected offset/scale")
        offset = np.asarray(stats["offset"], np.float64).reshape(-1)
        scale = np.asarray(stats["scale"], np.float64).reshape(-1)
        if offset.shape != scale.shape:
            raise ValueError(f"offset shape {offset.shape} != scale shape {scale.shape}")
        return cls(offset, scale)

    @classmethod
    def concat(cls, parts: Sequence[ActionNormalizer]) -> ActionNormalizer:
        return cls(
            np.concatenate([p.offset for p in parts]), np.concatenate([p.scale for p in parts])
        )

    @property
    def dim(self) -> int:
        return int(self.offset.shape[0])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """Training targets: `(action - offset) / scale` (a constant dim has scale 1)."""
        return ((np.asarray(x, np.float64) - self.offset) / self.scale).astype(np.float32)

    def unnormalize(self, x: np.ndarray) -> np.ndarray:
        """The float64 actions of float32 network outputs `x`."""
        return np.asarray(x, np.float64) * self.scale + self.offset


def obs_stats(x: np.ndarray, *, form: str = "0.5", min_std: float = MIN_OBS_STD) -> dict:
    """Obs stats of samples `x` (N, ...) in the form robomimic `form` reads, as (1, D) lists:
    `{"offset", "scale"}` (0.5) or `{"mean", "std"}` (0.3, 0.4); the std floored at
    `min_std` (see MIN_OBS_STD)."""
    if form not in ROBOMIMIC_VERSIONS:
        raise ValueError(f"robomimic version {form!r}; allowed: {', '.join(ROBOMIMIC_VERSIONS)}")
    x = np.asarray(x, np.float64).reshape(x.shape[0], -1)
    mean = x.mean(axis=0, keepdims=True)
    std = np.maximum(x.std(axis=0, keepdims=True), min_std)
    if form == "0.5":
        return {
            "offset": mean.astype(np.float32).tolist(),
            "scale": std.astype(np.float32).tolist(),
        }
    return {"mean": mean.tolist(), "std": std.tolist()}


def min_max_stats(x: np.ndarray) -> dict[str, list[list[float]]]:
    """Action stats mapping samples `x` (N, D) onto [-0.999999, 0.999999] by robomimic 0.5's
    min_max rule: `{"offset", "scale"}` (1, D) lists; a dimension whose range is below 1e-4
    gets scale 1 and offset its minimum (so it normalises to 0 exactly)."""
    x = np.asarray(x, np.float32).reshape(x.shape[0], -1)
    low = x.min(axis=0, keepdims=True)
    high = x.max(axis=0, keepdims=True)
    span = high - low
    constant = span < MIN_MAX_EPS
    span = np.where(constant, np.float32(2 * MIN_MAX_LIMIT), span)
    scale = (span / np.float32(2 * MIN_MAX_LIMIT)).astype(np.float32)
    offset = (low + np.float32(MIN_MAX_LIMIT) * scale).astype(np.float32)
    offset = np.where(constant, low, offset)
    return {"offset": offset.tolist(), "scale": scale.tolist()}


def obs_normalizer(
    obs_keys: Sequence[str],
    dims: Mapping[str, int],
    stats: Mapping[str, Mapping[str, Any]] | None,
    *,
    float64_first: bool = False,
) -> ObsNormalizer:
    """The normaliser of the concatenation of `obs_keys` (identity for keys without stats);
    `float64_first` for robomimic 0.3's files (see `ObsNormalizer`)."""
    given = {
        key: ObsNormalizer.from_stats(stats[key], float64_first=float64_first)
        for key in obs_keys
        if stats and key in stats
    }
    parts = []
    for key in obs_keys:
        part = given.get(key) or ObsNormalizer.identity(dims[key], float64_first=float64_first)
        if part.dim != dims[key]:
            raise ValueError(
                f"normalization stats of {key!r} have {part.dim} dims; the key has {dims[key]}"
            )
        parts.append(part)
    return ObsNormalizer.concat(parts, float64_first=float64_first)


def flat_obs(
    obs: Mapping[str, Any], obs_keys: Sequence[str], dims: Mapping[str, int]
) -> np.ndarray:
    """The concatenation of `obs[k]` for `obs_keys` (float64, as the env gives them), checked
    against their dims."""
    missing = [k for k in obs_keys if k not in obs]
    if missing:
        raise ValueError(
            f"observation lacks key(s) {', '.join(missing)} the policy needs; "
            f"it has: {', '.join(sorted(obs)) or '(none)'}"
        )
    parts = []
    for key in obs_keys:
        value = np.asarray(obs[key], np.float64).reshape(-1)
        if value.shape[0] != dims[key]:
            raise ValueError(
                f"observation {key!r} has {value.shape[0]} values; the policy expects {dims[key]}"
            )
        parts.append(value)
    return np.concatenate(parts) if parts else np.zeros(0)  # images only: no flat part
