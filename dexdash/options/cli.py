"""The command-line flags of a run's options: one `--<field>` per declared field (with the
declaration's other spellings, help, metavar and nargs), taking the field's default.

argparse converts a number's text (`int`, `float`: its `type=`) and leaves every other
check to the declaration itself, so that a bad value reads the same from the command line,
from `dexdash.evaluate` and from a server's job request.
"""

from __future__ import annotations

import argparse
from dataclasses import MISSING
from typing import Any

from dexdash.options.option import default_of, options_of

__all__ = ["add_option_flags", "option_values"]


def add_option_flags(parser: argparse.ArgumentParser, cls: type) -> None:
    """Add a flag to `parser` for each option of the dataclass `cls`."""
    for each, declared in options_of(cls):
        kwargs: dict[str, Any] = {"help": declared.help}
        default = default_of(each)
        if default is MISSING:
            kwargs["required"] = True
        elif isinstance(default, tuple):
            kwargs["default"] = list(default)
        elif isinstance(default, dict):  # a JSON object's flag: its text, or nothing given
            kwargs["default"] = None
        else:
            kwargs["default"] = default
        cli_type = getattr(declared.check, "cli_type", str)
        if cli_type is None:
            kwargs["action"] = "store_true"
        elif cli_type is not str:
            kwargs["type"] = cli_type
        if declared.metavar is not None:
            kwargs["metavar"] = declared.metavar
        if declared.nargs is not None:
            kwargs["nargs"] = declared.nargs
        if declared.action is not None:
            kwargs["action"] = declared.action
        parser.add_argument(f"--{each.name}", *declared.flags, **kwargs)


def option_values(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The options of `cls` as parsed into `args`, by field name."""
    return {each.name: getattr(args, each.name) for each, _ in options_of(cls)}
