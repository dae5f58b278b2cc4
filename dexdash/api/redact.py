"""What a reader without the token is told, when the server has one: no server paths, no
tracebacks, no process ids, no host names.

Reads (GET) need no token, so on a lab network anyone can follow the jobs; the details that
map the server (absolute paths of checkpoints and uploads, source paths in tracebacks,
worker PIDs, and the host name and server PID inside worker names such as
`lab-gpu1:24641:w0.0`, told as `w0.0`) are for those who hold the token. The full texts
stay in the store and in each job's `errors/` files, which the token reads.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["redact", "redact_text"]

# An absolute path's directories: "/" then name/ pieces, not inside a URL ("://host/...").
_DIRS = re.compile(r"(?<![\w./~-])/(?:[^\s/'\"()<>,;=]+/)+")
# A worker's name, `<host>:<server pid>:w<slot>.<generation>` (`dexdash.jobs.supervisor`):
# its slot stays, the host and PID go.
_WORKER = re.compile(r"[\w.-]+:\d+:(w\d+\.\d+)\b")


def redact_text(text: str) -> str:
    """`text` with absolute paths cut to their file names, a traceback cut to its last
    line (the exception and its message), worker names cut to their slot."""
    if text.lstrip().startswith("Traceback"):
        lines = [line for line in text.strip().splitlines() if line.strip()]
        text = lines[-1].strip() if lines else ""
    return _WORKER.sub(r"\1", _DIRS.sub("", text))


def redact(value: Any) -> Any:
    """`redact_text` applied to every string inside `value` (dicts, lists, tuples)."""
    if isinstance(value, str):
        return redact_text(value)
    if isinstance(value, dict):
        return {k: redact(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(redact(v) for v in value)
    return value
