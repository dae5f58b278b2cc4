"""The durable job store: jobs, their episodes and operator prompts in one SQLite file.

`Store(path)` is the database (`dexdash.jobs.db`: WAL, one connection per thread, every
write one transaction) with its rules: jobs and episodes here, the operator's prompts in
`store.prompts` (`dexdash.jobs.prompts`), the job-status rule in `dexdash.jobs.rules`, the
scheduler in `dexdash.jobs.scheduling`, and the change feed the server's event stream reads
in `store.changes()` (`dexdash.jobs.feed`). Nothing outside this package runs SQL on it.

Times are seconds since the Unix epoch (UTC), as floats. Rows come back as frozen
dataclasses (`JobRow`, `EpisodeRow`, `PromptRow`), snapshots of the moment they were read;
they, the errors and the input checks live in `dexdash.jobs.records` and
`dexdash.jobs.errors` (the public names are re-exported by `dexdash.jobs`). `cancel_job` and
`set_job_status(..., "failed")` finish a job at once: queued episodes are cancelled and
`is_cancelled` tells the workers of running ones to stop.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from dexdash.jobs import rules
from dexdash.jobs.duels import Duels
from dexdash.jobs.early_stop import job_early_stop
from dexdash.jobs.episode_writes import EpisodeWrites
from dexdash.jobs.errors import StateError, UnknownJobError
from dexdash.jobs.prompts import Prompts
from dexdash.jobs.records import (
    EPISODE_STATUSES,
    JOB_FINAL,
    JOB_STATUSES,
    JOB_TRANSITIONS,
    VERDICT_SQL,
    EpisodeRow,
    JobProgress,
    JobRow,
    NewJob,
    check_choice,
    check_int,
    check_text,
    episode_row,
    job_row,
    verdicts_of,
)
from dexdash.jobs.robustness import RobustnessRuns
from dexdash.jobs.rules import insert_job
from dexdash.jobs.sweeps import Sweeps
from dexdash.jobs.tracked import TrackedItems
from dexdash.stats.pairing import Run
from dexdash.stats.rates import Rate

if TYPE_CHECKING:
    from dexdash.jobs.feed import ChangeFeed

__all__ = ["Store"]


class Store(EpisodeWrites):
    """Jobs, episodes and prompts in the SQLite file at `path` (created if missing); the
    writes of an episode's life (claim, complete, fail, requeue, label) are
    `dexdash.jobs.episode_writes.EpisodeWrites`'.

    Safe to share between the threads of a process and to open from several processes at
    once (see `dexdash.jobs.db.Database`).
    """

    # Its tables beyond jobs and episodes, each bound to the store on first use.
    prompts = functools.cached_property(Prompts)  # the operator's prompts
    duels = functools.cached_property(Duels)  # blind A/B duels of two agents
    robustness = functools.cached_property(RobustnessRuns)  # a control and factor levels
    tracked = functools.cached_property(TrackedItems)  # what the trackers logged, what waits
    sweeps = functools.cached_property(Sweeps)  # one spec over several agents

    def changes(self) -> ChangeFeed:
        """A feed of what changes from now on (read-only, on its own connection)."""
        from dexdash.jobs.feed import ChangeFeed

        return ChangeFeed(self.path)

    # -- jobs

    def create_job(self, job: NewJob) -> JobRow:
        """Store a queued job, checked by `new_job` (which says what its fields mean), and
        its queued episodes in one transaction."""
        with self.write() as conn:
            return insert_job(conn, job, time.time())

    def get_job(self, job_id: str) -> JobRow:
        with self.read() as conn:
            return rules.get_job(conn, job_id)

    def list_jobs(
        self, status: str | None = None, *, limit: int = 50, offset: int = 0
    ) -> list[JobRow]:
        """Jobs, newest first, optionally only those with `status`."""
        where, params = self._status_filter(status)
        limit = check_int("limit", limit, low=1)
        offset = check_int("offset", offset, low=0)
        with self.read() as conn:
            rows = conn.execute(
                f"SELECT * FROM jobs{where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                (*params, limit, offset),
            )
            return [job_row(r) for r in rows]

    def jobs_on_task(self, task: str, *, limit: int = 2000) -> list[JobRow]:
        """The newest `limit` jobs that ran task `task`, oldest first."""
        task = check_text("task", task)
        limit = check_int("limit", limit, low=1)
        with self.read() as conn:
            rows = conn.execute(
                "SELECT * FROM jobs WHERE json_extract(spec, '$.env_args.env_name') = ? "
                "ORDER BY seq DESC LIMIT ?",
                (task, limit),
            ).fetchall()
        return [job_row(r) for r in reversed(rows)]

    def tasks(self) -> list[str]:
        """The tasks that jobs ran, most used first."""
        with self.read() as conn:
            rows = conn.execute(
                "SELECT json_extract(spec, '$.env_args.env_name') AS task, COUNT(*) AS n "
                "FROM jobs WHERE task IS NOT NULL GROUP BY task ORDER BY n DESC, task"
            )
            return [r["task"] for r in rows]

    def count_jobs(self, status: str | None = None) -> int:
        where, params = self._status_filter(status)
        with self.read() as conn:
            return conn.execute(f"SELECT COUNT(*) FROM jobs{where}", params).fetchone()[0]

    @staticmethod
    def _status_filter(status: str | None) -> tuple[str, tuple[str, ...]]:
        if status is None:
            return "", ()
        return " WHERE status = ?", (check_choice("job status", status, JOB_STATUSES),)

    def set_job_status(self, job_id: str, status: str, *, error: str | None = None) -> JobRow:
        """Move the job to `status` if its current status allows it (see `JOB_TRANSITIONS`:
        completed, failed and cancelled are final). `failed` needs an `error` saying why;
        `cancelled` may carry one. A final status cancels the queued episodes, withdraws
        pending prompts and makes `is_cancelled` true for the running ones. `completed` is
        accepted only once no episode is queued or running (it then happens by itself).
        `running` and `awaiting_operator` also follow claims and prompts automatically, so an
        explicit one lasts until the next such change."""
        status = check_choice("job status", status, JOB_STATUSES)
        if status == "failed":
            error = check_text("error", error)
        elif status == "cancelled":
            error = None if error is None else check_text("error", error)
        elif error is not None:
            raise ValueError(
                f"error is recorded only with status failed or cancelled; got error={error!r} "
                f"with status {status!r}"
            )
        now = time.time()
        with self.write() as conn:
            job = rules.get_job(conn, job_id)
            if status == job.status and not job.finished:
                return job
            allowed = JOB_TRANSITIONS[job.status]
            if status not in allowed:
                can = f"it can go to {', '.join(allowed)}" if allowed else "that is final"
                raise StateError(f"job {job.id!r} is {job.status} ({can}); got {status!r}")
            if status == "completed":
                counts = rules.episode_counts(conn, job.id)
                if counts["queued"] or counts["running"]:
                    raise StateError(
                        f"job {job.id!r} still has {counts['queued']} queued and "
                        f"{counts['running']} running episodes; it completes by itself when "
                        "the last one finishes"
                    )
            if status in JOB_FINAL:
                rules.finish(conn, job.id, status, error, now)
            else:
                conn.execute(
                    "UPDATE jobs SET status = ?, started_at = COALESCE(started_at, ?) WHERE id = ?",
                    (status, now, job.id),
                )
            return rules.get_job(conn, job.id)

    def cancel_job(self, job_id: str) -> JobRow:
        """Cancel the job now: queued episodes are cancelled, pending prompts withdrawn, and
        `is_cancelled` turns true so running episodes stop (what they still report is kept).
        Cancelling a cancelled job changes nothing; a completed or failed one is a StateError."""
        now = time.time()
        with self.write() as conn:
            job = rules.get_job(conn, job_id)
            if job.status == "cancelled":
                return job
            if job.finished:
                raise StateError(f"job {job.id!r} is already {job.status}; nothing to cancel")
            rules.finish(conn, job.id, "cancelled", None, now)
            return rules.get_job(conn, job.id)

    def early_stop(self, job_id: str) -> dict[str, Any] | None:
        """The job's early-stopping rule on its episodes now, with its recorded decision
        (`dexdash.jobs.early_stop.job_early_stop`); None for a job without one."""
        with self.read() as conn:
            return job_early_stop(conn, rules.get_job(conn, job_id))

    def is_cancelled(self, job_id: str) -> bool:
        """Whether running episodes of the job should stop: it was cancelled or has failed
        (any final status)."""
        return self.get_job(job_id).finished

    def refresh_job_status(self, job_id: str) -> JobRow:
        """Recompute an unfinished job's status from its episodes and prompts (every change
        in this store already does this; useful after a crash or for a repair)."""
        with self.write() as conn:
            rules.settle(conn, rules.get_job(conn, job_id).id, time.time())
            return rules.get_job(conn, job_id)

    # -- episodes

    def episodes(self, job_id: str, *, status: str | None = None) -> list[EpisodeRow]:
        """The job's episodes in index order, optionally only those with `status`."""
        sql = "SELECT * FROM episodes WHERE job_id = ?"
        params: tuple[str, ...] = (job_id,)
        if status is not None:
            sql += " AND status = ?"
            params += (check_choice("episode status", status, EPISODE_STATUSES),)
        with self.read() as conn:
            rules.get_job(conn, job_id)
            return [episode_row(r) for r in conn.execute(sql + " ORDER BY episode_index", params)]

    def verdicts(self, job_id: str) -> dict[int, tuple[int, bool]]:
        """Index -> (seed, verdict) of the job's completed episodes with a verdict."""
        return verdicts_of(self.episodes(job_id, status="completed"))

    def run(self, job: JobRow, *, completed: Rate | None = None) -> Run:
        """The job as the statistics see it (`dexdash.stats.Run`): its task, base seed and
        verdicts, and `completed` (its rate over every completed episode) when given."""
        return Run(
            id=job.id,
            task=job.plan.task,
            seed=job.plan.seed,
            verdicts=self.verdicts(job.id),
            completed=completed,
        )

    def get_episode(self, job_id: str, index: int) -> EpisodeRow:
        with self.read() as conn:
            return rules.get_episode(conn, job_id, index)

    def job_progress(self, job_id: str) -> JobProgress:
        progress = self.jobs_progress([job_id]).get(job_id)
        if progress is None:
            raise UnknownJobError(job_id)
        return progress

    def jobs_progress(self, job_ids: Sequence[str]) -> dict[str, JobProgress]:
        """The progress of many jobs in one read (a page of the job list); unknown ids are
        left out."""
        ids = list(dict.fromkeys(str(i) for i in job_ids))
        sizes: dict[str, int] = {}
        counts: dict[str, dict[str, int]] = {}
        successes: dict[str, int] = {}
        with self.read() as conn:
            for start in range(0, len(ids), 500):  # SQLite's bound-parameter limit
                chunk = ids[start : start + 500]
                marks = ", ".join("?" for _ in chunk)
                for job_id, n in conn.execute(
                    f"SELECT id, n_episodes FROM jobs WHERE id IN ({marks})", chunk
                ):
                    sizes[job_id] = n
                    counts[job_id] = dict.fromkeys(EPISODE_STATUSES, 0)
                    successes[job_id] = 0
                rows = conn.execute(
                    "SELECT job_id, status, COUNT(*), SUM(status = 'completed' AND "
                    f"{VERDICT_SQL} = 1) FROM episodes WHERE job_id IN ({marks}) "
                    "GROUP BY job_id, status",
                    chunk,
                )
                for job_id, status, n, won in rows:
                    counts[job_id][status] = n
                    successes[job_id] += won or 0
        return {
            job_id: JobProgress(n_episodes=n, successes=successes[job_id], **counts[job_id])
            for job_id, n in sizes.items()
        }
