"""The rules of a job's state, applied inside a store transaction (a connection in hand).

A job's status follows its episodes and prompts (`settle`): `queued` until its first
episode is claimed, then `running`, `awaiting_operator` while a ready / label / confirm
prompt is pending, and once no episode is queued or running `completed` (every episode
completed) or `failed` (some failed: the error names the first). `finish` ends a job at once
(cancelled or failed): its queued episodes are cancelled and its pending prompts withdrawn.
The lookups raise the store's not-found errors, which name what exists.
"""

from __future__ import annotations

import sqlite3

from dexdash.jobs.db import sql_list
from dexdash.jobs.errors import UnknownEpisodeError, UnknownJobError, UnknownPromptError
from dexdash.jobs.records import (
    BLOCKING_PROMPT_KINDS,
    EPISODE_STATUSES,
    EpisodeRow,
    JobRow,
    NewJob,
    PromptRow,
    episode_row,
    job_row,
    last_line,
    new_job_id,
    prompt_row,
)

__all__ = [
    "episode_counts",
    "finish",
    "get_episode",
    "get_job",
    "get_prompt",
    "insert_job",
    "settle",
    "withdraw",
]


def get_job(conn: sqlite3.Connection, job_id: object) -> JobRow:
    row = None
    if isinstance(job_id, str):
        row = conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
    if row is None:
        raise UnknownJobError(job_id)
    return job_row(row)


def insert_job(conn: sqlite3.Connection, job: NewJob, now: float) -> JobRow:
    """Insert a queued job and its queued episodes under a fresh id (drawn inside the
    transaction, so no other writer can take it meanwhile)."""
    job_id = new_job_id()
    while conn.execute("SELECT 1 FROM jobs WHERE id = ?", (job_id,)).fetchone():
        job_id = new_job_id()  # pragma: no cover (36 ** 9 ids)
    conn.execute(
        "INSERT INTO jobs (id, spec, status, priority, real, n_episodes, workers, created_at) "
        "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
        (job_id, job.spec_json, job.priority, int(job.real), job.n_episodes, job.workers, now),
    )
    conn.executemany(
        "INSERT INTO episodes (job_id, episode_index, seed, status) VALUES (?, ?, ?, 'queued')",
        [(job_id, i, seed) for i, seed in enumerate(job.seeds)],
    )
    return get_job(conn, job_id)


def get_episode(conn: sqlite3.Connection, job_id: object, index: object) -> EpisodeRow:
    job = get_job(conn, job_id)
    row = None
    if isinstance(index, int) and not isinstance(index, bool):
        row = conn.execute(
            "SELECT * FROM episodes WHERE job_id = ? AND episode_index = ?",
            (job.id, index),
        ).fetchone()
    if row is None:
        raise UnknownEpisodeError(job.id, index, job.n_episodes)
    return episode_row(row)


def get_prompt(conn: sqlite3.Connection, prompt_id: object) -> PromptRow:
    row = None
    if isinstance(prompt_id, int) and not isinstance(prompt_id, bool):
        row = conn.execute("SELECT * FROM prompts WHERE id = ?", (prompt_id,)).fetchone()
    if row is None:
        raise UnknownPromptError(prompt_id)
    return prompt_row(row)


def episode_counts(conn: sqlite3.Connection, job_id: str) -> dict[str, int]:
    rows = conn.execute(
        "SELECT status, COUNT(*) FROM episodes WHERE job_id = ? GROUP BY status", (job_id,)
    )
    found = dict.fromkeys(EPISODE_STATUSES, 0)
    found.update({status: n for status, n in rows})
    return found


def withdraw(
    conn: sqlite3.Connection, job_id: str, now: float, episode_index: int | None = None
) -> None:
    """Withdraw the job's pending prompts (only those of `episode_index` when given)."""
    sql = (
        "UPDATE prompts SET withdrawn_at = ? WHERE job_id = ? "
        "AND answered_at IS NULL AND withdrawn_at IS NULL"
    )
    params: tuple[object, ...] = (now, job_id)
    if episode_index is not None:
        sql += " AND episode_index = ?"
        params += (episode_index,)
    conn.execute(sql, params)


def finish(
    conn: sqlite3.Connection, job_id: str, status: str, error: str | None, now: float
) -> None:
    """End the job with `status` (and `error`): queued episodes are cancelled, pending
    prompts withdrawn."""
    conn.execute(
        "UPDATE episodes SET status = 'cancelled', finished_at = ? "
        "WHERE job_id = ? AND status = 'queued'",
        (now, job_id),
    )
    conn.execute(
        "UPDATE jobs SET status = ?, error = ?, finished_at = ? WHERE id = ?",
        (status, error, now, job_id),
    )
    withdraw(conn, job_id, now)


def settle(conn: sqlite3.Connection, job_id: str, now: float) -> None:
    """Bring an unfinished job's status in line with its episodes and prompts."""
    job = get_job(conn, job_id)
    if job.finished:
        return
    tally = episode_counts(conn, job_id)
    if tally["queued"] + tally["running"] == 0:
        if tally["failed"]:
            first = conn.execute(
                "SELECT episode_index, error FROM episodes WHERE job_id = ? "
                "AND status = 'failed' ORDER BY episode_index LIMIT 1",
                (job_id,),
            ).fetchone()
            error = (
                f"{tally['failed']} of {job.n_episodes} episodes failed; episode "
                f"{first['episode_index']}: {last_line(first['error'])}"
            )
            finish(conn, job_id, "failed", error, now)
        else:
            finish(conn, job_id, "completed", None, now)
        return
    blocked = conn.execute(
        "SELECT 1 FROM prompts WHERE job_id = ? AND answered_at IS NULL "
        f"AND withdrawn_at IS NULL AND kind IN {sql_list(BLOCKING_PROMPT_KINDS)} LIMIT 1",
        (job_id,),
    ).fetchone()
    status = "queued" if job.started_at is None else "running"
    if blocked:
        status = "awaiting_operator"
    if status != job.status:
        conn.execute("UPDATE jobs SET status = ? WHERE id = ?", (status, job_id))
