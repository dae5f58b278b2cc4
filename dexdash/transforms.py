"""What a run changes between the env and the policy: observation transforms, action
transforms and env perturbations, declared as entries of the plan (`RunPlan.transforms`).

Each entry is a frozen, keyword-only dataclass whose fields are its settings (as mjlab's
term configs declare `noise`, `clip`, `scale`), with a `kind` naming it in JSON. The
episode loop (`dexdash.rollout.episode`) applies a plan's entries in one place and in their
order: `reset(env, rng)` after each reset, `observation(obs, rng)` on what the policy is
given (the env's own observation is what is recorded and shown), `action(action, rng)` on
what the env is given (and recorded: a replay of the recorded actions is the episode). `rng`
is the row's generator, seeded by its episode's seed, so an episode is perturbed alike
whichever process or batch row runs it. A transform with memory across the steps of an
episode (`ActionDelay`) gives each episode its own copy from `for_episode()`.

A new factor is one class here (override the methods it changes) and one entry in
`TRANSFORMS`; a perturbation factor users name (`--perturb`) is one entry of
`dexdash.perturbation.FACTORS` too.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from dexdash.contract import (
    LEFT_HAND_SLICE,
    LEFT_POS_SLICE,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_OBJECT_POS,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
)
from dexdash.errors import SpecError

if TYPE_CHECKING:
    from dexdash.env import Env

__all__ = [
    "TRANSFORMS",
    "ActionDelay",
    "ActionNoise",
    "ObservationNoise",
    "Transform",
    "transform_from_json",
    "transform_to_json",
    "transforms_from_json",
]

Observation = Mapping[str, np.ndarray]


@dataclass(frozen=True, kw_only=True)
class Transform:
    """One plan entry; each method leaves its input as it is unless overridden."""

    kind: ClassVar[str] = ""

    def for_episode(self) -> Transform:
        """What applies this entry in one episode: itself, or a fresh copy holding the
        episode's memory (called once per episode, before `reset`)."""
        return self

    def reset(self, env: Env, rng: np.random.Generator) -> None:
        """The env has been seeded and reset for a new episode (an env perturbation)."""

    def observation(self, obs: Observation, rng: np.random.Generator) -> Observation:
        """The observation the policy is given instead of `obs` (never changed in place)."""
        return obs

    def action(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The action the env is given instead of the policy's `action`."""
        return action


def _check_std(kind: str, std: Any) -> None:
    number = isinstance(std, int | float) and not isinstance(std, bool)
    if not number or not math.isfinite(std) or std < 0:
        raise SpecError(f"{kind}: std must be a number >= 0; got {std!r}")


# The readings that are measured positions (quaternions stay exact: noise would
# denormalise them).
NOISY_KEYS = (OBS_EEF_POS, OBS_EEF_HAND, OBS_OBJECT_POS)


@dataclass(frozen=True, kw_only=True)
class ObservationNoise(Transform):
    """Gaussian noise of standard deviation `std` added to the observations `keys`."""

    kind: ClassVar[str] = "obs_noise"
    std: float
    keys: tuple[str, ...] = NOISY_KEYS

    def __post_init__(self) -> None:
        _check_std(self.kind, self.std)
        object.__setattr__(self, "keys", tuple(self.keys))

    def observation(self, obs: Observation, rng: np.random.Generator) -> Observation:
        if self.std <= 0:
            return obs
        noisy = dict(obs)
        for key in self.keys:
            if key in noisy:
                value = noisy[key]
                noisy[key] = value + rng.normal(0.0, self.std, np.shape(value))
        return noisy


# The action's measured quantities: palm positions (metres) and hand joint targets
# (radians); the quaternions are left exact (the env normalises them, noise would only
# turn them).
NOISY_ACTION_SLICES = (RIGHT_POS_SLICE, LEFT_POS_SLICE, RIGHT_HAND_SLICE, LEFT_HAND_SLICE)


@dataclass(frozen=True, kw_only=True)
class ActionNoise(Transform):
    """Gaussian noise of standard deviation `std` added to the commanded palm positions
    (metres) and hand joint targets (radians) the env is given."""

    kind: ClassVar[str] = "action_noise"
    std: float

    def __post_init__(self) -> None:
        _check_std(self.kind, self.std)

    def action(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.std <= 0:
            return action
        noisy = np.array(action, dtype=np.float64)
        for part in NOISY_ACTION_SLICES:
            noisy[part] += rng.normal(0.0, self.std, part.stop - part.start)
        return noisy


@dataclass(frozen=True, kw_only=True)
class ActionDelay(Transform):
    """The env is given the policy's action of `steps` control steps before (the first
    action until then): a controller that acts late."""

    kind: ClassVar[str] = "action_delay"
    steps: int

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise SpecError(f"action_delay: steps must be an int >= 0; got {self.steps!r}")

    def for_episode(self) -> Transform:
        return _DelayLine(self.steps) if self.steps else self


class _DelayLine(Transform):
    """One episode's `ActionDelay`: the last `steps` + 1 actions the policy gave."""

    def __init__(self, steps: int) -> None:
        self._given: collections.deque[np.ndarray] = collections.deque(maxlen=steps + 1)

    def action(self, action: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if not self._given:  # before the first action there is none older to give
            self._given.extend([action] * (self._given.maxlen or 1))
        else:
            self._given.append(action)
        return self._given[0]


TRANSFORMS: dict[str, type[Transform]] = {
    cls.kind: cls for cls in (ObservationNoise, ActionNoise, ActionDelay)
}


def transform_to_json(transform: Transform) -> dict[str, Any]:
    """`{"kind": ..., <field>: <value>, ...}` (tuples as lists)."""
    out: dict[str, Any] = {"kind": transform.kind}
    for f in dataclasses.fields(transform):
        value = getattr(transform, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def transform_from_json(data: Mapping[str, Any]) -> Transform:
    """The entry `transform_to_json` wrote; SpecError names an unknown kind or field."""
    fields = dict(data)
    kind = fields.pop("kind", None)
    cls = TRANSFORMS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise SpecError(f"unknown transform kind {kind!r}; known: {', '.join(sorted(TRANSFORMS))}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise SpecError(
            f"transform {kind!r} has no field(s) {', '.join(unknown)}; "
            f"its fields: {', '.join(sorted(names))}"
        )
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    try:
        return cls(**values)
    except TypeError as exc:
        raise SpecError(f"transform {kind!r}: {exc}") from None


def transforms_from_json(data: Sequence[Mapping[str, Any]] | None) -> tuple[Transform, ...]:
    """A plan's entries from their JSON list (None: none)."""
    return tuple(transform_from_json(d) for d in data or ())
