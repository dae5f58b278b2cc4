"""The server's worker pool: N spawned worker processes and the thread that supervises them.

There is no separate scheduler: each worker claims its next episode from the store, whose
`claim_next_episode` already orders the work (priority, then round-robin between jobs, the
`workers` cap of a job, the robot held by a real-robot job). The pool only keeps N workers
alive (`dexdash.jobs.worker.worker_main`, spawned, never forked) and cleans up after those
that die:

- a worker that dies (killed, segfault) is replaced; the episode it was running is failed
  with retry (`fail_episode(retry=True)`): queued again while it has had fewer than
  `max_attempts` attempts, else failed with "worker died: exit code ...". Workers report
  each claim over a pipe; an episode claimed but not reported yet is re-queued by
  `requeue_running(worker=...)`. A worker that keeps dying at start-up is restarted with
  a growing delay, and its exit is printed.
- `close()` stops the workers cleanly: no new claims; running episodes get `grace_s` to
  finish, then are abandoned (back to the queue) within one control step; a worker that
  still does not exit is terminated and its episode re-queued.

Worker names are unique to this pool (`host:pid:w<slot>.<generation>`), so a result of an
old process is never taken for a new claim. The same interface (`start`, `close`, `workers`)
is what a Ray backend would offer.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from dexdash.jobs.store import StateError, Store, UnknownEpisodeError, UnknownJobError
from dexdash.jobs.worker import IDLE_POLL_S, worker_main

__all__ = ["DEFAULT_MAX_ATTEMPTS", "LocalPool", "WorkerInfo", "WorkerPool"]

DEFAULT_MAX_ATTEMPTS = 3  # the first run and 2 retries
_SUPERVISE_S = 0.1
_ABANDON_S = 5.0  # after `grace_s`: how long workers get to abandon their episode and exit
_KILL_AFTER_S = 2.0
_QUICK_DEATH_S = 5.0  # a worker that dies this soon after start, with no claim, backs off
_MAX_BACKOFF_S = 30.0


@dataclass(frozen=True)
class WorkerInfo:
    """One worker slot as the pool sees it now."""

    slot: int
    name: str
    pid: int | None
    alive: bool
    job_id: str | None  # the episode it is running, if any
    episode_index: int | None
    restarts: int


class WorkerPool(Protocol):
    """What the server needs of a pool (local processes now; Ray actors later)."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    def workers(self) -> list[WorkerInfo]: ...


def _describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"exit code {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"exit code {code}"


