"""The one wait of the suite: poll a condition until it holds, with a hang guard."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def wait_for(
    predicate: Callable[[], Any], timeout_s: float = 30.0, what: str = "", *, poll_s: float = 0.02
) -> Any:
    """Poll `predicate()` every `poll_s` until it returns something true, and return that;
    fail after `timeout_s` (a guard against a hang, never a timing check)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or predicate}")
        time.sleep(poll_s)
