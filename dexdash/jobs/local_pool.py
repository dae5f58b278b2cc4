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
old process is never taken for a new claim. `dexdash.jobs.ray_pool.RayPool` offers the same
interface (`start`, `close`, `workers`) on Ray actors: both are a `_SupervisedPool`, whose
slots do this bookkeeping.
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
from typing import Any, Generic, Protocol, TypeVar

from dexdash.jobs.errors import StateError, UnknownEpisodeError, UnknownJobError
from dexdash.jobs.store import Store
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
    """What the server needs of a pool (local processes, or Ray actors)."""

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
    """One worker slot and what its worker is doing, whatever runs it (touched by the
    supervisor thread only, read by `workers()`). Subclasses say how to find the worker's
    `pid` and whether it is `alive`."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.generation = -1
        self.name = ""
        self.started_at = 0.0
        self.claimed: tuple[str, int] | None = None
        self.ever_claimed = False
        self.quick_deaths = 0
        self.restart_at: float | None = None
        self.restarts = 0

    @property
    def pid(self) -> int | None:
        raise NotImplementedError

    @property
    def alive(self) -> bool:
        raise NotImplementedError

    def begin(self, prefix: str) -> None:
        """A new worker takes the slot, under a name no earlier one had."""
        self.generation += 1
        self.name = f"{prefix}:w{self.index}.{self.generation}"
        self.started_at = time.monotonic()
        self.claimed = None
        self.ever_claimed = False
        self.restart_at = None

    def note(self, kind: str, job_id: str, index: int) -> None:
        """A claim report of the worker: "claimed", or "released" once recorded."""
        if kind == "claimed":
            self.claimed = (job_id, index)
            self.ever_claimed = True
        elif self.claimed == (job_id, index):
            self.claimed = None

    def info(self) -> WorkerInfo:
        return WorkerInfo(
            slot=self.index,
            name=self.name,
            pid=self.pid,
            alive=self.alive,
            job_id=None if self.claimed is None else self.claimed[0],
            episode_index=None if self.claimed is None else self.claimed[1],
            restarts=self.restarts,
        )

    def died(
        self, store: Store, *, cause: str, pid: int | None, max_attempts: int, now: float
    ) -> None:
        """The slot's worker ended (`cause`) while the pool runs: retry (or fail) the episode
        it was running, put back any claim it made but had not reported, and schedule its
        replacement (later, the more often it dies at start-up)."""
        if self.claimed is not None:
            job_id, index = self.claimed
            # Unless it did record the episode before it died:
            with contextlib.suppress(StateError, UnknownJobError, UnknownEpisodeError):
                store.fail_episode(
                    job_id,
                    index,
                    error=f"worker died: {cause} (worker {self.name}, pid {pid}) "
                    f"while running episode {index}",
                    retry=True,
                    max_attempts=max_attempts,
                    worker=self.name,
                )
            self.claimed = None
        store.requeue_running(worker=self.name)
        quick = not self.ever_claimed and now - self.started_at < _QUICK_DEATH_S
        self.quick_deaths = self.quick_deaths + 1 if quick else 0
        delay = 0.0 if not quick else min(_MAX_BACKOFF_S, 0.5 * 2**self.quick_deaths)
        print(
            f"dexdash pool: worker {self.name} (pid {pid}) died: {cause}; restarting it"
            + (f" in {delay:.1f} s" if delay else ""),
            file=sys.stderr,
        )
        self.restart_at = now + delay


_S = TypeVar("_S", bound=_Slot)
_P = TypeVar("_P", bound="_SupervisedPool[Any]")


class _SupervisedPool(Generic[_S]):
    """What every pool shares: its arguments, its slots, and the supervisor thread that
    replaces a dead worker. A subclass starts a worker in a slot (`_spawn`), waits for news
    of its workers (`_wait`) and tells whether a slot's worker has ended (`_poll`)."""

    def __init__(
        self,
        store_path: str | os.PathLike[str],
        runs_dir: str | os.PathLike[str],
        n_workers: int,
        slot_type: type[_S],
        *,
        max_attempts: int,
        grace_s: float,
        idle_poll_s: float,
        viewer_address: tuple[str, int] | None = None,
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
        # Where workers publish the poses of their episodes (the live viewer); None: nowhere.
        self.viewer_address = None if viewer_address is None else tuple(viewer_address)
        self._prefix = f"{socket.gethostname()}:{os.getpid()}"
        self._slots = [slot_type(i) for i in range(n_workers)]
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._store: Store | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.store_path)!r}, n_workers={self.n_workers})"

    def __enter__(self: _P) -> _P:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def start(self) -> None:
        raise NotImplementedError

    def close(self, *, grace_s: float | None = None) -> None:
        """Stop claiming, let running episodes finish for `grace_s` (default: the pool's),
        then abandon them (re-queued), and end every worker. Idempotent."""
        if self._thread is None or self._closing.is_set():
            return
        self._closing.set()
        self._thread.join()
        self._stop_workers(self.grace_s if grace_s is None else float(grace_s))

    def workers(self) -> list[WorkerInfo]:
        """Every worker slot: name, pid, whether it is alive, the episode it runs."""
        with self._lock:
            return [s.info() for s in self._slots]

    # -- for the subclasses

    def _check_not_started(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{self!r} was already started")

    def _start_supervisor(self) -> None:
        self._thread = threading.Thread(
            target=self._supervise, name="dexdash-pool-supervisor", daemon=True
        )
        self._thread.start()

    def _stop_workers(self, grace_s: float) -> None:
        """`close()`, once the supervisor thread has stopped."""
        raise NotImplementedError

    def _spawn(self, slot: _S) -> None:
        raise NotImplementedError

    def _wait(self, timeout_s: float) -> None:
        raise NotImplementedError

    def _poll(self, slot: _S) -> tuple[str, int | None] | None:
        """Read the slot's news; once its worker has ended: why, and its pid."""
        raise NotImplementedError

    # -- the supervisor thread (`_lock` guards slot changes)

    def _supervise(self) -> None:
        while not self._closing.is_set():
            try:
                self._supervise_once()
            except Exception:  # never lose a supervisor error, never stop supervising
                print("dexdash pool: supervisor error:", file=sys.stderr)
                traceback.print_exc()
                time.sleep(1.0)

    def _supervise_once(self) -> None:
        self._wait(_SUPERVISE_S)
        if self._closing.is_set():
            return
        assert self._store is not None
        now = time.monotonic()
        with self._lock:
            for slot in self._slots:
                if slot.restart_at is not None:
                    if now >= slot.restart_at:
                        slot.restarts += 1
                        self._spawn(slot)
                    continue
                ended = self._poll(slot)
                if ended is not None:
                    cause, pid = ended
                    slot.died(
                        self._store, cause=cause, pid=pid, max_attempts=self.max_attempts, now=now
                    )


class _ProcessSlot(_Slot):
    """A slot whose worker is a spawned process reporting its claims over a pipe."""

    def __init__(self, index: int) -> None:
        super().__init__(index)
        self.process: Any = None
        self.conn: Any = None

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()


class LocalPool(_SupervisedPool[_ProcessSlot]):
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
        viewer_address: tuple[str, int] | None = None,
    ) -> None:
        super().__init__(
            store_path,
            runs_dir,
            n_workers,
            _ProcessSlot,
            max_attempts=max_attempts,
            grace_s=grace_s,
            idle_poll_s=idle_poll_s,
            viewer_address=viewer_address,
        )
        self._ctx = mp.get_context("spawn")
        # Flags in shared memory, not Events: a worker killed inside Event.wait() would leave
        # the Event's lock held and hang the next set().
        self._stop_claiming = self._ctx.RawValue("b", 0)
        self._abandon = self._ctx.RawValue("b", 0)

    # -- lifecycle

    def start(self) -> None:
        """Spawn the workers and the supervisor thread."""
        self._check_not_started()
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._store = Store(self.store_path)
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)
        self._start_supervisor()

    def _stop_workers(self, grace_s: float) -> None:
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

    def worker_pids(self) -> list[int]:
        """The pids of the live workers."""
        return [w.pid for w in self.workers() if w.alive and w.pid is not None]

    # -- supervision (the supervisor thread; `_lock` guards slot changes)

    def _spawn(self, slot: _ProcessSlot) -> None:
        slot.begin(self._prefix)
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
                self.viewer_address,
            ),
            name=f"dexdash-worker-{slot.index}",
            daemon=True,
        )
        slot.process.start()
        send.close()  # the child holds its own end; EOF here once it exits
        slot.conn = receive

    def _wait(self, timeout_s: float) -> None:
        waitables = []
        for slot in self._slots:
            if slot.process is not None and slot.restart_at is None:
                waitables += [slot.conn, slot.process.sentinel]
        if waitables:
            multiprocessing.connection.wait(waitables, timeout=timeout_s)
        else:
            time.sleep(timeout_s)

    def _poll(self, slot: _ProcessSlot) -> tuple[str, int | None] | None:
        self._drain(slot)
        code = slot.process.exitcode
        if code is None:
            return None
        slot.conn.close()
        return _describe_exit(code), slot.process.pid

    def _drain(self, slot: _ProcessSlot) -> None:
        """Read the worker's claim reports."""
        conn = slot.conn
        if conn is None or conn.closed:
            return
        try:
            while conn.poll():
                slot.note(*conn.recv())
        except (EOFError, OSError):
            pass


def _join_all(processes: list[Any], timeout_s: float | None) -> bool:
    """Join every process within `timeout_s` in all (None: wait); True if all ended."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    for process in processes:
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
        process.join(remaining)
    return all(p.exitcode is not None for p in processes)
