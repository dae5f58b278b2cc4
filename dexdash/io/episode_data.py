"""One demo or rollout as robomimic's HDF5 holds it (`EpisodeData`), checked on creation:
every array numeric with N steps first, observation keys plain names, attributes plain
values."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.errors import DatasetError

__all__ = ["RESERVED_ATTRS", "EpisodeData", "attr_value"]

# Attributes of a demo group that are the format's own, not an episode's extras.


RESERVED_ATTRS = ("num_samples", "model_file")
_NUMERIC_KINDS = "biuf"


def attr_value(key: str, value: Any) -> str | int | float | bool:
    """A per-demo attribute as a plain Python str/int/float/bool."""
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode()
    if isinstance(value, np.generic) and value.ndim == 0:
        value = value.item()
    if isinstance(value, str | int | float | bool):
        return value
    raise DatasetError(
        f"episode attr {key!r} has type {type(value).__name__}; allowed: str, int, float, bool"
    )


def _numeric(name: str, value: Any, ndim: int | None = None, dtype: Any = None) -> np.ndarray:
    array = np.asarray(value) if dtype is None else np.asarray(value, dtype=dtype)
    if array.dtype.kind not in _NUMERIC_KINDS:
        raise DatasetError(f"{name} has dtype {array.dtype}; allowed: bool, integer or float")
    if ndim is not None and array.ndim != ndim:
        raise DatasetError(f"{name} must be {ndim}-D; got shape {array.shape}")
    if ndim is None and array.ndim < 1:
        raise DatasetError(f"{name} must have a step dimension (N, ...); got a scalar")
    return array


def _check_obs_key(group: str, key: object) -> None:
    if not isinstance(key, str) or not key or "/" in key:
        raise DatasetError(
            f"{group} key {key!r} is not allowed; keys are non-empty str without '/'"
        )


@dataclass(frozen=True, eq=False)
class EpisodeData:
    """One demo or rollout: N steps of actions, states, rewards, dones and observations."""

    actions: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray] = field(default_factory=dict)
    next_obs: dict[str, np.ndarray] = field(default_factory=dict)
    model_file: str | None = None
    attrs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        actions = _numeric("actions", self.actions, ndim=2)
        if actions.dtype.kind == "b":
            raise DatasetError("actions has dtype bool; allowed: integer or float")
        states = _numeric("states", self.states, ndim=2, dtype=np.float64)
        rewards = _numeric("rewards", self.rewards, ndim=1, dtype=np.float64)
        dones = _numeric("dones", self.dones, ndim=1)
        if dones.dtype.kind == "f" and not np.all(np.isin(dones, (0.0, 1.0))):
            raise DatasetError("dones holds values other than 0 and 1; allowed: 0/1 or bool")
        dones = dones.astype(np.int64)
        obs: dict[str, np.ndarray] = {}
        next_obs: dict[str, np.ndarray] = {}
        for group, source, target in (
            ("obs", self.obs, obs),
            ("next_obs", self.next_obs, next_obs),
        ):
            for key, value in source.items():
                _check_obs_key(group, key)
                target[key] = _numeric(f"{group}[{key!r}]", value)
        if self.model_file is not None and not isinstance(self.model_file, str):
            raise DatasetError(
                f"model_file has type {type(self.model_file).__name__}; allowed: str or None"
            )
        attrs = {}
        for key, value in self.attrs.items():
            if not isinstance(key, str) or key in RESERVED_ATTRS:
                raise DatasetError(
                    f"episode attr name {key!r} is not allowed; names are str other than "
                    f"{', '.join(RESERVED_ATTRS)}"
                )
            attrs[key] = attr_value(key, value)

        n = actions.shape[0]
        arrays = {"actions": actions, "states": states, "rewards": rewards, "dones": dones}
        arrays.update({f"obs[{k!r}]": v for k, v in obs.items()})
        arrays.update({f"next_obs[{k!r}]": v for k, v in next_obs.items()})
        for name, array in arrays.items():
            if array.shape[0] != n:
                raise DatasetError(
                    f"{name} has shape {array.shape} but actions has shape {actions.shape}; "
                    f"every array's first dimension must be the number of steps N={n}"
                )
        checked: tuple[tuple[str, Any], ...] = (
            ("actions", actions),
            ("states", states),
            ("rewards", rewards),
            ("dones", dones),
            ("obs", obs),
            ("next_obs", next_obs),
            ("attrs", attrs),
        )
        for name, value in checked:
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return int(self.actions.shape[0])
