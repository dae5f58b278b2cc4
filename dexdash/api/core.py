"""`ServerCore`: what the routes of a running server use (its store, pool, event hub, ...),
and the server's state as `/api/health` tells it.

The lifespan (`dexdash.api.app`) builds one. On a disk too full to open the store for
writing, the server starts read-only (`read_only` says why): the store is only read, no pool
runs, and new work is refused with 507; once space is back, the lifespan opens the store for
writing, starts the pool and a new event hub, and swaps them in here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dexdash.io.disk import DiskFullError, DiskGuard, DiskState
from dexdash.jobs.supervisor import SupervisorState, WorkerInfo

if TYPE_CHECKING:
    from dexdash.api.events import EventHub
    from dexdash.api.resolver import Resolver
    from dexdash.api.tracking import JobTrackers
    from dexdash.jobs.store import Store
    from dexdash.jobs.supervisor import WorkerPool
    from dexdash.viz import Viewer

__all__ = ["STALE_HEARTBEAT_S", "IdlePool", "ServerCore"]

STALE_HEARTBEAT_S = 10.0  # a supervisor loop goes round every 0.1 s; this long is stuck


class IdlePool:
    """The pool of a read-only server: no workers, no supervisor."""

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass

    def workers(self) -> list[WorkerInfo]:
        return []

    def supervisor(self) -> SupervisorState:
        return SupervisorState(
            alive=False, heartbeat_at=None, errors=0, last_error=None, owed_writes=0
        )


@dataclass(eq=False)
class ServerCore:
    """The running server's parts; `read_only` is why it takes no work (None: it does)."""

    store: Store
    pool: WorkerPool
    events: EventHub
    resolver: Resolver
    viewer: Viewer | None
    disk: DiskGuard
    read_only: str | None = None
    trackers: JobTrackers | None = None  # `dexdash serve --log_to`

    def disk_state(self) -> DiskState:
        return self.disk.state()

    def waiting_reason(self, state: DiskState | None = None) -> str | None:
        """Why queued work does not start now (None: it does)."""
        if self.read_only is not None:
            return self.read_only
        state = self.disk_state() if state is None else state
        reason = state.reason()
        return None if reason is None else f"waiting for disk space: {reason}"

    def check_takes_work(self, doing: str = "new jobs are refused") -> None:
        """Raise `DiskFullError` (a 507) when the server cannot take new work now."""
        if self.read_only is not None:
            raise DiskFullError(f"{self.read_only}; {doing}")
        self.disk.check(doing)

    def status(self, state: DiskState | None = None) -> str:
        """ "ok", or what is wrong: "read_only", "disk_full", "supervisor_stalled"."""
        if self.read_only is not None:
            return "read_only"
        state = self.disk_state() if state is None else state
        if not state.ok:
            return "disk_full"
        supervisor = self.pool.supervisor()
        beat = supervisor.heartbeat_at
        if not supervisor.alive or (beat is not None and time.time() - beat > STALE_HEARTBEAT_S):
            return "supervisor_stalled"
        return "ok"
