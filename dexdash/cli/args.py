"""Argument types of the command line (each refuses a bad value with what is allowed), and
how commands print warnings."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

__all__ = [
    "count_type",
    "flag_values",
    "float_at_least",
    "int_at_least",
    "json_object",
    "positive_float",
    "printed_warnings",
    "seed_type",
]

Number = TypeVar("Number", int, float)


def _converted(text: str, kind: Callable[[str], Number], expected: str) -> Number:
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}; got {text!r}") from None


def int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        value = _converted(text, int, "an integer")
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}; got {value}")
        return value

    parse.__name__ = f"int>={minimum}"
    return parse


def float_at_least(minimum: float, *, unit: str = "") -> Callable[[str], float]:
    """A number >= `minimum` (NaN refused), in `unit` when given (named in the errors)."""
    named = f"{unit} " if unit else ""

    def parse(text: str) -> float:
        value = _converted(text, float, f"{unit} (a number)" if unit else "a number")
        if not value >= minimum:
            raise argparse.ArgumentTypeError(f"must be {named}>= {minimum:g}; got {text}")
        return value

    parse.__name__ = f"float>={minimum:g}"
    return parse


def positive_float(text: str) -> float:
    value = _converted(text, float, "a number")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0; got {value}")
    return value


def json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object; got {type(value).__name__}")
    return value


def flag_values(args: argparse.Namespace, *, leave_out: Iterable[str] = ()) -> dict[str, Any]:
    """A command's flags by name, less `leave_out` and what the parser adds to run it
    (`command`, `run`, `parser`): a flag's name is the keyword it is passed as."""
    skipped = {"command", "run", "parser", *leave_out}
    return {name: value for name, value in vars(args).items() if name not in skipped}


count_type = int_at_least(1)
seed_type = int_at_least(0)


@contextlib.contextmanager
def printed_warnings() -> Iterator[None]:
    """Within it, warnings print as `dexdash: warning: <message>` (no file and line)."""

    def show(
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: object = None,
        line: str | None = None,
    ) -> None:
        print(f"dexdash: warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield
