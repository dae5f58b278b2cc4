"""`dexdash.io.disk` (what counts as a full disk, the free-space guard) and the fault seam
`dexdash.io.faults`, against the real store and a real HDF5 writer."""

from __future__ import annotations

import errno
import sqlite3

import h5py
import pytest

from dexdash.io import faults
from dexdash.io.disk import DiskFullError, DiskGuard, free_mb, is_disk_full
from dexdash.jobs.store import Store
from tests.helpers.jobs import add_job


@pytest.mark.parametrize(
    "exc",
    [
        OSError(errno.ENOSPC, "No space left on device"),
        OSError(errno.EDQUOT, "Disk quota exceeded"),
        OSError(errno.EROFS, "Read-only file system"),
        # h5py: the errno only in the text
        OSError("Unable to synchronously create file (file write failed: ..., errno = 28, "
                "error message = 'No space left on device', ...)"),
        sqlite3.OperationalError("database or disk is full"),
        DiskFullError("no space"),
    ],
    ids=["ENOSPC", "EDQUOT", "EROFS", "h5py", "sqlite", "DiskFullError"],
)  # fmt: skip
def test_the_errors_of_a_full_disk_are_recognised(exc):
    assert is_disk_full(exc)
    try:  # also as the cause of another error
        try:
            raise exc
        except Exception as inner:
            raise RuntimeError("writing the episode failed") from inner
    except RuntimeError as outer:
        assert is_disk_full(outer)


@pytest.mark.parametrize(
    "exc",
    [OSError(errno.ENOENT, "No such file"), OSError(errno.EACCES, "Permission denied"),
     sqlite3.OperationalError("no such table: jobs"), ValueError("no space left")],
)  # fmt: skip
def test_other_errors_are_not_taken_for_a_full_disk(exc):
    assert not is_disk_full(exc)


def test_the_guard_reads_the_free_space_and_says_why_it_refuses(tmp_path):
    free = free_mb(tmp_path)
    assert free > 0
    assert DiskGuard([tmp_path], 0).state().ok
    state = DiskGuard([tmp_path / "not" / "made" / "yet"], free * 1000 + 1).state()
    assert not state.ok and state.free_mb == pytest.approx(free, rel=0.05)
    reason = state.reason()
    assert reason is not None and "MB free" in reason and "--min_free_mb" in reason
    with pytest.raises(DiskFullError, match="new jobs are refused until space is freed"):
        DiskGuard([tmp_path], free * 1000 + 1).check("new jobs are refused")
    with pytest.raises(ValueError, match="min_free_mb must be MB >= 0"):
        DiskGuard([tmp_path], -1)


def test_a_store_commit_that_finds_no_space_records_nothing(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 2, horizon=10)
    with faults.injected("store", under=tmp_path), pytest.raises(DiskFullError) as raised:
        store.claim_next_episode("w")
    assert "cannot record this: database or disk is full" in str(raised.value)
    assert "MB free on its disk" in str(raised.value)
    assert [e.status for e in store.episodes(job_id)] == ["queued", "queued"]  # rolled back
    assert store.claim_next_episode("w") is not None  # the fault is gone: it records again
    store.close()


def test_a_fault_is_limited_to_its_count_and_directory(tmp_path):
    inside, outside = Store(tmp_path / "a.sqlite"), Store(tmp_path.parent / "b-faults.sqlite")
    with faults.injected("store", times=1, under=tmp_path):
        add_job(outside, "expert", 1, horizon=10)  # elsewhere: not touched
        with pytest.raises(DiskFullError):
            add_job(inside, "expert", 1, horizon=10)
        add_job(inside, "expert", 1, horizon=10)  # only once
    assert inside.count_jobs() == 1
    with pytest.raises(ValueError, match="unknown fault point 'disk'"), faults.injected("disk"):
        pass
    inside.close()
    outside.close()
    (tmp_path.parent / "b-faults.sqlite").unlink()


def test_a_read_only_store_reads_and_refuses_every_write(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 2, horizon=10)
    store.close()
    read_only = Store(tmp_path / "store.sqlite", read_only=True)
    assert read_only.get_job(job_id).n_episodes == 2
    assert len(read_only.episodes(job_id)) == 2
    with pytest.raises(DiskFullError, match="open read-only"):
        read_only.cancel_job(job_id)
    assert read_only.get_job(job_id).status == "queued"
    read_only.close()


def test_a_real_hdf5_error_on_a_full_disk_is_recognised():
    # h5py reports a failed write as an OSError whose text holds the errno; provoke one for
    # real by writing to /dev/full, which answers every write with ENOSPC.
    with pytest.raises(OSError) as raised, h5py.File("/dev/full", "w") as f:
        f["x"] = list(range(100_000))
    assert is_disk_full(raised.value), raised.value
