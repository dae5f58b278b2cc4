"""What every worker pool shares: its slots, and the supervisor thread that keeps them full.

A pool is written against its `dexdash.jobs.episode_source.EpisodeSource`: its workers
claim episodes from it (there is no separate scheduler: the server's store orders the work
in `claim_next_episode`) and the pool only keeps N workers alive and cleans up after those
that die: a worker that dies (killed, segfault) is replaced; the episode it was running is
retried (`EpisodeSource.retry`): queued again while it has had fewer than `max_attempts`
attempts, else failed with "worker died: ...". What else it held is given back
(`EpisodeSource.give_back`), an episode it reported "uncounted" (it was going back to the
queue for lack of space when the worker had to stop) without counting the attempt. A worker
that dies again and again (at start-up, or episode after episode) is restarted with a
growing delay, and its exit is printed.

The supervisor never stops and never spins: the writes a death needs are owed until they
succeed (tried again with backoff: a full disk may refuse the store's for hours); an error
in the supervisor is printed once per kind (where it was raised) with its traceback, then
counted, and the loop backs off while errors repeat. `supervisor()` says when the loop last
went round (its heartbeat), so a stuck one shows in `/api/health`.

Worker names are unique to a pool (`host:pid:w<slot>.<generation>`), so a result of an old
worker is never taken for a new claim. The server's pools are `StorePool`s (their source
the job store): `dexdash.jobs.local_pool.LocalPool` (spawned processes) and
`dexdash.jobs.ray_pool.RayPool` (Ray actors); `dexdash eval --workers N` runs
`dexdash.jobs.eval_pool.EvalPool` (spawned processes, an in-memory source). Each says how a
worker starts, how its news arrives and how its end is seen.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from dexdash.io.disk import DEFAULT_MIN_FREE_MB
from dexdash.jobs.episode_source import EpisodeSource, StoreSource
from dexdash.jobs.error_log import ErrorLog
from dexdash.jobs.store import Store

__all__ = [
    "ABANDON_S",
    "DEFAULT_MAX_ATTEMPTS",
    "Slot",
    "StorePool",
    "SupervisedPool",
    "SupervisorState",
    "WorkerInfo",
    "WorkerPool",
]

DEFAULT_MAX_ATTEMPTS = 3  # the first run and 2 retries
_SUPERVISE_S = 0.1
ABANDON_S = 5.0  # after `grace_s`: how long workers get to abandon their episode and exit
_QUICK_DEATH_S = 5.0  # a worker that dies this soon after start, with no claim, backs off
_STABLE_S = 60.0  # a worker that lived this long before it died starts its count afresh
_MAX_BACKOFF_S = 30.0

Owed = Callable[[EpisodeSource], None]  # a write the supervisor owes until it succeeds


@dataclass(frozen=True)
class WorkerInfo:
    """One worker slot as the pool sees it now."""

    slot: int
    name: str
    pid: int | None
    alive: bool
    job_id: str | None  # the episode it is running, if any (the first of a batch)
    episode_index: int | None
    restarts: int
    episodes: int = 0  # how many it runs now (a batch runs several in lockstep)


@dataclass(frozen=True)
class SupervisorState:
    """The supervisor thread as `/api/health` shows it."""

    alive: bool
    heartbeat_at: float | None  # time.time() when its loop last went round
    errors: int  # supervisor errors so far (each kind printed once)
    last_error: str | None  # the latest one's last line
    owed_writes: int  # store writes of dead workers not yet recorded (a full disk)


class WorkerPool(Protocol):
    """What the server needs of a pool (local processes, or Ray actors)."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    def workers(self) -> list[WorkerInfo]: ...

    def supervisor(self) -> SupervisorState: ...


