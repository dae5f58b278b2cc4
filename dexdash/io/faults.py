"""Write points that can be made to fail as a full disk fails, to test what follows.

Each place that writes a job's files or commits to the store calls `check(point, path)`
first; it does nothing unless a test has injected a fault at that point:

    with faults.injected("artifacts"):        # every episode file write fails
        ...
    with faults.injected("store", times=1, under=tmp_path):   # one commit, of stores there
        ...

Points: "artifacts" (`dexdash.jobs.artifacts.JobFiles`: an episode's HDF5, its error file,
`stats.json`) and "store" (`dexdash.jobs.db.Database.write`, before COMMIT). The fault lives
in this process only (tests drive a `Worker` and a `Store` in-process); a real full disk,
for the whole server, is a small file system (tests/faults).
"""

from __future__ import annotations

import errno
import os
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["POINTS", "check", "injected"]

POINTS = ("artifacts", "store")
_lock = threading.Lock()
# point -> [how many more writes fail (None: all), the directory they must be under]
_active: dict[str, list[Any]] = {}


def check(point: str, path: str | os.PathLike[str]) -> None:
    """Raise the error a full disk gives at `point` if a fault is injected there."""
    if not _active:  # the common case: one dict lookup
        return
    with _lock:
        fault = _active.get(point)
        if fault is None:
            return
        left, under = fault
        if under is not None and not Path(os.path.abspath(path)).is_relative_to(under):
            return
        if left is not None:
            if left <= 0:
                return
            fault[0] = left - 1
    if point == "store":  # what SQLite itself raises when a commit finds no space
        raise sqlite3.OperationalError("database or disk is full")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.fspath(path))


@contextmanager
def injected(
    point: str, times: int | None = None, *, under: str | os.PathLike[str] | None = None
) -> Iterator[None]:
    """Make writes at `point` fail as on a full disk while inside: only the first `times`
    when given, only of files under the directory `under` when given."""
    if point not in POINTS:
        raise ValueError(f"unknown fault point {point!r}; points: {', '.join(POINTS)}")
    where = None if under is None else Path(os.path.abspath(under))
    with _lock:
        _active[point] = [times, where]
    try:
        yield
    finally:
        with _lock:
            _active.pop(point, None)
