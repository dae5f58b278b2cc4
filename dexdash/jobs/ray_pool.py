"""`RayPool`: the server's worker pool on Ray actors (`dexdash serve --backend ray`).

The interface and the rules of `dexdash.jobs.local_pool.LocalPool`, with its slot bookkeeping
(`dexdash.jobs.supervisor`):
each of the N actors runs a `dexdash.jobs.worker.Worker` loop on its own `Store(store_path)`
connection, and its `run()` streams the worker's claim reports back (a Ray streaming
generator). The supervisor thread, in the server process, reads those streams: it learns of
every claim, and of the actor's death (killed, crashed), which makes the stream raise. Then
the episode the actor was running is failed with retry (`fail_episode(retry=True)`: queued
again while it has had fewer than `max_attempts` attempts, else failed with "worker died:
..."), a claim not reported yet is re-queued, and a new actor takes the slot under a new name
(`host:pid:w<slot>.<generation>`). `close()` stops claiming, gives running episodes `grace_s`,
then abandons them (back to the queue) and kills the actors.

The store is one SQLite file that every actor opens. On one machine that always holds; on a
cluster the runs directory must be on a filesystem that every node mounts at the same path
(and dexdash must be installed on every node): an actor that cannot find the store fails the
pool's start with that message.

Ray is imported only when it is needed (`import_ray`; extra `dexdash[ray]`). With `address` the pool
connects to that cluster (`host:port`, or "auto": the one `ray start` started); without one
it starts a local instance with a CPU for each actor. A Ray already initialised in this
process is used as it is. `close()` shuts down only a Ray that the pool initialised. The
actors belong to this process: Ray ends them when it exits.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.io.disk import DEFAULT_MIN_FREE_MB, DiskGuard
from dexdash.jobs.errors import StoreError
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import (
    ABANDON_S,
    DEFAULT_MAX_ATTEMPTS,
    Slot,
    SupervisedPool,
    requeue_owed,
)
from dexdash.jobs.worker import IDLE_POLL_S, Worker

__all__ = ["RAY_MISSING", "RayPool", "import_ray"]

RAY_MISSING = '--backend ray needs Ray: pip install "dexdash[ray]"'
# How long every actor gets to be placed by Ray and open the store when the pool starts.
_START_TIMEOUT_S = 120.0
_SHARED_FS = (
    "on a Ray cluster the runs directory must be on a filesystem that every node mounts at "
    "the same path"
)


def import_ray() -> Any:
    """The `ray` module, or a `DexdashError` that says how to install it."""
    try:
        import ray
    except ModuleNotFoundError as exc:
        if exc.name != "ray":  # Ray is there but broken: show what is missing
            raise
        raise DexdashError(RAY_MISSING) from None
    return ray


# --- inside an actor ---------------------------------------------------------------------


def _open_store(store_path: str) -> Store:
    """The server's store as an actor opens it: never a new one (a missing file means this
    node does not see the server's runs directory)."""
    where = f"cannot open the job store {store_path} on {socket.gethostname()}"
    if not Path(store_path).is_file():
        raise DexdashError(f"{where}: no such file there; {_SHARED_FS}")
    try:
        return Store(store_path)
    except (StoreError, sqlite3.Error, OSError) as exc:
        raise DexdashError(f"{where}: {exc}; {_SHARED_FS}") from exc


