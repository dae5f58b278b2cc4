"""Which episode a worker runs next: the store's scheduler, one claim at a time.

There is no scheduler process: each worker claims its next episode from the store, and the
claim (one write transaction) is the schedule. Among unfinished jobs with queued episodes:
higher priority first; then the job with the fewest running episodes; then the one served
least recently (round-robin, so a small job is not starved by a large one); then the
oldest. Its lowest-index queued episode is taken. A job at its `workers` cap is skipped.
Real-robot jobs share one robot: the real job that has started holds it until it finishes,
and runs one episode at a time, in index order.
"""

from __future__ import annotations

import sqlite3

from dexdash.jobs.db import sql_list
from dexdash.jobs.records import JOB_ACTIVE, EpisodeRow
from dexdash.jobs.rules import get_episode, get_job, settle

__all__ = ["claim_next"]


def claim_next(
    conn: sqlite3.Connection, worker: str, job_id: str | None, now: float
) -> EpisodeRow | None:
    """Inside a write transaction: mark the next episode (of `job_id` only, when given)
    running on `worker` with one more attempt, and return it; None when nothing is
    runnable."""
    if job_id is not None:
        get_job(conn, job_id)
    holder = conn.execute(
        f"SELECT id FROM jobs WHERE real = 1 AND status IN {sql_list(JOB_ACTIVE)} "
        "AND started_at IS NOT NULL ORDER BY started_at, seq LIMIT 1"
    ).fetchone()
    candidates = conn.execute(
        "SELECT j.id, j.real, j.workers, (SELECT COUNT(*) FROM episodes e "
        "WHERE e.job_id = j.id AND e.status = 'running') AS n_running "
        f"FROM jobs j WHERE j.status IN {sql_list(JOB_ACTIVE)} AND EXISTS (SELECT 1 FROM "
        "episodes e WHERE e.job_id = j.id AND e.status = 'queued') "
        "AND (? IS NULL OR j.id = ?) "
        "ORDER BY j.priority DESC, n_running, j.last_served, j.seq",
        (job_id, job_id),
    ).fetchall()
    for job in candidates:
        if job["real"]:
            if job["n_running"] or (holder is not None and holder["id"] != job["id"]):
                continue
        elif job["workers"] is not None and job["n_running"] >= job["workers"]:
            continue
        break
    else:
        return None
    index = conn.execute(
        "SELECT MIN(episode_index) FROM episodes WHERE job_id = ? AND status = 'queued'",
        (job["id"],),
    ).fetchone()[0]
    conn.execute(
        "UPDATE episodes SET status = 'running', worker = ?, attempts = attempts + 1, "
        "started_at = ?, finished_at = NULL WHERE job_id = ? AND episode_index = ?",
        (worker, now, job["id"], index),
    )
    conn.execute(
        "UPDATE jobs SET last_served = (SELECT MAX(last_served) + 1 FROM jobs), "
        "started_at = COALESCE(started_at, ?) WHERE id = ?",
        (now, job["id"]),
    )
    settle(conn, job["id"], now)
    return get_episode(conn, job["id"], index)
