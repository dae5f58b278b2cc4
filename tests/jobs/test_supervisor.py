"""The pool's supervisor under faults: a store that refuses writes when a worker dies (real
spawned workers, a real store whose commits fail in this process), repeated deaths, and
errors that repeat."""

from __future__ import annotations

import os
import signal
import time

from dexdash.io import faults
from dexdash.jobs.error_log import ErrorLog
from dexdash.jobs.local_pool import LocalPool
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import Slot
from tests.helpers.jobs import LONG_HORIZON, add_job, running_episode
from tests.helpers.waiting import wait_for


def test_a_dead_worker_is_replaced_while_the_store_refuses_its_writes(
    tmp_path, hold_dataset, capfd
):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 1, horizon=LONG_HORIZON)
    with LocalPool(store.path, tmp_path, 1, max_attempts=3) as pool:
        first = wait_for(lambda: running_episode(store, job_id), what="the episode to run")
        (worker,) = pool.workers()
        # The supervisor's store (this process) finds no space; the workers' own do.
        with faults.injected("store", under=tmp_path):
            os.kill(worker.pid, signal.SIGKILL)
            wait_for(lambda: pool.supervisor().errors >= 3, 30, "the owed writes to be tried again")
            state = pool.supervisor()
            assert state.alive and state.owed_writes == 1
            assert "database or disk is full" in state.last_error
            (replacement,) = pool.workers()  # replaced, although nothing could be recorded
            assert replacement.alive and replacement.restarts == 1
            assert replacement.name != worker.name
            beat = state.heartbeat_at
            wait_for(lambda: pool.supervisor().heartbeat_at > beat, 5, "a heartbeat")
            assert store.get_episode(job_id, 0).status == "running"  # still owed
        # Space again: the owed write is recorded (within its backoff) and the episode runs
        # again on the new worker.
        second = wait_for(
            lambda: (e := running_episode(store, job_id)) and e.attempts == 2 and e,
            60,
            "the episode's second attempt",
        )
        assert second.worker == replacement.name and first.attempts == 1
        assert pool.supervisor().owed_writes == 0
        store.cancel_job(job_id)
    err = capfd.readouterr().err
    assert err.count("supervisor error (it goes on)") == 1, err  # once per kind
    assert "handle is closed" not in err
    store.close()


def test_a_worker_that_dies_again_and_again_backs_off():
    slot = Slot(0)
    delays = []
    now = 1000.0
    for _ in range(6):
        slot.begin("host:1")
        slot.started_at = now - 10.0  # it lived 10 s and claimed an episode each time
        slot.note("claimed", "job", 0)
        slot.died(cause="exit code -9", pid=1, max_attempts=3, now=now)
        delays.append(slot.restart_at - now)
    assert delays == [0.0, 2.0, 4.0, 8.0, 16.0, 30.0]
    slot.begin("host:1")
    slot.note("claimed", "job", 1)
    slot.note("released", "job", 1)  # it got an episode done: the count starts afresh
    slot.died(cause="exit code -9", pid=1, max_attempts=3, now=now)
    assert slot.restart_at == now
    slot.begin("host:1")
    slot.started_at = now - 100.0  # a long life: afresh too
    slot.died(cause="exit code -9", pid=1, max_attempts=3, now=now)
    assert slot.restart_at == now


def test_a_worker_that_dies_at_start_up_backs_off_from_the_first_death():
    slot = Slot(0)
    slot.begin("host:1")
    now = time.monotonic()
    slot.died(cause="exit code 1", pid=1, max_attempts=3, now=now)  # no claim, at once
    assert slot.restart_at == now + 1.0


def test_supervisor_errors_are_printed_once_per_kind(capsys):
    log = ErrorLog()

    def fail(where: str) -> None:
        try:
            if where == "a":
                raise OSError("handle is closed")
            raise OSError("handle is closed")
        except OSError as exc:
            log.report(exc)

    for _ in range(50):
        fail("a")
    fail("b")  # the same error raised elsewhere is another kind
    err = capsys.readouterr().err
    assert err.count("supervisor error (it goes on)") == 2
    assert err.count("Traceback") == 2
    assert log.total == 51 and log.last == "OSError: handle is closed"