class _RayWorker:
    """The body of one actor: a `Worker` in a thread of it, whose claim reports `run()`
    streams to the pool. The actor runs two calls at once, so `stop()` reaches it while
    `run()` streams."""

    def __init__(
        self,
        store_path: str,
        runs_dir: str,
        name: str,
        idle_poll_s: float,
        viewer_address: tuple[str, int] | None = None,
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
        pool_size: int = 1,
    ) -> None:
        self._store_path = store_path
        self._min_free_mb = min_free_mb
        self._pool_size = pool_size
        self._viewer_address = viewer_address
        self._runs_dir = runs_dir
        self._name = name
        self._idle_poll_s = idle_poll_s
        self._stop_claiming = threading.Event()
        self._abandon = threading.Event()

    def stop(self, abandon: bool) -> None:
        """No new claims; with `abandon`, the running episode stops too (re-queued)."""
        self._stop_claiming.set()
        if abandon:
            self._abandon.set()

    def run(self) -> Iterator[tuple[Any, ...]]:
        """Yields ("started", pid) once the store is open, then the worker's
        ("claimed" | "released", job_id, index) reports until it stops; raises what ended
        its loop otherwise."""
        store = _open_store(self._store_path)
        reports: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        failure: list[BaseException] = []

        def work() -> None:
            try:
                Worker(
                    store,
                    self._runs_dir,
                    self._name,
                    should_stop=self._stop_claiming.is_set,
                    must_abandon=self._abandon.is_set,
                    idle=self._stop_claiming.wait,  # a stop wakes an idle worker at once
                    report=lambda *report: reports.put(report),
                    idle_poll_s=self._idle_poll_s,
                    viewer_address=self._viewer_address,
                    disk=DiskGuard(
                        [self._runs_dir, os.path.dirname(self._store_path)], self._min_free_mb
                    ),
                    pool_size=self._pool_size,
                ).run()
            except BaseException as exc:
                failure.append(exc)
            finally:
                reports.put(None)

        thread = threading.Thread(target=work, name=f"dexdash-worker-{self._name}", daemon=True)
        yield ("started", os.getpid())
        thread.start()
        try:
            while (report := reports.get()) is not None:
                yield report
        finally:
            self.stop(abandon=True)  # the stream was dropped: the worker must not go on
            thread.join()
            store.close()
        if failure:
            raise failure[0]


# --- in the server -----------------------------------------------------------------------


def _describe_end(ray: Any, exc: Exception) -> str:
    """Why an actor's stream raised, in one line."""
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(exc.cause, BaseException):
        cause = exc.cause  # what the actor's run() raised
        return str(cause) if isinstance(cause, DexdashError) else f"{type(cause).__name__}: {cause}"
    # An ActorDiedError ends with why ("... it was killed by `ray.kill`.", "... its worker
    # process has died. Worker exit type: ..."); Ray's advice after that is left out.
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reason = lines[-1] if lines else type(exc).__name__
    return reason.split(" Some common causes")[0].rstrip(".")


class _ActorSlot(Slot):
    """A slot whose worker is a Ray actor streaming its claim reports."""

    def __init__(self, index: int) -> None:
        super().__init__(index)
        self.actor: Any = None
        self.stream: Any = None  # the ObjectRefGenerator of `actor.run()`, until it ends
        self.actor_pid: int | None = None  # once the actor has said it started

    @property
    def pid(self) -> int | None:
        return self.actor_pid

    @property
    def alive(self) -> bool:
        return self.actor is not None and self.actor_pid is not None


