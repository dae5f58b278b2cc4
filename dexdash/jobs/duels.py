"""Blind A/B duels in the store: two agents' jobs on the same seeds, kept together with
the order of each pair and the operator's answers (`store.duels`).

A duel is two ordinary jobs (agent A's and agent B's: the same spec, seeds and number of
episodes, one per pair), made with the duel in one transaction. It records, per pair, the
order drawn for it (`"ab"`: A ran first, as "policy 1"; `"ba"`: B did) and, at a robot, the
operator's preference (`1`, `2` or `tie`, with who and when). Everything else (the
episodes, their labels) is read from the jobs.

At a robot the two jobs share it as one: `duel_turn` says which episode runs next (pair
by pair, in each pair's order, the next pair only once the last one has its preference),
and `dexdash.jobs.scheduling.claim_next` claims nothing else of theirs. While such a duel
runs it is blind: `Duels.blind` says which jobs must not be shown by their agents or ids.
It ends when its jobs have (`duel_status`), at a robot once every pair has its preference.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dexdash.jobs.db import sql_list
from dexdash.jobs.errors import StateError, UnknownDuelError
from dexdash.jobs.records import (
    JOB_ACTIVE,
    EpisodeRow,
    NewJob,
    check_choice,
    check_int,
    check_text,
    new_job_id,
)
from dexdash.jobs.rules import insert_job
from dexdash.jobs.sweeps import group_status
from dexdash.stats.duel import (
    ORDERS,
    POLICY_ANSWERS,
    DuelEpisode,
    DuelPair,
    preference_from_success,
    preference_of,
)

if TYPE_CHECKING:
    import sqlite3

    from dexdash.jobs.db import Database

__all__ = [
    "DuelAnswer",
    "DuelRow",
    "Duels",
    "duel_episode",
    "duel_of_job",
    "duel_pairs",
    "duel_status",
    "duel_turn",
]


@dataclass(frozen=True)
class DuelAnswer:
    """The operator's preference for a pair (`1`, `2` or `tie`), who gave it and when."""

    preference: str
    by: str
    at: float


@dataclass(frozen=True)
class DuelRow:
    """A duel: its agents (A, B) and their jobs, each pair's order, the answers so far."""

    id: str
    created_at: float
    agents: tuple[str, str]
    job_ids: tuple[str, str]
    orders: tuple[str, ...]
    real: bool
    answers: dict[int, DuelAnswer]
    cancelled_at: float | None = None

    @property
    def n_pairs(self) -> int:
        return len(self.orders)

    def running_order(self, index: int) -> tuple[int, int]:
        """Pair `index`'s agents as they run (0: A, 1: B): policy 1's, then policy 2's."""
        return (0, 1) if self.orders[index] == "ab" else (1, 0)

    def policy_of(self, job_id: str, index: int) -> int:
        """The policy (1 or 2) that job `job_id`'s episode is in pair `index`."""
        return self.running_order(index).index(self.job_ids.index(job_id)) + 1


def _row(row: sqlite3.Row) -> DuelRow:
    agents, job_ids = json.loads(row["agents"]), json.loads(row["job_ids"])
    answers = {int(k): DuelAnswer(**v) for k, v in json.loads(row["answers"]).items()}
    return DuelRow(
        id=row["id"],
        created_at=row["created_at"],
        agents=(agents[0], agents[1]),
        job_ids=(job_ids[0], job_ids[1]),
        orders=tuple(json.loads(row["orders"])),
        real=bool(row["real"]),
        answers=answers,
        # (a store of schema 4 opened read-only has no such column; `in` on a Row sees values)
        cancelled_at=row["cancelled_at"] if "cancelled_at" in row.keys() else None,  # noqa: SIM118
    )


def _has_duels(conn: sqlite3.Connection) -> bool:
    """False for a store of an older schema opened read-only (it is not migrated)."""
    found = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'duels'")
    return found.fetchone() is not None


def duel_of_job(conn: sqlite3.Connection, job_id: str) -> DuelRow | None:
    """The duel job `job_id` is one side of, or None."""
    if not _has_duels(conn):
        return None
    row = conn.execute(
        "SELECT * FROM duels WHERE EXISTS (SELECT 1 FROM json_each(duels.job_ids) WHERE value = ?)",
        (job_id,),
    ).fetchone()
    return None if row is None else _row(row)