class Slot:
    """One worker slot and what its worker is doing, whatever runs it (touched by the
    supervisor thread only, read by `workers()`). Subclasses say how to find the worker's
    `pid` and whether it is `alive`."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.generation = -1
        self.name = ""
        self.started_at = 0.0
        # The episodes it runs (several when it runs a batch in lockstep).
        self.claimed: set[tuple[str, int]] = set()
        # Episodes whose no-space re-queue it had not recorded when it stopped: reasons.
        self.uncounted: dict[tuple[str, int], str] = {}
        self.ever_claimed = False
        self.deaths = 0  # in a row: reset by a recorded episode or a long life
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
        self.claimed = set()
        self.uncounted = {}
        self.ever_claimed = False
        self.restart_at = None

    def note(self, kind: str, job_id: str, index: int, reason: str | None = None) -> None:
        """A claim report of the worker: "claimed", "released" once recorded, or
        "uncounted" (its re-queue for lack of space, `reason`, is still owed)."""
        key = (job_id, index)
        if kind == "claimed":
            self.claimed.add(key)
            self.ever_claimed = True
        elif kind == "uncounted":
            self.uncounted[key] = reason or "no space left: queued again"
        elif key in self.claimed:
            self.claimed.discard(key)
            if key not in self.uncounted:
                self.deaths = 0  # it got an episode done

    def give_back(self) -> Owed:
        """The owed write that puts the worker's running episodes back in the queue (those
        it reported "uncounted" without counting the attempt); its claims are forgotten."""
        name, uncounted = self.name, dict(self.uncounted)
        self.claimed, self.uncounted = set(), {}

        def record(source: EpisodeSource) -> None:
            source.give_back(name, uncounted)

        return record

    def info(self) -> WorkerInfo:
        first = min(self.claimed) if self.claimed else None
        return WorkerInfo(
            slot=self.index,
            name=self.name,
            pid=self.pid,
            alive=self.alive,
            job_id=None if first is None else first[0],
            episode_index=None if first is None else first[1],
            restarts=self.restarts,
            episodes=len(self.claimed),
        )

    def died(self, *, cause: str, pid: int | None, max_attempts: int, now: float) -> Owed:
        """The slot's worker ended (`cause`) while the pool runs: schedule its replacement
        (later, the more often it has died in a row), and return the store writes its death
        needs: retry (or fail) the episode it was running, put back any claim it made but
        had not reported. The supervisor owes them until they succeed."""
        claimed = sorted(k for k in self.claimed if k not in self.uncounted)
        name, requeue = self.name, self.give_back()
        quick = not self.ever_claimed and now - self.started_at < _QUICK_DEATH_S
        if now - self.started_at >= _STABLE_S:
            self.deaths = 0
        self.deaths += 1
        delay = 0.0 if self.deaths == 1 and not quick else min(_MAX_BACKOFF_S, 0.5 * 2**self.deaths)
        self.restart_at = now + delay
        print(
            f"dexdash pool: worker {name} (pid {pid}) died: {cause}; restarting it"
            + (f" in {delay:.1f} s" if delay else ""),
            file=sys.stderr,
        )

        def record(source: EpisodeSource) -> None:
            for job_id, index in claimed:
                error = f"worker died: {cause} (worker {name}, pid {pid}) while running "
                error += f"episode {index}"
                source.retry(name, job_id, index, error=error, max_attempts=max_attempts)
            requeue(source)

        return record


_S = TypeVar("_S", bound=Slot)
_P = TypeVar("_P", bound="SupervisedPool[Any]")


class SupervisedPool(Generic[_S]):
    """What every pool shares: its arguments, its slots, and the supervisor thread that
    replaces a dead worker. A subclass sets its `_source` as it starts, starts a worker in a
    slot (`_spawn`), waits for news of its workers (`_wait`) and tells whether a slot's
    worker has ended (`_poll`)."""

    def __init__(
        self, n_workers: int, slot_type: type[_S], *, max_attempts: int, grace_s: float
    ) -> None:
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ValueError(f"n_workers must be an int >= 1; got {n_workers!r}")
        if isinstance(max_attempts, bool) or not isinstance(max_attempts, int) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an int >= 1; got {max_attempts!r}")
        if not grace_s >= 0:
            raise ValueError(f"grace_s must be seconds >= 0; got {grace_s!r}")
        self.n_workers = n_workers
        self.max_attempts = max_attempts
        self.grace_s = float(grace_s)
        self._prefix = f"{socket.gethostname()}:{os.getpid()}"
        self._slots = [slot_type(i) for i in range(n_workers)]
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._source: EpisodeSource | None = None
        self._owed: list[Owed] = []
        self._owed_retry_at = 0.0
        self._owed_delay = 0.0
        self._errors = ErrorLog()
        self._heartbeat_at: float | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_workers={self.n_workers})"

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

    def supervisor(self) -> SupervisorState:
        """Whether the supervisor thread runs, when its loop last went round, its errors."""
        with self._lock:
            owed = len(self._owed)
        return SupervisorState(
            alive=self._thread is not None and self._thread.is_alive(),
            heartbeat_at=self._heartbeat_at,
            errors=self._errors.total,
            last_error=self._errors.last,
            owed_writes=owed,
        )

    # -- for the subclasses

    def _check_not_started(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{self!r} was already started")

    def _start_supervisor(self) -> None:
        self._heartbeat_at = time.time()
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
        failing = 0  # supervisor errors in a row: the loop waits longer after each
        while not self._closing.is_set():
            try:
                self._supervise_once()
                failing = 0
            except Exception as exc:  # never lose a supervisor error, never stop supervising
                self._errors.report(exc)
                failing += 1
                self._closing.wait(min(5.0, 0.1 * 2**failing))
            self._heartbeat_at = time.time()

    def _supervise_once(self) -> None:
        self._wait(_SUPERVISE_S)
        if self._closing.is_set():
            return
        now = time.monotonic()
        with self._lock:
            for slot in self._slots:
                if slot.restart_at is not None:
                    if now >= slot.restart_at:
                        try:
                            self._spawn(slot)
                        except Exception:
                            slot.restart_at = now + 5.0  # could not start one: try again
                            raise
                        slot.restarts += 1
                    continue
                ended = self._poll(slot)
                if ended is not None:
                    cause, pid = ended
                    self._owed.append(
                        slot.died(cause=cause, pid=pid, max_attempts=self.max_attempts, now=now)
                    )
                    self._owed_retry_at = now
                    self._died(slot, cause)
        self._pay_owed(now)

    def _died(self, slot: _S, cause: str) -> None:
        """A slot's worker has ended (`cause`); its replacement is scheduled."""

    def _pay_owed_at_close(self) -> None:
        """What is still owed when the pool closes: tried once; what fails is left to the
        next server's start (it re-queues every running episode)."""
        try:
            self._pay_owed(time.monotonic(), report=False)
        finally:
            if self._owed:
                print(
                    f"dexdash pool: {len(self._owed)} store writes could not be recorded at "
                    "close (the disk is full?); the next start re-queues their episodes",
                    file=sys.stderr,
                )

    def _pay_owed(self, now: float, *, report: bool = True) -> None:
        """Try the owed store writes, in order, when their backoff allows; one that fails
        stays owed (with those after it) and is tried again later, the delay doubling."""
        if not self._owed or (report and now < self._owed_retry_at):
            return
        assert self._source is not None
        while self._owed:
            try:
                self._owed[0](self._source)
            except Exception as exc:  # reported once per kind; workers are still watched
                if report:
                    self._errors.report(exc)
                self._owed_delay = min(_MAX_BACKOFF_S, max(0.5, self._owed_delay * 2))
                self._owed_retry_at = now + self._owed_delay
                return
            with self._lock:
                self._owed.pop(0)
        self._owed_delay = 0.0


class StorePool(SupervisedPool[_S]):
    """A pool of the server: its workers run the episodes of the job store at
    `store_path`, writing each job's files under `runs_dir/<job_id>/`, claiming nothing
    while the disk has less than `min_free_mb` free, and publish the poses of their
    episodes to the live viewer at `viewer_address` (None: nowhere)."""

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
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
    ) -> None:
        super().__init__(n_workers, slot_type, max_attempts=max_attempts, grace_s=grace_s)
        if not (isinstance(min_free_mb, int | float) and min_free_mb >= 0):
            raise ValueError(f"min_free_mb must be MB >= 0; got {min_free_mb!r}")
        self.store_path = Path(store_path)
        self.runs_dir = Path(runs_dir)
        self.idle_poll_s = float(idle_poll_s)
        self.min_free_mb = float(min_free_mb)
        self.viewer_address = None if viewer_address is None else tuple(viewer_address)
        self._store: Store | None = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.store_path)!r}, n_workers={self.n_workers})"

    def _open_store(self) -> Store:
        """The supervisor's connection to the store, its source (closed by `close`)."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._store = Store(self.store_path)
        self._source = StoreSource(self._store)
        return self._store