class RayPool(SupervisedPool[_ActorSlot]):
    """`n_workers` Ray actors running episodes from the store at `store_path`, writing
    artifacts under `runs_dir/<job_id>/`, on the Ray cluster at `address` (default: a local
    instance)."""

    def __init__(
        self,
        store_path: str | os.PathLike[str],
        runs_dir: str | os.PathLike[str],
        n_workers: int,
        *,
        address: str | None = None,
        max_attempts: int = DEFAULT_MAX_ATTEMPTS,
        grace_s: float = 10.0,
        idle_poll_s: float = IDLE_POLL_S,
        viewer_address: tuple[str, int] | None = None,
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
    ) -> None:
        # Absolute: an actor's working directory is not the server's.
        super().__init__(
            Path(store_path).absolute(),
            Path(runs_dir).absolute(),
            n_workers,
            _ActorSlot,
            max_attempts=max_attempts,
            grace_s=grace_s,
            idle_poll_s=idle_poll_s,
            viewer_address=viewer_address,
            min_free_mb=min_free_mb,
        )
        self.address = address
        self._ray: Any = None
        self._actor_class: Any = None
        self._owns_ray = False

    # -- lifecycle

    def start(self) -> None:
        """Join (or start) Ray, start the actors, wait until each has opened the store, and
        start the supervisor thread."""
        self._check_not_started()
        ray = import_ray()
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._store = Store(self.store_path)
        try:
            self._ray = ray
            self._init_ray()
            self._actor_class = ray.remote(num_cpus=1, max_concurrency=2, max_restarts=0)(
                _RayWorker
            )
            with self._lock:
                for slot in self._slots:
                    self._spawn(slot)
            self._await_started()
        except BaseException:
            self._end()
            raise
        self._start_supervisor()

    def _stop_workers(self, grace_s: float) -> None:
        live = [s for s in self._slots if s.actor is not None]
        for slot in live:
            slot.actor.stop.remote(False)
        if not self._await_ended(live, grace_s):
            for slot in live:
                if slot.stream is not None:
                    slot.actor.stop.remote(True)
            self._await_ended(live, ABANDON_S)
        self._end()

    def _init_ray(self) -> None:
        ray = self._ray
        if ray.is_initialized():
            return
        try:
            if self.address is None:
                # "local": a new instance, never one that happens to run on this machine.
                ray.init(
                    address="local",
                    num_cpus=self.n_workers,
                    include_dashboard=False,
                    logging_level=logging.WARNING,
                )
            else:
                ray.init(address=self.address, logging_level=logging.WARNING)
        except Exception as exc:
            if self.address is None:
                raise DexdashError(f"cannot start a local Ray instance: {exc}") from exc
            raise DexdashError(
                f"cannot connect to the Ray cluster at {self.address!r}: {exc}"
            ) from exc
        self._owns_ray = True

    def _end(self) -> None:
        """Kill every actor, re-queue what they left running, close the store, and shut
        down a Ray this pool initialised."""
        assert self._store is not None
        with self._lock:
            for slot in self._slots:
                self._kill(slot)
                if slot.name:
                    # Killed before it could re-queue its episode itself (one that ended
                    # cleanly left none running).
                    self._owed.append(requeue_owed(slot.name))
                slot.claimed = set()
        self._pay_owed_at_close()
        self._store.close()
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray = False

    def _await_started(self) -> None:
        deadline = time.monotonic() + _START_TIMEOUT_S
        for slot in self._slots:
            while slot.actor_pid is None:
                remaining = max(0.0, deadline - time.monotonic())
                ready, _ = self._ray.wait([slot.stream], timeout=remaining)
                if not ready:
                    cpus = self._ray.cluster_resources().get("CPU", 0)
                    raise DexdashError(
                        f"Ray did not start worker {slot.name} within {_START_TIMEOUT_S:.0f} s; "
                        f"each worker is an actor of 1 CPU and the cluster has {cpus:g} CPUs "
                        f"for {self.n_workers} workers"
                    )
                ended = self._drain(slot)
                if ended is not None:
                    raise DexdashError(f"worker {slot.name} did not start: {ended}")

    def _await_ended(self, slots: list[_ActorSlot], timeout_s: float) -> bool:
        """Read the actors' reports until every stream ended or `timeout_s` passed; True if
        all ended."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                for slot in slots:
                    if slot.stream is not None and self._drain(slot) is not None:
                        slot.stream = None
            pending = [s.stream for s in slots if s.stream is not None]
            remaining = deadline - time.monotonic()
            if not pending or remaining <= 0:
                return not pending
            self._ray.wait(pending, num_returns=1, timeout=remaining)

    # -- supervision (the supervisor thread; `_lock` guards slot changes)

    def _spawn(self, slot: _ActorSlot) -> None:
        slot.begin(self._prefix)
        slot.actor_pid = None
        slot.actor = self._actor_class.remote(
            os.fspath(self.store_path),
            os.fspath(self.runs_dir),
            slot.name,
            self.idle_poll_s,
            self.viewer_address,
            self.min_free_mb,
            self.n_workers,
        )
        slot.stream = slot.actor.run.remote()

    def _wait(self, timeout_s: float) -> None:
        streams = [s.stream for s in self._slots if s.stream is not None]
        if streams:
            self._ray.wait(streams, num_returns=1, timeout=timeout_s)
        else:
            time.sleep(timeout_s)

    def _poll(self, slot: _ActorSlot) -> tuple[str, int | None] | None:
        cause = self._drain(slot)
        if cause is None:
            return None
        self._kill(slot)  # an actor whose loop ended is still up
        return cause, slot.actor_pid

    def _kill(self, slot: _ActorSlot) -> None:
        if slot.actor is not None:
            self._ray.kill(slot.actor, no_restart=True)
        slot.actor = None
        slot.stream = None

    def _drain(self, slot: _ActorSlot) -> str | None:
        """Read the actor's reports that have arrived; why its stream ended, if it did."""
        ray = self._ray
        while slot.stream is not None:
            ready, _ = ray.wait([slot.stream], timeout=0)
            if not ready:
                return None
            try:
                report = ray.get(next(slot.stream))
            except StopIteration:
                return "its worker loop ended"
            except ray.exceptions.RayError as exc:
                return _describe_end(ray, exc)
            if report[0] == "started":
                slot.actor_pid = report[1]
            else:
                slot.note(*report)
        return None
