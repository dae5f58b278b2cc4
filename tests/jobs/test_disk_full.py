"""A full disk under a worker: real `Worker`, real store, real MuJoCo episodes, the disk's
failures injected at the artifact writer and the store commit (`dexdash.io.faults`)."""

from __future__ import annotations

import errno
import json

import h5py
import pytest

from dexdash.io import faults
from dexdash.io.disk import DiskFullError, DiskGuard
from dexdash.jobs.episode_source import StoreSource
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import Slot
from dexdash.jobs.worker import EpisodeInterrupted, Worker
from tests.helpers.jobs import add_job

HORIZON = 30


@pytest.fixture
def store(tmp_path):
    with Store(tmp_path / "store.sqlite") as s:
        yield s


def _worker(store, tmp_path, **kwargs):
    waits: list[float] = []
    worker = Worker(store, tmp_path, "w0", idle=waits.append, **kwargs)
    return worker, waits


def _run_next(worker, store):
    episode = store.claim_next_episode(worker.name)
    assert episode is not None
    worker.run_claimed(episode)
    return store.get_episode(episode.job_id, episode.index)


def _hdf5_ok(path, index):
    with h5py.File(path) as f:
        return f[f"data/demo_{index}"]["actions"].shape[1] == 46


def test_an_episode_file_that_finds_no_space_puts_the_episode_back(store, tmp_path):
    job_id = add_job(store, "expert", 2, horizon=HORIZON)
    worker, _ = _worker(store, tmp_path)
    first = _run_next(worker, store)
    assert first.status == "completed"
    with faults.injected("artifacts", times=1):
        second = _run_next(worker, store)
    assert second.status == "queued" and second.attempts == 0  # the attempt does not count
    assert second.error.startswith(f"no space left in RUNS_DIR {tmp_path}: ")
    assert "MB free" in second.error and "queued again" in second.error
    job_dir = tmp_path / job_id
    assert not list(job_dir.rglob("*.tmp"))  # the half-written file does not take space
    assert _hdf5_ok(job_dir / first.artifacts["hdf5"], 0)  # nothing finished is touched
    assert store.get_job(job_id).status == "running"
    again = _run_next(worker, store)  # there is space again
    assert again.status == "completed" and again.attempts == 1 and again.error is None
    assert store.get_job(job_id).status == "completed"
    stats = json.loads((job_dir / "stats.json").read_text())
    assert stats["Num_Episode"] == 2


def test_a_store_row_that_finds_no_space_puts_the_episode_back(store, tmp_path):
    job_id = add_job(store, "expert", 1, horizon=HORIZON)
    worker, waits = _worker(store, tmp_path)
    claimed = store.claim_next_episode(worker.name)
    # complete_episode finds no space, then twice more the re-queue: retried with backoff.
    with faults.injected("store", times=3, under=tmp_path):
        worker.run_claimed(claimed)
    episode = store.get_episode(job_id, 0)
    assert episode.status == "queued" and episode.attempts == 0
    assert "database or disk is full" in episode.error
    assert waits == [0.25, 0.5]  # the re-queue's two retries, the delay doubling
    assert (tmp_path / job_id / "episodes" / "episode_0000.hdf5").is_file()  # written, unrecorded
    episode = _run_next(worker, store)
    assert episode.status == "completed" and episode.attempts == 1
    assert _hdf5_ok(tmp_path / job_id / episode.artifacts["hdf5"], 0)


def test_below_the_guard_the_worker_claims_nothing_and_resumes_by_itself(store, tmp_path):
    job_id = add_job(store, "expert", 2, horizon=HORIZON)
    guard = DiskGuard([tmp_path], min_free_mb=10**12)  # more than any disk has
    checks = []

    def should_stop() -> bool:
        checks.append(store.job_progress(job_id))
        if len(checks) == 5:
            guard.min_free_mb = 0  # space was freed
        return store.get_job(job_id).finished or len(checks) > 200

    worker, waits = _worker(store, tmp_path, disk=guard, should_stop=should_stop)
    worker.run()
    assert all(p.running == 0 and p.completed == 0 for p in checks[:5])  # nothing claimed
    assert waits[:4] == [1.0] * 4  # it looked at the disk once a second
    assert store.get_job(job_id).status == "completed"
    assert [e.attempts for e in store.episodes(job_id)] == [1, 1]


