"""The options as keywords of a Python call (`dexdash.evaluate`): their defaults there, and
the "Options" section of its docstring, both made from the declarations."""

from __future__ import annotations

import textwrap
from typing import Any

from dexdash.options.option import UNSET, default_of, options_of

__all__ = ["evaluate_defaults", "options_doc"]

# The option a call takes as its first argument, not as a keyword.
POSITIONAL = "agent"


def evaluate_defaults(cls: type) -> dict[str, Any]:
    """Each option of `cls` but the agent, with its default as a keyword: the field's, or
    the declaration's `evaluate_default`."""
    return {
        each.name: default_of(each)
        if declared.evaluate_default is UNSET
        else declared.evaluate_default
        for each, declared in options_of(cls)
        if each.name != POSITIONAL
    }


def options_doc(cls: type) -> str:
    """The "Options" section of a docstring (indented as a function's): each option of
    `cls` but the agent, with its default and its flag's help."""
    defaults = evaluate_defaults(cls)
    lines = ["", "", "    Options:"]
    for each, declared in options_of(cls):
        if each.name == POSITIONAL:
            continue
        entry = f"{each.name} (default {defaults[each.name]!r}): {declared.help}"
        lines.extend(
            textwrap.wrap(entry, width=92, initial_indent=" " * 8, subsequent_indent=" " * 12)
        )
    return "\n".join(lines) + "\n"
