"""`Option`: what a field of the run's options declares besides its type and default.

A field is declared once, with `option(default, help=..., check=...)`; the command line
(`dexdash.options.cli`), `dexdash.evaluate`'s keywords and the server's job request
(`dexdash.api.schemas.jobs.JobCreate`) are made from these declarations. `check` converts
and checks a value (a `SpecError` naming the option by its flag); the checks of numbers say
their bounds, which the job request's schema publishes.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Iterator
from dataclasses import MISSING, Field, dataclass, field, fields
from pathlib import Path
from typing import Any

from dexdash.errors import SpecError

__all__ = [
    "UNSET",
    "Count",
    "FilePath",
    "Key",
    "Option",
    "Rate",
    "Server",
    "Switch",
    "default_of",
    "option",
    "options_of",
]


class _Unset:
    """The default of a declaration's `default`s: the field's own is kept."""

    def __repr__(self) -> str:
        return "UNSET"


UNSET: Any = _Unset()


class _Number:
    """A check of a number: None passes when `optional`; in JSON the number is `cli_type`
    (or null too when `optional`)."""

    optional: bool
    cli_type: Any

    def __call__(self, flag: str, value: Any) -> Any:
        if value is None and self.optional:
            return None
        return self._checked(flag, value)

    def _checked(self, flag: str, value: Any) -> Any:
        raise NotImplementedError

    def json_type(self) -> Any:
        return self.cli_type | None if self.optional else self.cli_type


@dataclass(frozen=True)
class Count(_Number):
    """An integer in [minimum, maximum] (None too when `optional`)."""

    minimum: int
    maximum: int
    optional: bool = False

    cli_type = int

    def _checked(self, flag: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            allowed = f"an integer >= {self.minimum}" + (" or None" if self.optional else "")
            raise SpecError(f"{flag} must be {allowed}; got {value!r}")
        number = int(value)
        if number < self.minimum:
            raise SpecError(f"{flag} must be >= {self.minimum}; got {number}")
        if number > self.maximum:
            raise SpecError(f"{flag} must be <= {self.maximum}; got {number}")
        return number

    def bounds(self) -> dict[str, Any]:
        return {"minimum": self.minimum, "maximum": self.maximum}


@dataclass(frozen=True)
class Rate(_Number):
    """A finite number > 0, at most `maximum` (None too when `optional`)."""

    maximum: float = math.inf
    optional: bool = False

    cli_type = float

    def _checked(self, flag: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise SpecError(f"{flag} must be a number > 0; got {value!r}")
        number = float(value)
        if not math.isfinite(number) or number <= 0:
            raise SpecError(f"{flag} must be a finite number > 0; got {value!r}")
        if number > self.maximum:
            raise SpecError(f"{flag} must be <= {self.maximum:g}; got {value!r}")
        return number

    def bounds(self) -> dict[str, Any]:
        bounds: dict[str, Any] = {"exclusiveMinimum": 0}
        if math.isfinite(self.maximum):
            bounds["maximum"] = self.maximum
        return bounds


@dataclass(frozen=True)
class FilePath:
    """A non-empty path, or None."""

    cli_type = str

    def __call__(self, flag: str, value: Any) -> Path | None:
        if value is None:
            return None
        if not isinstance(value, str | os.PathLike) or not os.fspath(value):
            raise SpecError(f"{flag} must be a non-empty path; got {value!r}")
        return Path(value)


@dataclass(frozen=True)
class Switch:
    """True or False (a `store_true` flag on the command line)."""

    cli_type = None

    def __call__(self, flag: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise SpecError(f"{flag} is a switch (True or False); got {value!r}")
        return value

    def json_type(self) -> Any:
        return bool

    def bounds(self) -> dict[str, Any]:
        return {}


@dataclass(frozen=True)
class Server:
    """How a server job takes an option: its JSON type and limits where the check does not
    say them (`json_type` None: the check's), its description where the flag's help does
    not fit, and its default where a job's differs from `dexdash eval`'s."""

    json_type: Any = None
    help: str | None = None
    default: Any = UNSET
    # The request field's constraints (pydantic's `Field`: `max_length`, ...), and for a
    # list of names `item_max_length`, the longest name.
    limits: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Key:
    """A flag of its own for one key of an option's JSON object (`--latency_ms 50` for
    `--timing '{"latency_ms": 50}'`): `cli_type` converts its text, None makes it a switch
    (the key set to true)."""

    flag: str
    key: str
    help: str
    cli_type: Any = float


@dataclass(frozen=True)
class Option:
    """A field's declaration: its `--flag` help, its check, and where it is taken.

    `server` is how a server job takes it, or (a str) why a server job does not.
    `evaluate_default` is `dexdash.evaluate`'s default where it differs from the field's.
    `flags` are more spellings of the flag, `metavar`, `nargs` and `action` as argparse
    takes them (`action="extend"` with `nargs="+"`: a flag that may be repeated);
    `keys` are flags of the keys of its JSON object.
    """

    help: str
    check: Callable[[str, Any], Any]
    server: Server | str = field(default_factory=Server)
    evaluate_default: Any = UNSET
    flags: tuple[str, ...] = ()
    metavar: str | None = None
    nargs: str | None = None
    action: str | None = None
    keys: tuple[Key, ...] = ()

    @property
    def taken_by_server(self) -> bool:
        return isinstance(self.server, Server)


def option(
    default: Any = MISSING,
    *,
    default_factory: Callable[[], Any] | None = None,
    help: str,
    check: Callable[[str, Any], Any],
    server: Server | str | None = None,
    evaluate_default: Any = UNSET,
    flags: tuple[str, ...] = (),
    metavar: str | None = None,
    nargs: str | None = None,
    action: str | None = None,
    keys: tuple[Key, ...] = (),
) -> Any:
    """A dataclass field declared as an option (see `Option`)."""
    declared = Option(
        help=help,
        check=check,
        server=Server() if server is None else server,
        evaluate_default=evaluate_default,
        flags=flags,
        metavar=metavar,
        nargs=nargs,
        action=action,
        keys=keys,
    )
    if default_factory is not None:
        return field(default_factory=default_factory, metadata={"option": declared})
    return field(default=default, metadata={"option": declared})


def options_of(cls: type) -> Iterator[tuple[Field[Any], Option]]:
    """The option fields of the dataclass `cls`, in declaration order."""
    for each in fields(cls):
        declared = each.metadata.get("option")
        if declared is not None:
            yield each, declared


def default_of(each: Field[Any]) -> Any:
    """A field's default (MISSING for a required one)."""
    if each.default_factory is not MISSING:
        return each.default_factory()
    return each.default
