"""`LocalPool`: the server's worker pool of N spawned processes (`dexdash serve`).

Each worker is a spawned process (`dexdash.jobs.processes`, as `dexdash eval --workers`'
are) around a `dexdash.jobs.worker.Worker` on its own connection to the store, the pool's
source (`StorePool`); it reports each claim over a pipe. The supervisor thread
(`dexdash.jobs.supervisor`) replaces a worker that dies and retries its episode. `close()`
stops the workers cleanly: no new claims; running episodes get `grace_s` to finish, then
are abandoned (back to the queue) within one control step; a worker that still does not
exit is terminated and its episode re-queued.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from typing import Any

from dexdash.io.disk import DEFAULT_MIN_FREE_MB, DiskGuard
from dexdash.jobs import processes
from dexdash.jobs.processes import ProcessSlot
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import DEFAULT_MAX_ATTEMPTS, StorePool, WorkerInfo, WorkerPool
from dexdash.jobs.worker import IDLE_POLL_S, EpisodeInterrupted, Worker

__all__ = ["DEFAULT_MAX_ATTEMPTS", "LocalPool", "WorkerInfo", "WorkerPool"]


class LocalPool(StorePool[ProcessSlot]):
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
        min_free_mb: float = DEFAULT_MIN_FREE_MB,
        device: str | None = None,
    ) -> None:
        self.device = device  # the policies' torch device (None: a GPU when there is one)
        super().__init__(
            store_path,
            runs_dir,
            n_workers,
            ProcessSlot,
            max_attempts=max_attempts,
            grace_s=grace_s,
            idle_poll_s=idle_poll_s,
            viewer_address=viewer_address,
            min_free_mb=min_free_mb,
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
        self._open_store()
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)
        self._start_supervisor()

    def _stop_workers(self, grace_s: float) -> None:
        self._stop_claiming.value = 1
        processes.stop(self._slots, grace_s, self._abandon)
        assert self._store is not None
        with self._lock:
            for slot in self._slots:
                self._drain(slot)  # what it said as it stopped
                if slot.process is not None and slot.process.exitcode != 0:
                    # Stopped before it could re-queue its episodes itself: not its failure.
                    self._owed.append(slot.give_back())
                slot.claimed = set()
                if slot.conn is not None:
                    slot.conn.close()
        self._pay_owed_at_close()
        self._store.close()

    # -- what it is doing

    def worker_pids(self) -> list[int]:
        """The pids of the live workers."""
        return [w.pid for w in self.workers() if w.alive and w.pid is not None]

    # -- supervision (the supervisor thread; `_lock` guards slot changes)

    def _spawn(self, slot: ProcessSlot) -> None:
        slot.begin(self._prefix)
        slot.start(
            self._ctx,
            _worker_main,
            (
                os.fspath(self.store_path),
                os.fspath(self.runs_dir),
                slot.name,
                self._stop_claiming,
                self._abandon,
                os.getpid(),
                self.idle_poll_s,
                self.viewer_address,
                self.min_free_mb,
                _slot_device(self.device, slot.index),
                self.n_workers,
            ),
            duplex=False,
        )

    def _wait(self, timeout_s: float) -> None:
        processes.wait(self._slots, timeout_s)

    def _poll(self, slot: ProcessSlot) -> tuple[str, int | None] | None:
        self._drain(slot)
        return processes.ended(slot)

    def _drain(self, slot: ProcessSlot) -> None:
        """Read the worker's claim reports."""
        for report in slot.messages():
            slot.note(*report)


def _slot_device(device: str | None, slot: int) -> str | None:
    """What worker `slot` is told: "cuda" becomes "cuda#<slot>" (resolved to a GPU in the
    worker, which knows how many there are: `_gpu_of`)."""
    return f"cuda#{slot}" if device == "cuda" else device


def _gpu_of(device: str | None) -> str | None:
    """A worker's device: "cuda#k" is GPU k modulo the GPUs this machine has."""
    if device is None or not device.startswith("cuda#"):
        return device
    import torch

    count = torch.cuda.device_count()
    return f"cuda:{int(device[5:]) % count}" if count > 1 else "cuda"


def _worker_main(
    conn: Any,
    store_path: str,
    runs_dir: str,
    name: str,
    stop_claiming: Any,
    abandon: Any,
    parent_pid: int,
    idle_poll_s: float = IDLE_POLL_S,
    viewer_address: tuple[str, int] | None = None,
    min_free_mb: float = DEFAULT_MIN_FREE_MB,
    device: str | None = None,
    pool_size: int = 1,
) -> None:
    """A spawned worker process: a `Worker` on its own store connection.

    `conn` (the write end of a pipe) carries the worker's claim reports to the pool
    (`Worker`'s `report`).
    `stop_claiming` and `abandon` are the pool's flags (shared `RawValue`s: no lock a killed
    process could leave held). SIGTERM abandons the running episode (re-queued) and exits;
    so does the parent's death (an orphan must not keep writing results that a restarted
    server runs again). SIGINT is ignored: Ctrl-C reaches the whole group, the pool stops us.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    terminated = []
    signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(signum))

    def must_abandon() -> bool:
        return bool(abandon.value) or bool(terminated) or os.getppid() != parent_pid

    def report(kind: str, job_id: str, index: int, reason: str | None) -> None:
        try:
            conn.send((kind, job_id, index, reason))
        except OSError:  # the pool is gone
            raise EpisodeInterrupted(f"worker {name}: the pool is gone") from None

    with Store(store_path) as store:
        Worker(
            store,
            runs_dir,
            name,
            should_stop=lambda: bool(stop_claiming.value),
            must_abandon=must_abandon,
            report=report,
            idle_poll_s=idle_poll_s,
            viewer_address=viewer_address,
            disk=DiskGuard([runs_dir, os.path.dirname(os.path.abspath(store_path))], min_free_mb),
            device=_gpu_of(device),
            pool_size=pool_size,
        ).run()
    conn.close()
