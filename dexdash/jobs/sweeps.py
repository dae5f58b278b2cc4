"""Sweeps in the store: several agents' jobs made in one transaction, kept together
(`store.sweeps`).

A sweep is its jobs (one per agent, the same spec and seeds) in the order of training
epochs, each with the agent as the user named it and its epoch when the checkpoint says
it. What the jobs did is read from them (`dexdash.api.routes.sweeps`); the sweep holds no
state of its own beyond that list, so cancelling or retrying its jobs needs nothing here.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from dexdash.jobs.errors import UnknownSweepError
from dexdash.jobs.records import JOB_ACTIVE, NewJob, check_int, new_job_id
from dexdash.jobs.rules import insert_job

if TYPE_CHECKING:
    import sqlite3

    from dexdash.jobs.db import Database

__all__ = ["SweepMember", "SweepRow", "Sweeps", "group_status"]


def group_status(statuses: Sequence[str]) -> str:
    """The status of a group of jobs (a sweep, a duel) from its jobs': queued until one
    starts, running while any is active, then failed or cancelled if any was, else
    completed."""
    if all(s == "queued" for s in statuses):
        return "queued"
    if any(s in JOB_ACTIVE for s in statuses):
        return "running"
    for final in ("failed", "cancelled"):
        if final in statuses:
            return final
    return "completed"


@dataclass(frozen=True)
class SweepMember:
    """One agent of a sweep: its job, its name as given, its training epoch (if known)."""

    job_id: str
    agent: str
    epoch: int | None


@dataclass(frozen=True)
class SweepRow:
    id: str
    created_at: float
    members: tuple[SweepMember, ...]


def _row(row: sqlite3.Row) -> SweepRow:
    members = tuple(SweepMember(**m) for m in json.loads(row["points"]))
    return SweepRow(id=row["id"], created_at=row["created_at"], members=members)


def _has_sweeps(conn: sqlite3.Connection) -> bool:
    """False for a store of schema version 1 opened read-only (it is not migrated)."""
    found = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'sweeps'")
    return found.fetchone() is not None


class Sweeps:
    """The sweeps table of the store `db` (`Store.sweeps`)."""

    def __init__(self, db: Database) -> None:
        self._db = db

    def create(self, jobs: Sequence[tuple[NewJob, str, int | None]]) -> SweepRow:
        """Store a sweep of `jobs` ((job, agent, epoch), in order) and every job with its
        episodes in one transaction: all of it, or nothing."""
        if len(jobs) < 2:
            raise ValueError(f"a sweep needs two or more jobs; got {len(jobs)}")
        now = time.time()
        with self._db.write() as conn:
            members = []
            for job, agent, epoch in jobs:
                row = insert_job(conn, job, now)
                epoch = None if epoch is None else check_int("epoch", epoch, low=0)
                members.append({"job_id": row.id, "agent": str(agent), "epoch": epoch})
            sweep_id = new_job_id()
            while conn.execute("SELECT 1 FROM sweeps WHERE id = ?", (sweep_id,)).fetchone():
                sweep_id = new_job_id()  # pragma: no cover
            conn.execute(
                "INSERT INTO sweeps (id, created_at, points) VALUES (?, ?, ?)",
                (sweep_id, now, json.dumps(members)),
            )
            return _row(conn.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone())

    def get(self, sweep_id: str) -> SweepRow:
        with self._db.read() as conn:
            row = None
            if isinstance(sweep_id, str) and _has_sweeps(conn):
                row = conn.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone()
        if row is None:
            raise UnknownSweepError(sweep_id)
        return _row(row)

    def list(self, *, limit: int = 50, offset: int = 0) -> list[SweepRow]:
        """Sweeps, newest first."""
        limit = check_int("limit", limit, low=1)
        offset = check_int("offset", offset, low=0)
        with self._db.read() as conn:
            if not _has_sweeps(conn):
                return []
            rows = conn.execute(
                "SELECT * FROM sweeps ORDER BY seq DESC LIMIT ? OFFSET ?", (limit, offset)
            ).fetchall()
        return [_row(r) for r in rows]

    def count(self) -> int:
        with self._db.read() as conn:
            if not _has_sweeps(conn):
                return 0
            return int(conn.execute("SELECT COUNT(*) FROM sweeps").fetchone()[0])
