"""The perturbation factors a run can be given (`--perturb NAME=VALUE`): one registry,
`FACTORS`, of typed and bounded factors.

A factor is applied in one of two places, as its `Factor.where` says:

- `"env"`: the sim env changes its MuJoCo model and data at each reset, drawn from the
  episode's seed (`dexdash.sim.perturb`): the objects' initial-pose ranges and mass, the
  friction, the lights, the policy's cameras, distractor objects, the table's colour;
- `"loop"`: the episode loop applies a plan transform (`dexdash.transforms`) to what the
  policy is given or what the env is given: observation noise, action noise, action delay.

A run's perturbation is a dict `{name: value}` (`check_perturb` makes and checks it); it is
the `perturb` option, the env's `perturb` kwarg (so the episode HDF5's `env_args` records it
and a replay rebuilds the same env) and the stats' `Perturb`. Every factor at its `identity`
leaves the episode as it is; the env and the loop draw from generators of their own, so
the task's initial scene of a seed is the same under every factor but `object_pose_scale`
(which widens or narrows that same draw about its range's centre): a perturbed run pairs
episode by episode with its unperturbed control on the same seeds.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, cast

from dexdash.errors import SpecError
from dexdash.transforms import NOISY_KEYS, ActionDelay, ActionNoise, ObservationNoise, Transform

__all__ = [
    "DEFAULT_GRID",
    "FACTORS",
    "Factor",
    "check_grid",
    "check_perturb",
    "env_part",
    "factor",
    "factors_help",
    "loop_transforms",
    "parse_levels",
]

Value = float | int | dict[str, float]


@dataclass(frozen=True)
class Factor:
    """One perturbation factor: its value's bounds (`low` to `high`, inclusive; an `integer`
    or a float), the value that changes nothing, its unit, where it is applied and what it
    does physically."""

    name: str
    low: float
    high: float
    identity: float
    unit: str
    where: Literal["env", "loop"]
    help: str
    integer: bool = False
    per_key: bool = False  # the value may be a {obs key: value} object

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        unit = f" {self.unit}" if self.unit else ""
        keys = " (or a JSON object of obs key -> std)" if self.per_key else ""
        return f"{self.name}: {kind} in [{self.low:g}, {self.high:g}]{unit}{keys}"

    def check(self, value: Any, *, flag: str = "--perturb") -> Value:
        """`value` as this factor takes it, or a SpecError saying its range."""
        if self.per_key and isinstance(value, Mapping):
            unknown = [k for k in value if k not in NOISY_KEYS]
            if unknown or not value:
                raise SpecError(
                    f"{flag} {self.name}: the keys must be noisy obs keys "
                    f"({', '.join(NOISY_KEYS)}); got {sorted(map(str, value)) or 'none'}"
                )
            return {str(k): float(self._number(v, flag)) for k, v in sorted(value.items())}
        return self._number(value, flag)

    def _number(self, value: Any, flag: str) -> float | int:
        wrong = (
            f"{flag} {self.name} must be {self.describe().split(': ', 1)[1]}; got {value!r}; "
            f"the factors:\n{factors_help()}"
        )
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise SpecError(wrong)
        if self.integer:
            if not isinstance(value, numbers.Integral) and not float(value).is_integer():
                raise SpecError(wrong)
            number: float | int = int(float(value))
        else:
            number = float(value)
        if not math.isfinite(number) or not self.low <= number <= self.high:
            raise SpecError(wrong)
        return number


def _factor(*args: Any, **kwargs: Any) -> tuple[str, Factor]:
    factor = Factor(*args, **kwargs)
    return factor.name, factor


FACTORS: dict[str, Factor] = dict(
    [
        _factor(
            "object_pose_scale", 0.0, 3.0, 1.0, "", "env",
            "scales the task objects' initial-pose ranges (x, y, yaw) about their centres: "
            "0 puts every object at its range's centre, 2 draws from ranges twice as wide",
        ),
        _factor(
            "object_mass_scale", 0.1, 5.0, 1.0, "", "env",
            "multiplies the mass and inertia of every task object on a free joint",
        ),
        _factor(
            "friction_scale", 0.1, 5.0, 1.0, "", "env",
            "multiplies the friction coefficients of every geom (the contacts' friction, "
            "the larger of the two geoms', scales alike)",
        ),
        _factor(
            "light_scale", 0.0, 4.0, 1.0, "", "env",
            "multiplies the intensity of the scene's lights and of the headlight",
        ),
        _factor(
            "light_shift", 0.0, 90.0, 0.0, "deg", "env",
            "turns each light's direction by this angle, towards a side drawn per episode",
        ),
        _factor(
            "camera_shift_m", 0.0, 0.3, 0.0, "m", "env",
            "moves each camera the policy sees through (its image and point-cloud cameras) "
            "by this distance in a direction drawn per episode",
        ),
        _factor(
            "camera_rotate_deg", 0.0, 45.0, 0.0, "deg", "env",
            "turns each camera the policy sees through by this angle about an axis drawn "
            "per episode",
        ),
        _factor(
            "distractors", 0, 8, 0, "objects", "env",
            "adds this many small free objects on the table, placed per episode clear of "
            "the task's objects",
            integer=True,
        ),
        _factor(
            "table_color", 0.0, 1.0, 0.0, "", "env",
            "blends the table's colour towards a colour drawn per episode (0: its own, 1: "
            "the drawn colour)",
        ),
        _factor(
            "obs_noise_std", 0.0, 0.5, 0.0, "m or rad", "loop",
            "adds Gaussian noise of this standard deviation to the low-dim observations the "
            "policy is given (eef positions, hand joints, object position; per key with an "
            "object); what the env records stays exact",
            per_key=True,
        ),
        _factor(
            "action_noise_std", 0.0, 0.5, 0.0, "m or rad", "loop",
            "adds Gaussian noise of this standard deviation to the palm positions and hand "
            "joint targets the env is given (the recorded actions are the noisy ones)",
        ),
        _factor(
            "action_delay_steps", 0, 20, 0, "steps", "loop",
            "gives the env the policy's action of this many control steps (50 ms each) "
            "before (the first action until then)",
            integer=True,
        ),
    ]
)  # fmt: skip

# `--robustness default`: a level or two of every factor, each clearly away from its identity.
DEFAULT_GRID: dict[str, tuple[Value, ...]] = {
    "object_pose_scale": (2.0,),
    "object_mass_scale": (3.0,),
    "friction_scale": (0.3,),
    "light_scale": (0.3,),
    "light_shift": (45.0,),
    "camera_shift_m": (0.05,),
    "camera_rotate_deg": (10.0,),
    "distractors": (3,),
    "table_color": (1.0,),
    "obs_noise_std": (0.01,),
    "action_noise_std": (0.01,),
    "action_delay_steps": (2,),
}


def factors_help() -> str:
    """Every factor and its range, one per line (what an error about a factor lists)."""
    return "\n".join(f"  {f.describe()}" for f in FACTORS.values())


def factor(name: Any, *, flag: str = "--perturb") -> Factor:
    """The factor `name`, or a SpecError listing the factors and their ranges."""
    found = FACTORS.get(name) if isinstance(name, str) else None
    if found is None:
        raise SpecError(f"{flag}: unknown factor {name!r}; the factors:\n{factors_help()}")
    return found


def _pair(text: str, flag: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise SpecError(
            f"{flag} takes NAME=VALUE, e.g. friction_scale=0.5; got {text!r}; the factors:\n"
            f"{factors_help()}"
        )
    return name.strip(), value.strip()


def _value_text(text: str, flag: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        raise SpecError(f"{flag}: {text!r} is not a number (or a JSON object)") from None


def check_perturb(flag: str, value: Any) -> dict[str, Value]:
    """A run's perturbation, `{name: value}` in `FACTORS` order: from a mapping (JSON text,
    a job's `perturb`) or NAME=VALUE strings (the command line); SpecError names an unknown
    factor or a value out of its range, and lists the factors with their ranges."""
    if value is None:
        return {}
    if isinstance(value, str) and value.lstrip().startswith("{"):
        value = _value_text(value, flag)
    if isinstance(value, str):
        value = [value]
    if isinstance(value, Mapping):
        given = dict(value)
    elif isinstance(value, Iterable):
        given = {}
        for text in value:
            if not isinstance(text, str):
                raise SpecError(f"{flag} takes NAME=VALUE strings or an object; got {text!r}")
            name, number = _pair(text, flag)
            given[name] = _value_text(number, flag)
    else:
        raise SpecError(f"{flag} must be an object of factor -> value; got {value!r}")
    checked = {name: factor(name, flag=flag).check(v, flag=flag) for name, v in given.items()}
    return {name: checked[name] for name in FACTORS if name in checked}


def parse_levels(flag: str, texts: Iterable[str]) -> dict[str, tuple[Value, ...]]:
    """`--robustness NAME=V1,V2 NAME2=V3` (or `default`: `DEFAULT_GRID`) as {name: levels},
    each level checked; SpecError says what is wrong and lists the factors."""
    texts = list(texts)
    if texts == ["default"]:
        return dict(DEFAULT_GRID)
    if not texts:
        raise SpecError(f"{flag} needs NAME=V1,V2 ... or 'default'; the factors:\n{factors_help()}")
    grid: dict[str, tuple[Value, ...]] = {}
    for text in texts:
        name, values = _pair(text, flag)
        known = factor(name, flag=flag)
        levels = [_value_text(v, flag) for v in values.split(",") if v.strip()]
        if not levels:
            raise SpecError(f"{flag} {name}: give one level or more, e.g. {name}=V1,V2")
        grid[name] = tuple(known.check(level, flag=flag) for level in levels)
    return check_grid(flag, grid)


def check_grid(flag: str, grid: Mapping[str, Iterable[Any]]) -> dict[str, tuple[Value, ...]]:
    """A robustness run's factors, {name: levels}, each level checked (at least one factor,
    each with one level or more, none repeated)."""
    if not grid:
        raise SpecError(f"{flag} needs at least one factor; the factors:\n{factors_help()}")
    out: dict[str, tuple[Value, ...]] = {}
    for name, levels in grid.items():
        known = factor(name, flag=flag)
        if isinstance(levels, str | bytes | Mapping) or not isinstance(levels, Iterable):
            raise SpecError(f"{flag} {name}: levels must be a list; got {levels!r}")
        checked = tuple(known.check(level, flag=flag) for level in levels)
        if not checked:
            raise SpecError(f"{flag} {name}: give one level or more")
        if len({json.dumps(c, sort_keys=True) for c in checked}) != len(checked):
            raise SpecError(f"{flag} {name}: a level is given twice: {list(checked)}")
        out[name] = checked
    return out


def env_part(perturb: Mapping[str, Value]) -> dict[str, Value]:
    """The factors of `perturb` the sim env applies."""
    return {n: v for n, v in perturb.items() if FACTORS[n].where == "env"}


def loop_transforms(perturb: Mapping[str, Value]) -> tuple[Transform, ...]:
    """The plan transforms of the factors of `perturb` the episode loop applies (none for a
    factor at its identity)."""
    out: list[Transform] = []
    noise = perturb.get("obs_noise_std")
    if isinstance(noise, Mapping):
        out += [ObservationNoise(std=std, keys=(key,)) for key, std in noise.items() if std]
    elif noise:
        out.append(ObservationNoise(std=float(noise)))
    action_std = cast(float, perturb.get("action_noise_std", 0.0))
    if action_std:
        out.append(ActionNoise(std=float(action_std)))
    delay = cast(int, perturb.get("action_delay_steps", 0))
    if delay:
        out.append(ActionDelay(steps=int(delay)))
    return tuple(out)
