"""Groups of jobs in the store (a sweep's agents, a robustness run's levels): the jobs made
in one transaction with the group's row, which lists them with what each member is.

A group holds no state of its own beyond that list: what its jobs did is read from them,
so cancelling or retrying them needs nothing here. `JobGroups` is one such table;
`dexdash.jobs.sweeps` and `dexdash.jobs.robustness` name theirs and their members.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

from dexdash.jobs.records import NewJob, check_int, new_job_id
from dexdash.jobs.rules import insert_job

if TYPE_CHECKING:
    import sqlite3

    from dexdash.jobs.db import Database

__all__ = ["GroupRow", "JobGroups", "Member"]


class Member(Protocol):
    """A group's member: a job, and what the group says of it."""

    @property
    def job_id(self) -> str: ...


M = TypeVar("M", bound=Member)


@dataclass(frozen=True)
class GroupRow(Generic[M]):
    id: str
    created_at: float
    members: tuple[M, ...]

    @property
    def job_ids(self) -> tuple[str, ...]:
        return tuple(m.job_id for m in self.members)


class JobGroups(Generic[M]):
    """The groups table `table` of the store `db`: each row lists its members, `member(**
    fields)` each (a member's fields: its `job_id` and what `create` was given for it).
    `unknown(group_id)` is the error of an id that is not there. A store of an older schema
    opened read-only may lack the table: it then holds no group."""

    def __init__(
        self,
        db: Database,
        *,
        table: str,
        member: Callable[..., M],
        unknown: Callable[[str], Exception],
    ) -> None:
        self._db = db
        self._table = table  # one of the schema's own names (never user input)
        self._member = member
        self._unknown = unknown

    def _row(self, row: sqlite3.Row) -> GroupRow[M]:
        members = tuple(self._member(**m) for m in json.loads(row["points"]))
        return GroupRow(id=row["id"], created_at=row["created_at"], members=members)

    def _exists(self, conn: sqlite3.Connection) -> bool:
        found = conn.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (self._table,)
        )
        return found.fetchone() is not None

    def create(self, jobs: Sequence[tuple[NewJob, Mapping[str, Any]]]) -> GroupRow[M]:
        """Store a group of `jobs` ((job, the member's other fields), in order) and every
        job with its episodes in one transaction: all of it, or nothing."""
        now = time.time()
        with self._db.write() as conn:
            members = []
            for job, fields in jobs:
                row = insert_job(conn, job, now)
                member = {"job_id": row.id, **fields}
                self._member(**member)  # a member that cannot be read back is not stored
                members.append(member)
            group_id = new_job_id()
            taken = f"SELECT 1 FROM {self._table} WHERE id = ?"
            while conn.execute(taken, (group_id,)).fetchone():
                group_id = new_job_id()  # pragma: no cover
            conn.execute(
                f"INSERT INTO {self._table} (id, created_at, points) VALUES (?, ?, ?)",
                (group_id, now, json.dumps(members)),
            )
            stored = conn.execute(f"SELECT * FROM {self._table} WHERE id = ?", (group_id,))
            return self._row(stored.fetchone())

    def get(self, group_id: str) -> GroupRow[M]:
        with self._db.read() as conn:
            row = None
            if isinstance(group_id, str) and self._exists(conn):
                found = conn.execute(f"SELECT * FROM {self._table} WHERE id = ?", (group_id,))
                row = found.fetchone()
        if row is None:
            raise self._unknown(group_id)
        return self._row(row)

    def list(self, *, limit: int = 50, offset: int = 0) -> list[GroupRow[M]]:
        """Groups, newest first."""
        limit = check_int("limit", limit, low=1)
        offset = check_int("offset", offset, low=0)
        with self._db.read() as conn:
            if not self._exists(conn):
                return []
            rows = conn.execute(
                f"SELECT * FROM {self._table} ORDER BY seq DESC LIMIT ? OFFSET ?", (limit, offset)
            ).fetchall()
        return [self._row(r) for r in rows]

    def count(self) -> int:
        with self._db.read() as conn:
            if not self._exists(conn):
                return 0
            return int(conn.execute(f"SELECT COUNT(*) FROM {self._table}").fetchone()[0])
