"""`RayPool`: the server's worker pool on Ray actors (`dexdash serve --backend ray`), on one
machine or a cluster whose nodes share no filesystem.

Only the server opens the job store and writes the runs directory. Each of the N slots is a
server `dexdash.jobs.worker.Worker` in a thread of this process, driving one Ray actor
(`dexdash.jobs.ray_actor.EpisodeActor`) through a `dexdash.jobs.ray_runner.RemoteRunner`:
the worker claims an episode (or a batch), the actor gets the run plan and the indices and
streams back the outcomes, and the worker records each one the moment it arrives, through
the same code as a local worker (the store row, the HDF5 file, the video). So a SIGKILL of
the server loses no recorded episode, and its next start re-queues the running ones.
Checkpoints and replay datasets go to the actors' nodes through Ray's object store, once per
job (`ray_wire.ShippedFile`); viewer frames come back through the actors' streams.

The rules of `dexdash.jobs.local_pool.LocalPool`, with its slot bookkeeping
(`dexdash.jobs.supervisor`): when an actor is lost (killed, crashed, or its node died), its
thread's worker ends with `WorkerLost`; the episodes it was running are failed with retry
(`fail_episode(retry=True)`: queued again while they have had fewer than `max_attempts`
attempts, else failed with "worker died: ..."), and a new actor takes the slot under a new
name (`host:pid:w<slot>.<generation>`). Ray places it on a node that has the resources it
asks for; until one has (a lost node comes back, another joins) it waits, and its slot
claims nothing. `close()` stops claiming, gives running episodes `grace_s`, then abandons
them (back to the queue) and kills the actors.

`resources` is what each actor asks of Ray: {"CPU": 1} unless given; "GPU" for policies
that need one (`--ray_resources '{"GPU": 1}'`), any custom resource of the nodes'
(`ray start --resources`) to pick them. Every node needs dexdash (and what its policies
import) installed; none needs the runs directory.

Ray is imported only when it is needed (`import_ray`; extra `dexdash[ray]`). With `address`
the pool connects to that cluster (`host:port`, or "auto": the one `ray start` started);
without one it starts a local instance with a CPU for each actor. A Ray already initialised
in this process is used as it is. `close()` shuts down only a Ray that the pool
initialised. The actors belong to this process: Ray ends them when it exits.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import sys
import threading
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.io.disk import DEFAULT_MIN_FREE_MB, DiskGuard
from dexdash.jobs.episode_runner import WorkerLost
from dexdash.jobs.ray_actor import ACTOR_CONCURRENCY, EpisodeActor
from dexdash.jobs.ray_runner import AgentShipper, FrameForwarder, RemoteJobs, describe_end
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import ABANDON_S, DEFAULT_MAX_ATTEMPTS, Slot, StorePool
from dexdash.jobs.worker import IDLE_POLL_S, Worker

__all__ = ["DEFAULT_RESOURCES", "RAY_MISSING", "RayPool", "import_ray", "parse_resources"]

RAY_MISSING = '--backend ray needs Ray: pip install "dexdash[ray]"'
DEFAULT_RESOURCES: Mapping[str, float] = {"CPU": 1.0}
# How long every actor gets to be placed by Ray and start when the pool starts.
START_TIMEOUT_S = 120.0
_READY_POLL_S = 0.5
_JOIN_AFTER_KILL_S = 5.0


def import_ray() -> Any:
    """The `ray` module, or a `DexdashError` that says how to install it."""
    try:
        import ray
    except ModuleNotFoundError as exc:
        if exc.name != "ray":  # Ray is there but broken: show what is missing
            raise
        raise DexdashError(RAY_MISSING) from None
    return ray


def parse_resources(value: str | Mapping[str, Any] | None) -> dict[str, float]:
    """What each actor asks of Ray, from a JSON object of resource names and amounts
    (`{"GPU": 1}`, `{"CPU": 2, "dexdash_node": 1}`); "CPU" is 1 unless given."""
    if value is None:
        return dict(DEFAULT_RESOURCES)
    form = 'a JSON object of Ray resources per worker, e.g. {"CPU": 1, "GPU": 1}'
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError as exc:
            raise DexdashError(f"--ray_resources is {form}; got {value!r} ({exc})") from None
    if not isinstance(value, Mapping):
        raise DexdashError(f"--ray_resources is {form}; got {value!r}")
    resources = dict(DEFAULT_RESOURCES)
    for name, amount in value.items():
        if (
            not isinstance(name, str)
            or not name
            or isinstance(amount, bool)
            or not isinstance(amount, int | float)
            or not math.isfinite(amount)
            or amount < 0
        ):
            raise DexdashError(
                f"--ray_resources: each entry is a resource name and an amount >= 0; got "
                f"{name!r}: {amount!r} ({form})"
            )
        resources[name] = float(amount)
    return resources


class _ActorSlot(Slot):
    """A slot whose worker is a server thread driving a Ray actor."""

    def __init__(self, index: int) -> None:
        super().__init__(index)
        self.actor: Any = None
        self.thread: threading.Thread | None = None
        self.reports: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.ended: str | None = None  # why its thread ended, once it has
        self.actor_pid: int | None = None  # once the actor has said it started

    @property
    def pid(self) -> int | None:
        return self.actor_pid

    @property
    def alive(self) -> bool:
        return self.actor is not None and self.actor_pid is not None and self.ended is None


class RayPool(StorePool[_ActorSlot]):
    """`n_workers` Ray actors running the episodes of the store at `store_path`, whose files
    this process writes under `runs_dir/<job_id>/`, on the Ray cluster at `address`
    (default: a local instance); each actor asks Ray for `resources`, and `start()` fails
    when one has not started within `start_timeout_s`."""

    def __init__(
        self,
        store_path: str | os.PathLike[str],
        runs_dir: str | os.PathLike[str],
        n_workers: int,
        *,
        address: str | None = None,
        resources: Mapping[str, float] | None = None,
        max_attempts: int = DEFAULT_MAX_ATTEMPTS,
        grace_s: float = 10.0,
        idle_poll_s: float = IDLE_POLL_S,
        viewer_address: tuple[str, int] | None = None,
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
        start_timeout_s: float = START_TIMEOUT_S,
    ) -> None:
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
        self.resources = parse_resources(resources)
        self.start_timeout_s = float(start_timeout_s)
        self._ray: Any = None
        self._actor_class: Any = None
        self._shipper: AgentShipper | None = None
        self._frames: FrameForwarder | None = None
        self._owns_ray = False
        self._stop_claiming = threading.Event()
        self._abandon = threading.Event()
        self._news = threading.Event()  # a slot has reported, or its thread ended

    # -- lifecycle

    def start(self) -> None:
        """Join (or start) Ray, start the actors, wait until each has started, and start the
        supervisor thread."""
        self._check_not_started()
        ray = import_ray()
        self._open_store()
        try:
            self._ray = ray
            self._init_ray()
            resources = dict(self.resources)
            self._actor_class = ray.remote(EpisodeActor).options(
                num_cpus=resources.pop("CPU"),
                num_gpus=resources.pop("GPU", 0),
                resources=resources,
                max_concurrency=ACTOR_CONCURRENCY,
                max_restarts=0,
            )
            self._shipper = AgentShipper(ray)
            if self.viewer_address is not None:
                host, port = self.viewer_address
                self._frames = FrameForwarder((str(host), int(str(port))))
            with self._lock:
                for slot in self._slots:
                    self._spawn(slot)
            self._await_started()
        except BaseException:
            self._end()
            raise
        self._start_supervisor()

    def _stop_workers(self, grace_s: float) -> None:
        self._stop_claiming.set()  # idle workers wait on it: they wake at once
        if not self._join(grace_s):
            self._abandon.set()
            self._join(ABANDON_S)
        self._end()

    def _join(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        for slot in self._slots:
            if slot.thread is not None:
                slot.thread.join(max(0.0, deadline - time.monotonic()))
        return not any(s.thread is not None and s.thread.is_alive() for s in self._slots)

    def _init_ray(self) -> None:
        ray = self._ray
        if ray.is_initialized():
            return
        try:
            if self.address is None:
                # "local": a new instance, never one that happens to run on this machine.
                ray.init(
                    address="local",
                    num_cpus=math.ceil(self.n_workers * self.resources["CPU"]),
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
        """Kill every actor, wait for the slots' threads, re-queue what they left running,
        close the store, and shut down a Ray this pool initialised."""
        assert self._store is not None
        self._abandon.set()
        with self._lock:
            for slot in self._slots:
                self._kill(slot)
        self._join(_JOIN_AFTER_KILL_S)  # a lost actor ends its thread's worker at once
        with self._lock:
            for slot in self._slots:
                self._drain(slot)  # what its worker said as it stopped
                if slot.name:
                    # Killed before it could re-queue its episodes itself (one that ended
                    # cleanly left none running).
                    self._owed.append(slot.give_back())
                slot.claimed = set()
        self._pay_owed_at_close()
        self._store.close()
        if self._frames is not None:
            self._frames.close()
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray = False

    def _await_started(self) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        for slot in self._slots:
            while slot.actor_pid is None:
                ended = self._drain(slot)
                if ended is not None:
                    raise DexdashError(f"worker {slot.name} did not start: {ended}")
                if slot.actor_pid is not None:
                    break
                if time.monotonic() > deadline:
                    asks = ", ".join(f"{k} {v:g}" for k, v in self.resources.items())
                    has = self._ray.cluster_resources()
                    have = ", ".join(f"{k} {has.get(k, 0):g}" for k in self.resources)
                    raise DexdashError(
                        f"Ray did not start worker {slot.name} within "
                        f"{self.start_timeout_s:g} s; each worker is an actor of {asks} "
                        f"(--ray_resources) and the cluster has {have} for "
                        f"{self.n_workers} workers"
                    )
                self._news.wait(_READY_POLL_S)
                self._news.clear()

    # -- supervision (the supervisor thread; `_lock` guards slot changes)

    def _spawn(self, slot: _ActorSlot) -> None:
        slot.begin(self._prefix)
        slot.actor_pid = None
        slot.ended = None
        slot.reports = queue.SimpleQueue()
        slot.actor = self._actor_class.remote(
            slot.name, self.viewer_address is not None, self.resources["CPU"]
        )
        slot.thread = threading.Thread(
            target=self._slot_main,
            args=(slot, slot.actor, slot.name, slot.reports),
            name=f"dexdash-worker-{slot.name}",
            daemon=True,
        )
        slot.thread.start()

    def _slot_main(
        self, slot: _ActorSlot, actor: Any, name: str, reports: queue.SimpleQueue[Any]
    ) -> None:
        """The slot's thread: wait until Ray has placed the actor, then run a server worker
        on it until the pool stops or the actor is lost."""
        ended = "its worker loop ended"
        pid: int | None = None
        try:
            ref = actor.ready.remote()
            while not self._ray.wait([ref], timeout=_READY_POLL_S)[0]:
                if self._stop_claiming.is_set() or self._abandon.is_set():
                    return  # never placed: nothing to clean up
            jobs = RemoteJobs(
                self._ray, actor, shipper=self._shipper_of(), frames=self._frames, pid=lambda: pid
            )
            pid, _node = jobs.get(ref)

            def report(kind: str, job_id: str, index: int, reason: str | None) -> None:
                reports.put((kind, job_id, index, reason))
                self._news.set()

            reports.put(("started", pid))
            self._news.set()
            Worker(
                self._store_of(),
                self.runs_dir,
                name,
                should_stop=self._stop_claiming.is_set,
                must_abandon=self._abandon.is_set,
                idle=self._stop_claiming.wait,  # a stop wakes an idle worker at once
                report=report,
                idle_poll_s=self.idle_poll_s,
                disk=DiskGuard([self.runs_dir, self.store_path.parent], self.min_free_mb),
                pool_size=self.n_workers,
                load_runner=jobs,
            ).run()
        except WorkerLost as exc:
            ended = exc.cause
        except BaseException as exc:  # a bug of the worker's: printed, as a process's is
            ended = f"{type(exc).__name__}: {exc}".splitlines()[0]
            print(f"dexdash pool: worker {name} failed:", file=sys.stderr)
            traceback.print_exception(exc, file=sys.stderr)
        finally:
            slot.ended = ended
            self._news.set()

    def _shipper_of(self) -> AgentShipper:
        assert self._shipper is not None
        return self._shipper

    def _store_of(self) -> Store:
        assert self._store is not None
        return self._store

    def _wait(self, timeout_s: float) -> None:
        self._news.wait(timeout_s)
        self._news.clear()

    def _poll(self, slot: _ActorSlot) -> tuple[str, int | None] | None:
        cause = self._drain(slot)
        if cause is None:
            return None
        self._kill(slot)  # an actor whose worker ended is still up, unless it was lost
        return cause, slot.actor_pid

    def _kill(self, slot: _ActorSlot) -> None:
        if slot.actor is not None:
            try:
                self._ray.kill(slot.actor, no_restart=True)
            except Exception as exc:  # its node is gone: so is it
                print(
                    f"dexdash pool: worker {slot.name}: {describe_end(self._ray, exc)}",
                    file=sys.stderr,
                )
        slot.actor = None

    def _drain(self, slot: _ActorSlot) -> str | None:
        """Read the slot's reports; why its thread ended, if it did."""
        done = slot.ended  # read first: reports made before the end are all queued
        while True:
            try:
                report = slot.reports.get_nowait()
            except queue.Empty:
                break
            if report[0] == "started":
                slot.actor_pid = report[1]
            else:
                slot.note(*report)
        if done is not None and slot.thread is not None:
            slot.thread.join()
            slot.thread = None
            return done
        return None