def duel_status(duel: DuelRow, job_statuses: Sequence[str]) -> str:
    """The duel's status from its jobs' (`group_status`); a duel at a robot whose jobs have
    completed is still `awaiting_operator` until every pair has its preference (or it is
    cancelled)."""
    status = group_status(job_statuses)
    if duel.real and status == "completed" and len(duel.answers) < duel.n_pairs:
        return "awaiting_operator" if duel.cancelled_at is None else "cancelled"
    return status


def duel_turn(conn: sqlite3.Connection, duel: DuelRow) -> tuple[str, int] | None:
    """The episode (job id, index) of a duel at a robot to run next: pair by pair, each in
    its order. None while one of its episodes runs, while a pair whose episodes both
    completed waits for its preference, or when none is left."""
    statuses = {
        (r["job_id"], r["episode_index"]): r["status"]
        for r in conn.execute(
            "SELECT job_id, episode_index, status FROM episodes WHERE job_id IN (?, ?)",
            duel.job_ids,
        )
    }
    if "running" in statuses.values():
        return None
    for index in range(duel.n_pairs):
        pair = [(duel.job_ids[k], index) for k in duel.running_order(index)]
        queued = [key for key in pair if statuses.get(key) == "queued"]
        if queued:
            return queued[0]
        if index not in duel.answers and all(statuses.get(k) == "completed" for k in pair):
            return None
    return None


def _get(conn: sqlite3.Connection, duel_id: object) -> DuelRow:
    row = None
    if isinstance(duel_id, str) and _has_duels(conn):
        row = conn.execute("SELECT * FROM duels WHERE id = ?", (duel_id,)).fetchone()
    if row is None:
        raise UnknownDuelError(duel_id)
    return _row(row)


