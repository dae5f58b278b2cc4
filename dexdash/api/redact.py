"""What a reader without the token is told, when the server has one: no server paths, no
tracebacks, no process ids.

Reads (GET) need no token, so on a lab network anyone can follow the jobs; the details that
map the server (absolute paths of checkpoints and uploads, source paths in tracebacks,
worker PIDs) are for those who hold the token. The full texts stay in the store and in each
job's `errors/` files, which the token reads.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["redact", "redact_text"]

# An absolute path's directories: "/" then name/ pieces, not inside a URL ("://host/...").
_DIRS = re.compile(r"(?<![\w./~-])/(?:[^\s/'\"()<>,;=]+/)+")


def redact_text(text: str) -> str:
    """`text` with absolute paths cut to their file names, a traceback cut to its last
    line (the exception and its message)."""
    if text.lstrip().startswith("Traceback"):
        lines = [line for line in text.strip().splitlines() if line.strip()]
        text = lines[-1].strip() if lines else ""
    return _DIRS.sub("", text)


def redact(value: Any) -> Any:
    """`redact_text` applied to every string inside `value` (dicts, lists, tuples)."""
    if isinstance(value, str):
        return redact_text(value)
    if isinstance(value, dict):
        return {k: redact(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(redact(v) for v in value)
    return value
