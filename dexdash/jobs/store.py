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
import json
import sqlite3
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from dexdash.jobs import rules
from dexdash.jobs.db import Database
from dexdash.jobs.early_stop import check_early_stop, job_early_stop
from dexdash.jobs.errors import StateError, UnknownJobError
from dexdash.jobs.prompts import Prompts
from dexdash.jobs.records import (
    EPISODE_STATUSES,
    JOB_FINAL,
    JOB_STATUSES,
    JOB_TRANSITIONS,
    LABEL_SOURCES,
    VERDICT_SQL,
    EpisodeRow,
    JobProgress,
    JobRow,
    artifacts_text,
    check_choice,
    check_flag,
    check_int,
    check_text,
    episode_row,
    job_row,
    json_object_text,
    new_job,
    verdicts_of,
)
from dexdash.jobs.rules import insert_job
from dexdash.jobs.scheduling import claim_next
from dexdash.jobs.sweeps import Sweeps
from dexdash.stats.pairing import Run
from dexdash.stats.rates import Rate

if TYPE_CHECKING:
    from dexdash.jobs.feed import ChangeFeed

__all__ = ["Store"]


class Store(Database):
    """Jobs, episodes and prompts in the SQLite file at `path` (created if missing).

    Safe to share between the threads of a process and to open from several processes at
    once (see `dexdash.jobs.db.Database`).
    """

    @functools.cached_property
    def prompts(self) -> Prompts:
        """The operator's prompts (`dexdash.jobs.prompts`)."""
        return Prompts(self)

    @functools.cached_property
    def sweeps(self) -> Sweeps:
        """Sweeps of several agents (`dexdash.jobs.sweeps`)."""
        return Sweeps(self)

    def changes(self) -> ChangeFeed:
        """A feed of what changes from now on (read-only, on its own connection)."""
        from dexdash.jobs.feed import ChangeFeed

        return ChangeFeed(self.path)

    # -- jobs

    def create_job(
        self,
        spec: Mapping[str, Any],
        *,
        n_episodes: int,
        seeds: Sequence[int],
        priority: int = 0,
        real: bool = False,
        workers: int | None = None,
    ) -> JobRow:
        """Store a queued job and its `n_episodes` queued episodes (episode i runs with
        `seeds[i]`) in one transaction. Higher `priority` runs first. A `real` job holds the
        robot: its episodes run one at a time, in order. `workers` caps how many episodes of
        the job run at once (None: as many as the pool has; a real job runs one)."""
        job = new_job(
            spec, n_episodes=n_episodes, seeds=seeds, priority=priority, real=real, workers=workers
        )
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

    def claim_next_episode(self, worker: str, *, job_id: str | None = None) -> EpisodeRow | None:
        """Atomically take the next episode to run for `worker` (None when nothing is
        runnable); it comes back `running` with `attempts` + 1. Which one is
        `dexdash.jobs.scheduling`'s rule (priority, then round-robin between jobs, a job's
        `workers` cap, one real-robot job at a time)."""
        worker = check_text("worker", worker)
        with self.write() as conn:
            return claim_next(conn, worker, job_id, time.time())

    def _running(
        self, conn: sqlite3.Connection, job_id: str, index: int, worker: str | None, what: str
    ) -> EpisodeRow:
        episode = rules.get_episode(conn, job_id, index)
        if episode.status != "running":
            raise StateError(
                f"episode {index} of job {job_id!r} is {episode.status}; only a running "
                f"episode can be {what}"
            )
        if worker is not None and episode.worker != worker:
            raise StateError(
                f"episode {index} of job {job_id!r} is running on worker {episode.worker!r}, "
                f"not {worker!r} (a stale claim: it was re-queued and claimed again)"
            )
        return episode

    def complete_episode(
        self,
        job_id: str,
        index: int,
        *,
        worker: str,
        stats: Mapping[str, Any],
        success: bool | None,
        label_source: str,
        artifacts: Mapping[str, str] | None = None,
        labelled_by: str | None = None,
        labelled_at: float | None = None,
    ) -> EpisodeRow:
        """Record a finished episode claimed by `worker`: its `stats` (see `stats_to_json`),
        `success` as judged by `label_source` ("auto": the env; "operator": the operator's
        label, by `labelled_by`, default the worker, at `labelled_at`, default now) and its
        artifact paths. The verdict opens the label history. The job finishes when this was
        its last episode."""
        worker = check_text("worker", worker)
        stats_json = json_object_text("stats", stats)
        success = check_flag("success", success, optional=True)
        label_source = check_choice("label source", label_source, LABEL_SOURCES)
        if label_source == "operator" and success is None:
            raise ValueError("success must be True or False when the operator labelled it")
        artifacts_json = artifacts_text(artifacts)
        by = worker if labelled_by is None else check_text("labelled_by", labelled_by)
        now = time.time()
        at = now if labelled_at is None else float(labelled_at)
        history = []
        if success is not None:
            history.append({"label": success, "source": label_source, "by": by, "at": at})
        with self.write() as conn:
            self._running(conn, job_id, index, worker, "completed")
            conn.execute(
                "UPDATE episodes SET status = 'completed', stats = ?, success = ?, label = ?, "
                "label_source = ?, label_history = ?, artifacts = ?, error = NULL, "
                "finished_at = ? WHERE job_id = ? AND episode_index = ?",
                (
                    stats_json,
                    success,
                    success if label_source == "operator" else None,
                    None if success is None else label_source,
                    json.dumps(history),
                    artifacts_json,
                    now,
                    job_id,
                    index,
                ),
            )
            rules.withdraw(conn, job_id, now, index)
            check_early_stop(conn, job_id, now)
            rules.settle(conn, job_id, now)
            return rules.get_episode(conn, job_id, index)

    def fail_episode(
        self,
        job_id: str,
        index: int,
        *,
        error: str,
        retry: bool,
        max_attempts: int = 3,
        worker: str | None = None,
    ) -> EpisodeRow:
        """Record that a running episode did not finish, with `error` (a traceback, or why
        the worker died). With `retry` and fewer than `max_attempts` attempts it is queued
        again (keeping the error); otherwise it is failed. An episode of a cancelled or failed
        job becomes cancelled. `worker`, when given, must be the one that claimed it."""
        error = check_text("error", error)
        retry = bool(check_flag("retry", retry))
        max_attempts = check_int("max_attempts", max_attempts, low=1)
        worker = None if worker is None else check_text("worker", worker)
        now = time.time()
        with self.write() as conn:
            episode = self._running(conn, job_id, index, worker, "failed")
            if rules.get_job(conn, job_id).finished:
                status = "cancelled"
            elif retry and episode.attempts < max_attempts:
                status = "queued"
            else:
                status = "failed"
            conn.execute(
                "UPDATE episodes SET status = ?, error = ?, "
                "worker = CASE WHEN ? = 'queued' THEN NULL ELSE worker END, "
                "started_at = CASE WHEN ? = 'queued' THEN NULL ELSE started_at END, "
                "finished_at = CASE WHEN ? = 'queued' THEN NULL ELSE ? END "
                "WHERE job_id = ? AND episode_index = ?",
                (status, error, status, status, status, now, job_id, index),
            )
            rules.withdraw(conn, job_id, now, index)
            check_early_stop(conn, job_id, now)
            rules.settle(conn, job_id, now)
            return rules.get_episode(conn, job_id, index)

    def requeue_episode(self, job_id: str, index: int, *, worker: str, reason: str) -> EpisodeRow:
        """Put a running episode of `worker` back in the queue because of `reason` (the disk
        was full): the attempt does not count against its `max_attempts`, and `reason` is
        its error until it runs again. An episode of a finished job is cancelled instead."""
        worker = check_text("worker", worker)
        reason = check_text("reason", reason)
        now = time.time()
        with self.write() as conn:
            self._running(conn, job_id, index, worker, "queued again")
            final = rules.get_job(conn, job_id).finished
            conn.execute(
                "UPDATE episodes SET status = ?, error = ?, worker = NULL, "
                "attempts = CASE WHEN ? THEN attempts ELSE MAX(attempts - 1, 0) END, "
                "started_at = CASE WHEN ? THEN started_at END, finished_at = ? "
                "WHERE job_id = ? AND episode_index = ?",
                ("cancelled" if final else "queued", reason, final, final,
                 now if final else None, job_id, index),
            )  # fmt: skip
            rules.withdraw(conn, job_id, now, index)
            rules.settle(conn, job_id, now)
            return rules.get_episode(conn, job_id, index)

    def requeue_running(self, worker: str | None = None) -> list[EpisodeRow]:
        """Put every running episode (only `worker`'s when given) back in the queue, after a
        crash or restart; completed episodes are untouched. Episodes of finished jobs become
        cancelled instead. The attempt that was cut short still counts in `attempts`.
        Returns the episodes changed."""
        worker = None if worker is None else check_text("worker", worker)
        now = time.time()
        with self.write() as conn:
            rows = conn.execute(
                "SELECT e.job_id, e.episode_index, e.worker, j.status AS job_status "
                "FROM episodes e JOIN jobs j ON j.id = e.job_id "
                "WHERE e.status = 'running' AND (? IS NULL OR e.worker = ?) "
                "ORDER BY j.seq, e.episode_index",
                (worker, worker),
            ).fetchall()
            for r in rows:
                final = r["job_status"] in JOB_FINAL
                conn.execute(
                    "UPDATE episodes SET status = ?, error = ?, worker = NULL, "
                    "started_at = CASE WHEN ? THEN started_at END, finished_at = ? "
                    "WHERE job_id = ? AND episode_index = ?",
                    (
                        "cancelled" if final else "queued",
                        f"interrupted: worker {r['worker']!r} stopped before the episode ended",
                        final,
                        now if final else None,
                        r["job_id"],
                        r["episode_index"],
                    ),
                )
                rules.withdraw(conn, r["job_id"], now, r["episode_index"])
            for job_id in dict.fromkeys(r["job_id"] for r in rows):
                rules.settle(conn, job_id, now)
            return [rules.get_episode(conn, r["job_id"], r["episode_index"]) for r in rows]

    def set_label(
        self, job_id: str, index: int, success: bool, *, by: str, source: str = "operator"
    ) -> EpisodeRow:
        """Label (or relabel) a completed episode's success; the change is appended to its
        label history with `by` and the time, and `success` keeps the episode's own verdict."""
        success = bool(check_flag("success", success))
        by = check_text("by", by)
        source = check_choice("label source", source, LABEL_SOURCES)
        now = time.time()
        with self.write() as conn:
            episode = rules.get_episode(conn, job_id, index)
            if episode.status != "completed":
                raise StateError(
                    f"episode {index} of job {job_id!r} is {episode.status}; only completed "
                    "episodes can be labelled"
                )
            history = [asdict(c) for c in episode.label_history]
            history.append({"label": success, "source": source, "by": by, "at": now})
            conn.execute(
                "UPDATE episodes SET label = ?, label_source = ?, label_history = ? "
                "WHERE job_id = ? AND episode_index = ?",
                (success, source, json.dumps(history), job_id, index),
            )
            # A correction can decide a running job's rule (never undo a decision made).
            check_early_stop(conn, job_id, now)
            rules.settle(conn, job_id, now)
            return rules.get_episode(conn, job_id, index)