def test_stats_that_find_no_space_are_written_once_there_is(store, tmp_path):
    job_id = add_job(store, "expert", 1, horizon=HORIZON)
    worker, _ = _worker(store, tmp_path)
    stats_path = tmp_path / job_id / "stats.json"
    with faults.injected("artifacts", under=stats_path):  # only stats.json fails
        episode = _run_next(worker, store)
    assert episode.status == "completed"  # its file and row were written
    assert not stats_path.exists()
    stops = iter([False, True])
    worker._should_stop = lambda: next(stops)
    worker.run()  # the next look at the disk finds space: the stale stats are written
    assert json.loads(stats_path.read_text())["Num_Episode"] == 1


class FullStderr:
    """A log on the full disk: every write fails with ENOSPC."""

    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_log_on_the_full_disk_does_not_keep_the_episode_from_going_back(
    store, tmp_path, monkeypatch
):
    job_id = add_job(store, "expert", 1, horizon=HORIZON)
    worker, _ = _worker(store, tmp_path)
    monkeypatch.setattr("sys.stderr", FullStderr())
    with faults.injected("artifacts", times=1):
        episode = _run_next(worker, store)
    assert episode.status == "queued" and episode.attempts == 0  # not left running
    monkeypatch.undo()
    again = _run_next(worker, store)
    assert again.status == "completed" and again.attempts == 1
    assert store.get_job(job_id).status == "completed"


def _stopping_worker(store, tmp_path, slot):
    """A worker that must stop once it has waited for space once, its reports to `slot`."""
    stopping: list[float] = []
    worker = Worker(
        store,
        tmp_path,
        slot.name,
        idle=stopping.append,
        must_abandon=lambda: bool(stopping),
        report=slot.note,
    )
    return worker


def test_a_worker_that_stops_while_its_episode_waits_for_space_does_not_count_it(store, tmp_path):
    job_id = add_job(store, "expert", 1, horizon=HORIZON)
    slot = Slot(0)
    slot.begin("host:1")
    worker = _stopping_worker(store, tmp_path, slot)
    claimed = store.claim_next_episode(worker.name)
    # complete_episode and two tries of the re-queue find no space; then the worker must
    # stop, and its own re-queue as it stops finds space.
    with faults.injected("store", times=3, under=tmp_path), pytest.raises(EpisodeInterrupted):
        worker.run_claimed(claimed)
    episode = store.get_episode(job_id, 0)
    assert episode.status == "queued" and episode.attempts == 0
    assert episode.error.startswith("no space left in RUNS_DIR")
    again = _run_next(Worker(store, tmp_path, "w1"), store)
    assert again.status == "completed" and again.attempts == 1


def test_the_pool_re_queues_uncounted_what_a_stopped_worker_could_not(store, tmp_path):
    for index, ends in [(0, "stopped"), (1, "died")]:
        job_id = add_job(store, "expert", 1, horizon=HORIZON)
        slot = Slot(index)
        slot.begin("host:1")
        worker = _stopping_worker(store, tmp_path, slot)
        claimed = store.claim_next_episode(worker.name)
        with faults.injected("store", under=tmp_path), pytest.raises(DiskFullError):
            worker.run_claimed(claimed)  # the disk stays full: it cannot re-queue it
        assert store.get_episode(job_id, 0).status == "running"
        assert list(slot.uncounted) == [(job_id, 0)]
        if ends == "stopped":  # the pool closed: it owes the re-queue
            owed = slot.give_back()
        else:  # the worker died before the pool closed
            owed = slot.died(cause="exit code 1", pid=1, max_attempts=3, now=0.0)
        owed(StoreSource(store))
        episode = store.get_episode(job_id, 0)
        assert episode.status == "queued" and episode.attempts == 0, ends
        assert episode.error.startswith("no space left in RUNS_DIR"), ends
    for _ in range(2):
        again = _run_next(Worker(store, tmp_path, "w2"), store)
        assert again.status == "completed" and again.attempts == 1
