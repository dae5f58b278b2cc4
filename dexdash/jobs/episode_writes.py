"""What the store records of an episode's life: claimed by a worker, completed, failed,
put back in the queue, and labelled by an operator.

Each method is one transaction that also applies the job's rules (`dexdash.jobs.rules`:
the prompts withdrawn, the job's status settled) and its early-stopping rule
(`dexdash.jobs.early_stop`). `dexdash.jobs.store.Store` is these writes with the reads and
the jobs' own writes.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Mapping
from typing import Any

from dexdash.jobs import rules
from dexdash.jobs.db import Database
from dexdash.jobs.early_stop import check_early_stop
from dexdash.jobs.errors import StateError
from dexdash.jobs.labels import LabelChange, LabelDetails
from dexdash.jobs.records import (
    JOB_FINAL,
    LABEL_SOURCES,
    EpisodeRow,
    artifacts_text,
    check_choice,
    check_flag,
    check_int,
    check_text,
    json_object_text,
)
from dexdash.jobs.scheduling import claim_next

__all__ = ["EpisodeWrites"]


def _ended(conn: sqlite3.Connection, job_id: str, index: int, now: float) -> EpisodeRow:
    """After an episode's attempt ended (completed or failed): its prompts withdrawn, the
    job's early-stopping rule applied and its status settled; the episode as it is now."""
    rules.withdraw(conn, job_id, now, index)
    check_early_stop(conn, job_id, now)
    rules.settle(conn, job_id, now)
    return rules.get_episode(conn, job_id, index)


class EpisodeWrites(Database):
    """The writes of an episode's life on the database (`Store` adds the rest)."""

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
        details: LabelDetails | None = None,
    ) -> EpisodeRow:
        """Record a finished episode claimed by `worker`: its `stats` (see `stats_to_json`),
        `success` as judged by `label_source` ("auto": the env; "operator": the operator's
        label, by `labelled_by`, default the worker, at `labelled_at`, default now, with its
        `details`) and its artifact paths. The verdict opens the label history. The job
        finishes when this was its last episode."""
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
            change = LabelChange(success, label_source, by, at, details or LabelDetails())
            history.append(change.to_json())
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
            return _ended(conn, job_id, index, now)

    def fail_episode(
        self,
        job_id: str,
        index: int,
        *,
        error: str,
        retry: bool,
        max_attempts: int = 3,
        worker: str | None = None,
        stats: Mapping[str, Any] | None = None,
        artifacts: Mapping[str, str] | None = None,
    ) -> EpisodeRow:
        """Record that a running episode did not finish, with `error` (a traceback, or why
        the worker died). With `retry` and fewer than `max_attempts` attempts it is queued
        again (keeping the error); otherwise it is failed. An episode of a cancelled or failed
        job becomes cancelled. `worker`, when given, must be the one that claimed it.
        `stats` and `artifacts`, when given, are what the episode left all the same (a
        real-robot episode that ran but got no label: its files are kept, with no verdict).
        """
        error = check_text("error", error)
        retry = bool(check_flag("retry", retry))
        max_attempts = check_int("max_attempts", max_attempts, low=1)
        worker = None if worker is None else check_text("worker", worker)
        stats_json = None if stats is None else json_object_text("stats", stats)
        artifacts_json = None if artifacts is None else artifacts_text(artifacts)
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
                "stats = COALESCE(?, stats), artifacts = COALESCE(?, artifacts), "
                "worker = CASE WHEN ? = 'queued' THEN NULL ELSE worker END, "
                "started_at = CASE WHEN ? = 'queued' THEN NULL ELSE started_at END, "
                "finished_at = CASE WHEN ? = 'queued' THEN NULL ELSE ? END "
                "WHERE job_id = ? AND episode_index = ?",
                (status, error, stats_json, artifacts_json, status, status, status, now,
                 job_id, index),
            )  # fmt: skip
            return _ended(conn, job_id, index, now)

    def keep_unlabelled(
        self,
        job_id: str,
        index: int,
        worker: str,
        stats: Mapping[str, Any],
        artifacts: Mapping[str, str],
    ) -> EpisodeRow:
        """Record a running real-robot episode of `worker` that ran to its end but got no
        label, its job having ended while the operator was asked: cancelled with its `stats`
        and `artifacts` (the trajectory is kept) and no verdict, so that it counts in no
        rate. `set_label` labels completed episodes only, so it stays unlabelled here; its
        HDF5 file can be labelled where it is read."""
        error = (
            f"cancelled: job {job_id} ended while episode {index} awaited its label; its "
            "trajectory is kept, unlabelled"
        )
        return self.fail_episode(
            job_id, index, error=error, retry=False, worker=worker, stats=stats, artifacts=artifacts
        )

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
        self,
        job_id: str,
        index: int,
        success: bool,
        *,
        by: str,
        source: str = "operator",
        details: LabelDetails | None = None,
    ) -> EpisodeRow:
        """Label (or relabel) a completed episode's success, with the label's `details`; the
        change is appended to its label history with `by` and the time, and `success` keeps
        the episode's own verdict."""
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
            change = LabelChange(success, source, by, now, details or LabelDetails())
            history = [c.to_json() for c in (*episode.label_history, change)]
            conn.execute(
                "UPDATE episodes SET label = ?, label_source = ?, label_history = ? "
                "WHERE job_id = ? AND episode_index = ?",
                (success, source, json.dumps(history), job_id, index),
            )
            # A correction can decide a running job's rule (never undo a decision made).
            check_early_stop(conn, job_id, now)
            rules.settle(conn, job_id, now)
            return rules.get_episode(conn, job_id, index)
