"""Durable replacement: the new file's data and the rename are flushed, in that order."""

from __future__ import annotations

import os

from dexdash.io import durable


def test_the_file_then_the_rename_are_flushed(tmp_path, monkeypatch):
    flushed: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        flushed.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(durable.os, "fsync", fsync)
    target = tmp_path / "sub" / "stats.json"
    durable.write_text_durably(target, "{}\n")
    assert target.read_text() == "{}\n"
    assert flushed == [str(tmp_path / "sub" / ".stats.json.tmp"), str(tmp_path / "sub")]
    assert not (tmp_path / "sub" / ".stats.json.tmp").exists()
    durable.write_text_durably(target, "[]\n")  # replacing keeps nothing of the old file
    assert target.read_text() == "[]\n"
