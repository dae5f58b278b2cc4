"""Code run in a fresh interpreter: what a module imports there is its own doing."""

from __future__ import annotations

import subprocess
import sys


def printed_by_fresh_python(code: str) -> list[str]:
    """The words `code` prints, run with `python -c` in a new process."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.split()
