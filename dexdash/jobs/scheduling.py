"""Which episode a worker runs next: the store's scheduler, one claim at a time.

There is no scheduler process: each worker claims its next episode from the store, and the
claim (one write transaction) is the schedule. Among unfinished jobs with queued episodes:
higher priority first; then the job with the fewest running episodes; then the one served
least recently (round-robin, so a small job is not starved by a large one); then the
oldest. Its lowest-index queued episode is taken. A job at its `workers` cap is skipped.
Real-robot jobs share one robot: the real job that has started holds it until it finishes,
and runs one episode at a time, in index order. A duel at a robot holds it as one job: its
two jobs' episodes run one at a time, in the order `dexdash.jobs.duels.duel_turn` says.
"""

from __future__ import annotations

import sqlite3

from dexdash.jobs.db import sql_list
from dexdash.jobs.duels import duel_of_job, duel_turn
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
    holders = None if holder is None else _robot_holders(conn, holder["id"])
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
        index = None
        if job["real"]:
            if holders is not None and job["id"] not in holders:
                continue
            duel = duel_of_job(conn, job["id"])
            if duel is not None:
                turn = duel_turn(conn, duel)
                if turn is None or turn[0] != job["id"]:
                    continue
                index = turn[1]
            elif job["n_running"]:
                continue
        elif job["workers"] is not None and job["n_running"] >= job["workers"]:
            continue
        break
    else:
        return None
    if index is None:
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


def _robot_holders(conn: sqlite3.Connection, job_id: str) -> frozenset[str]:
    """The jobs that hold the robot with real job `job_id`: its duel's two, or it alone."""
    duel = duel_of_job(conn, job_id)
    return frozenset((job_id,) if duel is None else duel.job_ids)