class Duels:
    """The duels table of the store `db` (`Store.duels`)."""

    def __init__(self, db: Database) -> None:
        self._db = db

    def create(
        self, jobs: Sequence[tuple[NewJob, str]], orders: Sequence[str], *, real: bool = False
    ) -> DuelRow:
        """Store a duel of `jobs` ((job, agent) of A, then B), one pair per episode, run in
        `orders`, and both jobs with their episodes in one transaction: all, or nothing."""
        if len(jobs) != 2:
            raise ValueError(f"a duel is two agents' jobs; got {len(jobs)}")
        (job_a, _), (job_b, _) = jobs
        if job_a.seeds != job_b.seeds:
            raise ValueError("a duel's two jobs must run the same seeds, one pair per episode")
        if len(orders) != job_a.n_episodes:
            raise ValueError(f"a duel of {job_a.n_episodes} pairs needs as many orders")
        for order in orders:
            check_choice("pair order", order, ORDERS)
        now = time.time()
        with self._db.write() as conn:
            job_ids = [insert_job(conn, job, now).id for job, _ in jobs]
            duel_id = new_job_id()
            while conn.execute("SELECT 1 FROM duels WHERE id = ?", (duel_id,)).fetchone():
                duel_id = new_job_id()  # pragma: no cover
            conn.execute(
                "INSERT INTO duels (id, created_at, agents, job_ids, orders, real) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (
                    duel_id,
                    now,
                    json.dumps([str(agent) for _, agent in jobs]),
                    json.dumps(job_ids),
                    json.dumps(list(orders)),
                    int(bool(real)),
                ),
            )
            return _get(conn, duel_id)

    def get(self, duel_id: str) -> DuelRow:
        with self._db.read() as conn:
            return _get(conn, duel_id)

    def list(self, *, limit: int = 50, offset: int = 0) -> list[DuelRow]:
        """Duels, newest first."""
        limit = check_int("limit", limit, low=1)
        offset = check_int("offset", offset, low=0)
        with self._db.read() as conn:
            if not _has_duels(conn):
                return []
            rows = conn.execute(
                "SELECT * FROM duels ORDER BY seq DESC LIMIT ? OFFSET ?", (limit, offset)
            ).fetchall()
        return [_row(r) for r in rows]

    def count(self) -> int:
        with self._db.read() as conn:
            if not _has_duels(conn):
                return 0
            return int(conn.execute("SELECT COUNT(*) FROM duels").fetchone()[0])

    def blind(self) -> dict[str, DuelRow]:
        """Job id -> its duel, for the jobs of the duels at a robot that have not ended:
        they are shown by no agent and no job id, only as a pair's policy 1 or 2."""
        with self._db.read() as conn:
            columns = conn.execute("SELECT name FROM pragma_table_info('duels')").fetchall()
            if "cancelled_at" not in {c[0] for c in columns}:
                return {}  # an older store, opened read-only: it ran no duel at a robot
            rows = conn.execute(
                "SELECT d.* FROM duels d WHERE d.real = 1 AND (EXISTS (SELECT 1 FROM "
                "json_each(d.job_ids) AS j JOIN jobs ON jobs.id = j.value "
                f"WHERE jobs.status IN {sql_list(JOB_ACTIVE)}) OR (NOT EXISTS (SELECT 1 "
                "FROM json_each(d.job_ids) AS j JOIN jobs ON jobs.id = j.value "
                "WHERE jobs.status != 'completed') AND d.cancelled_at IS NULL AND "
                "(SELECT COUNT(*) FROM json_each(d.answers)) < json_array_length(d.orders)))"
            ).fetchall()
        duels = [_row(r) for r in rows]
        return {job_id: duel for duel in duels for job_id in duel.job_ids}

    def cancel(self, duel_id: str) -> DuelRow:
        """Mark the duel cancelled (its jobs are cancelled by `Store.cancel_job`): a pair
        that waits for its preference then waits no more. Idempotent."""
        with self._db.write() as conn:
            duel = _get(conn, duel_id)
            conn.execute(
                "UPDATE duels SET cancelled_at = COALESCE(cancelled_at, ?) WHERE id = ?",
                (time.time(), duel.id),
            )
            return _get(conn, duel.id)

    def answer(self, duel_id: str, index: int, preference: str, *, by: str) -> DuelRow:
        """Record the preference for pair `index`. The first answer wins: a pair already
        answered is a StateError naming the answer that counts."""
        preference = check_choice("preference", preference, POLICY_ANSWERS)
        by = check_text("by", by)
        with self._db.write() as conn:
            duel = _get(conn, duel_id)
            if duel.cancelled_at is not None:
                raise StateError(f"duel {duel.id} was cancelled; it takes no more answers")
            index = check_int("pair", index, low=0, high=duel.n_pairs - 1)
            if index in duel.answers:
                given = duel.answers[index]
                raise StateError(
                    f"pair {index} of duel {duel.id} is answered already ({given.preference!r} "
                    f"by {given.by}); the first answer wins"
                )
            answers: dict[str, Any] = {
                str(k): {"preference": a.preference, "by": a.by, "at": a.at}
                for k, a in duel.answers.items()
            }
            answers[str(index)] = {"preference": preference, "by": by, "at": time.time()}
            conn.execute(
                "UPDATE duels SET answers = ? WHERE id = ?", (json.dumps(answers), duel.id)
            )
            return _get(conn, duel.id)


def duel_pairs(
    duel: DuelRow, episodes_a: Sequence[EpisodeRow], episodes_b: Sequence[EpisodeRow]
) -> list[DuelPair]:
    """The duel's pairs as the statistics see them, from its jobs' episodes (A's, B's):
    a pair's preference is known once both episodes have a verdict and, at a robot, the
    operator has answered (elsewhere `preference_from_success` decides)."""
    a_by, b_by = {e.index: e for e in episodes_a}, {e.index: e for e in episodes_b}
    pairs = []
    for index, order in enumerate(duel.orders):
        a, b = a_by.get(index), b_by.get(index)
        if a is None or b is None or a.verdict is None or b.verdict is None:
            continue
        side_a, side_b = duel_episode(a), duel_episode(b)
        answer = duel.answers.get(index)
        if duel.real:
            preference = None if answer is None else preference_of(answer.preference, order)
        else:
            preference = preference_from_success(side_a, side_b)
        pairs.append(DuelPair(index, order, side_a, side_b, preference))
    return pairs


def duel_episode(episode: EpisodeRow) -> DuelEpisode:
    """A completed episode as one side of a pair: its verdict, steps, and label progress."""
    latest = episode.label_history[-1] if episode.label_history else None
    steps = (episode.stats or {}).get("steps")
    return DuelEpisode(
        success=bool(episode.verdict),
        steps=None if steps is None else int(steps),
        progress=None if latest is None else latest.progress,
    )
