"""The checks of the options whose values are more than a number or a path: the agent, the
env and its kwargs, the cameras, the device, a robot's address, a policy server's
observation map, an early-stopping rule and a timing model. Each converts a value (JSON
text to a dict, a name list to a tuple) or raises a `SpecError` naming the flag and what is
allowed."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

from dexdash.contract import CAMERAS
from dexdash.errors import SpecError

if TYPE_CHECKING:
    from dexdash.rollout.timing import TimingModel
    from dexdash.stats.early_stop import EarlyStop

__all__ = [
    "agent",
    "cameras",
    "device",
    "early_stop",
    "env_kwargs",
    "env_name",
    "json_object",
    "parse_device",
    "policy_obs_map",
    "robot",
    "timing",
]


def json_object(flag: str, value: Any, *, example: str) -> Mapping[Any, Any]:
    """A flag's JSON object: a mapping as it is, or JSON text parsed (SpecError naming
    `flag`, with `example`, for anything else)."""
    if isinstance(value, str | bytes):
        try:
            value = json.loads(value)
        except ValueError as exc:
            raise SpecError(
                f"{flag} must be a JSON object, e.g. '{example}'; got {value!r} ({exc})"
            ) from None
    if not isinstance(value, Mapping):
        raise SpecError(
            f"{flag} must be a JSON object, e.g. '{example}'; got a {type(value).__name__}: "
            f"{value!r}"
        )
    return value


def agent(flag: str, value: Any) -> str:
    text = os.fspath(value) if isinstance(value, os.PathLike) else value
    if not isinstance(text, str) or not text:
        raise SpecError(
            f"{flag} must be a checkpoint path, URL, hf://..., replay:<file> or "
            f"'expert'; got {value!r}"
        )
    return text


def env_kwargs(flag: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    value = json_object(flag, value, example='{"real": true}')
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise SpecError(f"{flag} keys must be str; got {bad!r}")
    return dict(value)


def cameras(flag: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        value = (value,)
    if not isinstance(value, Iterable):
        raise SpecError(f"{flag} must be camera names; got {value!r}")
    names = tuple(value)
    if not names:
        raise SpecError(f"{flag} needs at least one camera; valid: {', '.join(CAMERAS)}")
    unknown = [n for n in names if n not in CAMERAS]
    if unknown:
        raise SpecError(
            f"{flag}: unknown camera(s) {', '.join(map(repr, unknown))}; "
            f"valid: {', '.join(CAMERAS)}"
        )
    return names


def parse_device(value: Any) -> str | None:
    """`--device`: None / "auto" (a GPU when there is one), "cpu", "cuda" or "cuda:N"."""
    return device("--device", value)


def device(flag: str, value: Any) -> str | None:
    if value is None or value == "auto":
        return None
    if isinstance(value, str) and (
        value in ("cpu", "cuda") or (value.startswith("cuda:") and value[5:].isdigit())
    ):
        return value
    raise SpecError(f"{flag} must be auto, cpu, cuda or cuda:N; got {value!r}")


def robot(flag: str, value: Any) -> str | None:
    if value is None:
        return None
    from dexdash.robot.address import parse_address

    try:
        host, port = parse_address(value)
    except ValueError as exc:
        raise SpecError(f"{flag}: {exc} (the address `dexdash robot-agent` listens on)") from None
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def env_name(flag: str, value: Any) -> str | None:
    if value is None:
        return None
    from dexdash.sim.tasks import task_names

    if value not in task_names():
        raise SpecError(f"{flag}: unknown env {value!r}; valid: {', '.join(task_names())}")
    return str(value)


def policy_obs_map(flag: str, value: Any) -> dict[str, Any] | None:
    from dexdash.policy.agents.obs_map import ObsMap

    return ObsMap.parse(value).to_json()


def early_stop(flag: str, value: Any) -> EarlyStop | None:
    from dexdash.stats.early_stop import EarlyStop

    return None if value is None else EarlyStop.parse(value, flag=flag)


def timing(flag: str, value: Any) -> TimingModel | None:
    from dexdash.rollout.timing import TimingModel

    if value is None:
        return None
    if not isinstance(value, TimingModel):
        value = json_object(flag, value, example='{"latency_ms": 100}')
    return TimingModel.parse(value, flag=flag)
