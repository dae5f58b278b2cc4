"""Files written so that a reader never sees half of one, and a power loss loses none that
was recorded as written: a temporary name beside the target, its data flushed to disk
(`fsync`), renamed over the target, the directory flushed too."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["replace_durably", "write_bytes_durably", "write_text_durably"]


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_durably(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Flush `tmp` to disk, rename it to `path`, flush the rename."""
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(Path(path).parent)


def write_text_durably(path: str | os.PathLike[str], text: str) -> None:
    """Write `text` to `path` (its directory created) atomically and durably."""
    write_bytes_durably(path, text.encode())


def write_bytes_durably(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` (its directory created) atomically and durably."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data)
        replace_durably(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