class _Slot:
    """One worker process and what it is doing (touched by the supervisor thread only,
    read by `workers()`)."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.generation = -1
        self.name = ""
        self.process: Any = None
        self.conn: Any = None
        self.started_at = 0.0
        self.claimed: tuple[str, int] | None = None
        self.ever_claimed = False
        self.quick_deaths = 0
        self.restart_at: float | None = None


class LocalPool:
    """`n_workers` spawned processes running episodes from the store at `store_path`,
    writing artifacts under `runs_dir/<job_id>/`."""

    def __init__(
        self,
        store_path: str | os.PathLike[str],
        runs_dir: str | os.PathLike[str],
        n_workers: int,
        *,
        max_attempts: int = DEFAULT_MAX_ATTEMPTS,
        grace_s: float = 10.0,
        idle_poll_s: float = IDLE_POLL_S,
    ) -> None:
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ValueError(f"n_workers must be an int >= 1; got {n_workers!r}")
        if isinstance(max_attempts, bool) or not isinstance(max_attempts, int) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an int >= 1; got {max_attempts!r}")
        if not grace_s >= 0:
            raise ValueError(f"grace_s must be seconds >= 0; got {grace_s!r}")
        self.store_path = Path(store_path)
        self.runs_dir = Path(runs_dir)
        self.n_workers = n_workers
        self.max_attempts = max_attempts
        self.grace_s = float(grace_s)
        self.idle_poll_s = float(idle_poll_s)
        self._ctx = mp.get_context("spawn")
        # Flags in shared memory, not Events: a worker killed inside Event.wait() would leave
        # the Event's lock held and hang the next set().
        self._stop_claiming = self._ctx.RawValue("b", 0)
        self._abandon = self._ctx.RawValue("b", 0)
        self._prefix = f"{socket.gethostname()}:{os.getpid()}"
        self._slots = [_Slot(i) for i in range(n_workers)]
        self._restarts = [0] * n_workers
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._store: Store | None = None

    def __repr__(self) -> str:
        return f"LocalPool({str(self.store_path)!r}, n_workers={self.n_workers})"

    def __enter__(self) -> LocalPool:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- lifecycle

    def start(self) -> None:
        """Spawn the workers and the supervisor thread."""
        if self._thread is not None:
            raise RuntimeError(f"{self!r} was already started")
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._store = Store(self.store_path)
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)
        self._thread = threading.Thread(
            target=self._supervise, name="dexdash-pool-supervisor", daemon=True
        )
        self._thread.start()

    def close(self, *, grace_s: float | None = None) -> None:
        """Stop claiming, let running episodes finish for `grace_s` (default: the pool's),
        then abandon them (re-queued), and end every worker. Idempotent."""
        if self._thread is None or self._closing.is_set():
            return
        grace_s = self.grace_s if grace_s is None else float(grace_s)
        self._closing.set()
        self._thread.join()
        self._stop_claiming.value = 1
        processes = [s.process for s in self._slots if s.process is not None]
        if not _join_all(processes, grace_s):
            self._abandon.value = 1
            if not _join_all(processes, _ABANDON_S):
                for process in processes:
                    if process.is_alive():
                        process.terminate()
                if not _join_all(processes, _KILL_AFTER_S):
                    for process in processes:
                        if process.is_alive():
                            process.kill()
                    _join_all(processes, None)
        assert self._store is not None
        with self._lock:
            for slot in self._slots:
                if slot.process is not None and slot.process.exitcode != 0:
                    # Stopped before it could re-queue its episode itself: not its failure.
                    self._store.requeue_running(worker=slot.name)
                slot.claimed = None
                if slot.conn is not None:
                    slot.conn.close()
        self._store.close()

    # -- what it is doing

    def workers(self) -> list[WorkerInfo]:
        """Every worker slot: name, pid, whether it is alive, the episode it runs."""
        with self._lock:
            return [
                WorkerInfo(
                    slot=s.index,
                    name=s.name,
                    pid=None if s.process is None else s.process.pid,
                    alive=s.process is not None and s.process.is_alive(),
                    job_id=None if s.claimed is None else s.claimed[0],
                    episode_index=None if s.claimed is None else s.claimed[1],
                    restarts=self._restarts[s.index],
                )
                for s in self._slots
            ]

    def worker_pids(self) -> list[int]:
        """The pids of the live workers."""
        return [w.pid for w in self.workers() if w.alive and w.pid is not None]

    # -- supervision (the supervisor thread; `_lock` guards slot changes)

    def _spawn(self, slot: _Slot) -> None:
        slot.generation += 1
        slot.name = f"{self._prefix}:w{slot.index}.{slot.generation}"
        receive, send = self._ctx.Pipe(duplex=False)
        slot.process = self._ctx.Process(
            target=worker_main,
            args=(
                os.fspath(self.store_path),
                os.fspath(self.runs_dir),
                slot.name,
                send,
                self._stop_claiming,
                self._abandon,
                os.getpid(),
                self.idle_poll_s,
            ),
            name=f"dexdash-worker-{slot.index}",
            daemon=True,
        )
        slot.process.start()
        send.close()  # the child holds its own end; EOF here once it exits
        slot.conn = receive
        slot.started_at = time.monotonic()
        slot.claimed = None
        slot.ever_claimed = False
        slot.restart_at = None

    def _supervise(self) -> None:
        while not self._closing.is_set():
            try:
                self._supervise_once()
            except Exception:  # never lose a supervisor error, never stop supervising
                print("dexdash pool: supervisor error:", file=sys.stderr)
                traceback.print_exc()
                time.sleep(1.0)

    def _supervise_once(self) -> None:
        waitables = []
        for slot in self._slots:
            if slot.process is not None and slot.restart_at is None:
                waitables += [slot.conn, slot.process.sentinel]
        if waitables:
            multiprocessing.connection.wait(waitables, timeout=_SUPERVISE_S)
        else:
            time.sleep(_SUPERVISE_S)
        if self._closing.is_set():
            return
        now = time.monotonic()
        with self._lock:
            for slot in self._slots:
                if slot.restart_at is not None:
                    if now >= slot.restart_at:
                        self._restarts[slot.index] += 1
                        self._spawn(slot)
                    continue
                self._drain(slot)
                code = slot.process.exitcode
                if code is None:
                    continue
                self._requeue(slot, code)
                slot.conn.close()
                quick = not slot.ever_claimed and now - slot.started_at < _QUICK_DEATH_S
                slot.quick_deaths = slot.quick_deaths + 1 if quick else 0
                delay = 0.0 if not quick else min(_MAX_BACKOFF_S, 0.5 * 2**slot.quick_deaths)
                print(
                    f"dexdash pool: worker {slot.name} (pid {slot.process.pid}) died: "
                    f"{_describe_exit(code)}; restarting it"
                    + (f" in {delay:.1f} s" if delay else ""),
                    file=sys.stderr,
                )
                slot.restart_at = now + delay

    def _drain(self, slot: _Slot) -> None:
        """Read the worker's claim reports."""
        conn = slot.conn
        if conn is None or conn.closed:
            return
        try:
            while conn.poll():
                kind, job_id, index = conn.recv()
                if kind == "claimed":
                    slot.claimed = (job_id, index)
                    slot.ever_claimed = True
                elif slot.claimed == (job_id, index):
                    slot.claimed = None
        except (EOFError, OSError):
            pass

    def _requeue(self, slot: _Slot, code: int | None) -> None:
        """After the slot's worker ended with `code`: retry (or fail) the episode it was
        running, and put back any claim it made but had not reported."""
        assert self._store is not None
        if slot.claimed is not None:
            job_id, index = slot.claimed
            # Unless it did record the episode before it died:
            with contextlib.suppress(StateError, UnknownJobError, UnknownEpisodeError):
                self._store.fail_episode(
                    job_id,
                    index,
                    error=f"worker died: {_describe_exit(code)} (worker {slot.name}, "
                    f"pid {slot.process.pid}) while running episode {index}",
                    retry=True,
                    max_attempts=self.max_attempts,
                    worker=slot.name,
                )
            slot.claimed = None
        self._store.requeue_running(worker=slot.name)


def _join_all(processes: list[Any], timeout_s: float | None) -> bool:
    """Join every process within `timeout_s` in all (None: wait); True if all ended."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    for process in processes:
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
        process.join(remaining)
    return all(p.exitcode is not None for p in processes)
