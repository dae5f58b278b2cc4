"""The server's experiment trackers (`dexdash serve --log_to`): each job is logged to every
destination once it has ended, from a thread of its own, so that a tracker that is down
never fails or holds up a job.

A robustness run is also logged as a whole once its last job ends: its control's job with a
row per factor level (`dexdash.trackers.robustness`).

A destination that fails is warned about once (and once more when it is back), and the job
is tried again later, with a backoff of its own per destination (`RETRY_S`, doubling up to
`MAX_RETRY_S`); `/api/health` shows each destination's state. The jobs logged are those
that end while the server runs; what each destination has logged, and what waits for it, is
kept in the store (`store.tracked`), so that a restart logs no job twice and tries again
those that waited for a tracker that was down.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.api.job_record import record_of_job, record_of_robustness_jobs
from dexdash.trackers.destination import Destination

if TYPE_CHECKING:
    from dexdash.jobs.robustness import RobustnessRow
    from dexdash.jobs.store import Store
    from dexdash.trackers.tracker import TrackerSettings

__all__ = ["DestinationState", "JobTrackers"]

log = logging.getLogger("dexdash.trackers")

POLL_S = 1.0  # how often ended jobs are looked for
RETRY_S = 5.0  # the first wait before a failed destination is tried again
MAX_RETRY_S = 300.0
RECENT_JOBS = 200  # the newest jobs looked at on each poll
RECENT_GROUPS = 20  # the newest robustness runs looked at when a job ends
ROBUSTNESS = "robustness:"  # a robustness run's item, before its id (a job's is its id)


@dataclass(frozen=True)
class DestinationState:
    """How one destination is doing: jobs logged there, jobs waiting for it, and its last
    error while it fails (None once it works again)."""

    destination: str
    logged: int
    pending: int
    last_error: str | None


class _Destination:
    """One destination's queue: jobs to log, when each is tried next, its failure streak."""

    def __init__(self, destination: Destination) -> None:
        self.destination = destination
        self.due: dict[str, float] = {}  # job id -> when it is tried next
        self.wait_s = RETRY_S
        self.logged = 0
        self.last_error: str | None = None


class JobTrackers:
    """Logs every job that ends to each destination, from a thread of its own."""

    def __init__(
        self,
        store: Store,
        destinations: tuple[str, ...],
        settings: TrackerSettings,
        *,
        runs_dir: Path,
        poll_s: float = POLL_S,
    ) -> None:
        self.store = store
        self.settings = settings
        self.runs_dir = runs_dir
        self.poll_s = poll_s
        self._destinations = [_Destination(Destination.parse(d)) for d in destinations]
        self._seen: set[str] = set()
        self._since = time.time()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dexdash-trackers", daemon=True)

    def start(self) -> JobTrackers:
        """Start logging: first what waited for each destination when the server stopped."""
        for each in self._destinations:
            each.due.update(dict.fromkeys(self.store.tracked.pending(str(each.destination)), 0.0))
        self._thread.start()
        return self

    def use_store(self, store: Store) -> None:
        """Go on with `store`: a read-only server's store once it can write again (what
        each destination has logged is written there)."""
        self.store = store

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)
        if self._thread.is_alive():
            return  # still logging: it owns the queues
        try:  # what ended since the last poll waits in the store for the next start
            self._take_ended_jobs()
        except Exception:
            log.exception("dexdash: the trackers could not record the jobs that just ended")

    def states(self) -> list[DestinationState]:
        with self._lock:
            return [
                DestinationState(str(d.destination), d.logged, len(d.due), d.last_error)
                for d in self._destinations
            ]

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self._take_ended_jobs()
                for each in self._destinations:
                    self._log_due(each)
            except Exception:  # the store closing under us, a bug: said, and the loop goes on
                log.exception("dexdash: the trackers' loop failed; trying again")

    def _take_ended_jobs(self) -> None:
        ended = set()
        for job in self.store.list_jobs(limit=RECENT_JOBS):
            if job.finished and (job.finished_at or 0.0) >= self._since:
                ended.add(job.id)
        new = ended - self._seen
        if not new:
            return
        new |= {ROBUSTNESS + run.id for run in self._robustness_ended(new)}
        self._seen |= new
        for each in self._destinations:
            taken = self.store.tracked.take(str(each.destination), sorted(new))
            with self._lock:
                each.due.update(dict.fromkeys(taken, 0.0))

    def _robustness_ended(self, jobs: set[str]) -> list[RobustnessRow]:
        """The recent robustness runs that one of `jobs` ended and none of whose jobs runs."""
        return [
            run
            for run in self.store.robustness.list(limit=RECENT_GROUPS)
            if jobs & {m.job_id for m in run.members}
            and all(self.store.get_job(m.job_id).finished for m in run.members)
        ]

    def _log(self, item: str, destination: Destination) -> None:
        """Log one item (a job's id, or `robustness:` and a robustness run's id)."""
        from dexdash.trackers.publish import log_run

        if item.startswith(ROBUSTNESS):
            run = self.store.robustness.get(item.removeprefix(ROBUSTNESS))
            record = record_of_robustness_jobs(self.store, run, self.runs_dir).run
        else:
            record = record_of_job(self.store, self.store.get_job(item), self.runs_dir)
        log_run(record, [destination], self.settings)

    def _log_due(self, each: _Destination) -> None:
        now = time.time()
        for job_id in [j for j, at in each.due.items() if at <= now]:
            if self._stop.is_set():
                return
            try:
                self._log(job_id, each.destination)
            except Exception as exc:
                self._failed(each, job_id, exc)
                return  # the destination is down: its other jobs wait for the retry too
            self.store.tracked.logged(str(each.destination), job_id)
            with self._lock:
                del each.due[job_id]
                each.logged += 1
                if each.last_error is not None:
                    log.warning("dexdash: tracker %s works again", each.destination)
                each.last_error = None
                each.wait_s = RETRY_S

    def _failed(self, each: _Destination, job_id: str, exc: Exception) -> None:
        error = f"{type(exc).__name__}: {exc}"
        with self._lock:
            if each.last_error is None:  # said once per outage, not once per try
                log.warning(
                    "dexdash: tracker %s failed (job %s): %s; its jobs are retried",
                    each.destination,
                    job_id,
                    error,
                )
            each.last_error = error
            retry_at = time.time() + each.wait_s
            for waiting in each.due:
                each.due[waiting] = max(each.due[waiting], retry_at)
            each.wait_s = min(each.wait_s * 2, MAX_RETRY_S)
