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

from dexdash.errors import SpecError
from dexdash.options.option import Key, default_of, options_of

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
        for key in declared.keys:
            typed: dict[str, Any] = (
                {"type": key.cli_type} if key.cli_type else {"action": "store_const", "const": True}
            )
            parser.add_argument(key.flag, dest=_key_dest(each.name, key), help=key.help, **typed)


def _key_dest(name: str, key: Key) -> str:
    return f"{name}.{key.key}"


def option_values(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The options of `cls` as parsed into `args`, by field name (an option whose keys'
    flags were given: the JSON object of those keys)."""
    values = {each.name: getattr(args, each.name) for each, _ in options_of(cls)}
    for each, declared in options_of(cls):
        given = {
            key.key: getattr(args, _key_dest(each.name, key))
            for key in declared.keys
            if getattr(args, _key_dest(each.name, key), None) is not None
        }
        if not given:
            continue
        if values[each.name] is not None:
            flags = ", ".join(k.flag for k in declared.keys)
            raise SpecError(f"give --{each.name} or its flags ({flags}), not both")
        values[each.name] = given
    return values
