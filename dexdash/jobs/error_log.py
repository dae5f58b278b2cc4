"""The errors of a pool's supervisor thread, said without flooding the log: `ErrorLog`."""

from __future__ import annotations

import sys
import time
import traceback

__all__ = ["ErrorLog"]

_REPEAT_REPORT_S = 60.0  # how often a repeating supervisor error is counted aloud


class ErrorLog:
    """Supervisor errors: each kind (its type and where it was raised) printed once with its
    traceback; repeats are counted and said at most once a minute."""

    def __init__(self) -> None:
        self.total = 0
        self.last: str | None = None
        self._seen: dict[tuple[str, str, int], int] = {}
        self._said_at: dict[tuple[str, str, int], float] = {}

    def report(self, exc: BaseException) -> None:
        self.total += 1
        self.last = f"{type(exc).__name__}: {exc}".splitlines()[0]
        frames = traceback.extract_tb(exc.__traceback__)
        where = (frames[-1].filename, frames[-1].lineno or 0) if frames else ("?", 0)
        key = (type(exc).__qualname__, *where)
        count = self._seen.get(key, 0) + 1
        self._seen[key] = count
        now = time.monotonic()
        if count == 1:
            print("dexdash pool: supervisor error (it goes on):", file=sys.stderr)
            traceback.print_exception(exc, file=sys.stderr)
            self._said_at[key] = now
        elif now - self._said_at[key] >= _REPEAT_REPORT_S:
            print(
                f"dexdash pool: supervisor error seen {count} times so far: {self.last}",
                file=sys.stderr,
            )
            self._said_at[key] = now
