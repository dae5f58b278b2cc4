"""Free space where dexdash writes, and how a full disk is told apart from other failures.

A full disk is a state of the server, not a crash: `DiskGuard` says whether the runs
directory (and the store's, when elsewhere) has at least `min_free_mb` free and is writable;
workers stop claiming and the server refuses new work (507) below it. `is_disk_full`
recognises the errors a full, over-quota or read-only file system raises, whichever layer
reports them: `OSError` (ENOSPC, EDQUOT, EROFS), h5py's `OSError` that carries the errno only
in its text, SQLite's "database or disk is full", and `DiskFullError`, which dexdash raises
itself with the free space in its message.
"""

from __future__ import annotations

import errno
import os
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from dexdash.errors import DexdashError

__all__ = [
    "DEFAULT_MIN_FREE_MB",
    "DISK_ERRNOS",
    "DiskFullError",
    "DiskGuard",
    "DiskState",
    "free_mb",
    "is_disk_full",
    "is_disk_full_at",
]

DEFAULT_MIN_FREE_MB = 500.0
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})
_SQLITE_FULL = 13  # SQLITE_FULL; extended codes keep it in the low byte
_DISK_TEXTS = (
    "no space left on device",
    "disk quota exceeded",
    "read-only file system",
    "database or disk is full",
    "errno = 28",  # h5py: "... errno = 28, error message = 'No space left on device'"
    "errno = 122",
    "errno = 30",
)


class DiskFullError(DexdashError):
    """Where dexdash must write has too little space (or cannot be written at all)."""

    def __init__(self, message: str, *, state: DiskState | None = None) -> None:
        super().__init__(message)
        self.state = state


def is_disk_full(exc: BaseException) -> bool:
    """Whether `exc` (or an error it was raised from) says that a disk is full, over quota
    or read-only."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, DiskFullError):
            return True
        if isinstance(current, OSError) and current.errno in DISK_ERRNOS:
            return True
        if isinstance(current, sqlite3.Error):
            code = getattr(current, "sqlite_errorcode", None)
            if code is not None and code & 0xFF == _SQLITE_FULL:
                return True
        if isinstance(current, OSError | sqlite3.Error):
            text = str(current).lower()
            if any(marker in text for marker in _DISK_TEXTS):
                return True
        current = current.__cause__ or current.__context__
    return False


_SQLITE_IOERR = 10
_NEARLY_FULL_MB = 1.0


def is_disk_full_at(exc: BaseException, path: str | os.PathLike[str]) -> bool:
    """`is_disk_full(exc)`, or an I/O error (SQLite's "disk I/O error", EIO) while the file
    system of `path` is all but full: SQLite reports a WAL index it cannot grow that way."""
    if is_disk_full(exc):
        return True
    code = getattr(exc, "sqlite_errorcode", None)
    io_error = (code is not None and code & 0xFF == _SQLITE_IOERR) or (
        isinstance(exc, OSError) and exc.errno == errno.EIO
    )
    if not io_error:
        return False
    try:
        return free_mb(path) < _NEARLY_FULL_MB
    except OSError:
        return False


def free_mb(path: str | os.PathLike[str]) -> float:
    """MB (2**20 bytes) that an unprivileged process may still write on `path`'s file system."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize / 2**20


def _read_only(path: str | os.PathLike[str]) -> bool:
    return bool(os.statvfs(path).f_flag & os.ST_RDONLY)


@dataclass(frozen=True)
class DiskState:
    """The free space of the fullest directory the server writes to, against its bound."""

    path: str
    free_mb: float
    min_free_mb: float
    read_only: bool = False

    @property
    def ok(self) -> bool:
        return not self.read_only and self.free_mb >= self.min_free_mb

    def reason(self) -> str | None:
        """Why nothing is written now (None when the disk is fine)."""
        where = f"RUNS_DIR {self.path}"
        if self.read_only:
            return f"{where} is on a read-only file system"
        if self.free_mb < self.min_free_mb:
            return (
                f"no space left in {where}: {self.free_mb:.0f} MB free, below the server's "
                f"--min_free_mb {self.min_free_mb:g}"
            )
        return None

    def error(self, doing: str) -> DiskFullError:
        """The error refusing `doing` ("new jobs are refused") in this state."""
        reason = self.reason() or f"RUNS_DIR {self.path}: {self.free_mb:.0f} MB free"
        return DiskFullError(
            f"{reason}; {doing} until space is freed (work resumes by itself)", state=self
        )


class DiskGuard:
    """Whether the directories in `paths` have `min_free_mb` free and can be written.

    `state()` reads the file systems each time (one `statvfs` per directory, a few
    microseconds), so it follows space that is freed or filled by anyone.
    """

    def __init__(self, paths: Iterable[str | os.PathLike[str]], min_free_mb: float) -> None:
        if not (isinstance(min_free_mb, int | float) and min_free_mb >= 0):
            raise ValueError(f"min_free_mb must be MB >= 0; got {min_free_mb!r}")
        self.paths = list(dict.fromkeys(Path(p) for p in paths))
        if not self.paths:
            raise ValueError("DiskGuard needs at least one directory")
        self.min_free_mb = float(min_free_mb)

    def __repr__(self) -> str:
        return f"DiskGuard({[str(p) for p in self.paths]}, min_free_mb={self.min_free_mb:g})"

    def state(self) -> DiskState:
        """The state of the fullest of the directories (a read-only one first)."""
        states = []
        for path in self.paths:
            existing = path
            while not existing.exists() and existing != existing.parent:
                existing = existing.parent  # a directory not made yet: its file system
            states.append(
                DiskState(str(path), free_mb(existing), self.min_free_mb, _read_only(existing))
            )
        return min(states, key=lambda s: (not s.read_only, s.free_mb))

    def check(self, doing: str) -> None:
        """Raise `DiskFullError` (saying that `doing` waits) when the disk is not ok."""
        state = self.state()
        if not state.ok:
            raise state.error(doing)
