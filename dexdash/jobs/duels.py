"""Blind A/B duels in the store: two agents' jobs on the same seeds, kept together with
the order of each pair and the operator's answers (`store.duels`).

A duel is two ordinary jobs (agent A's and agent B's: the same spec, seeds and number of
episodes, one per pair), made with the duel in one transaction. It records, per pair, the
order drawn for it (`"ab"`: A ran first, as "policy 1"; `"ba"`: B did) and, at a robot, the
operator's preference (`1`, `2` or `tie`, with who and when). Everything else (the
episodes, their labels) is read from the jobs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dexdash.jobs.errors import StateError, UnknownDuelError
from dexdash.jobs.records import (
    EpisodeRow,
    NewJob,
    check_choice,
    check_int,
    check_text,
    new_job_id,
)
from dexdash.jobs.rules import insert_job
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

__all__ = ["DuelAnswer", "DuelRow", "Duels", "duel_episode", "duel_pairs"]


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

    @property
    def n_pairs(self) -> int:
        return len(self.orders)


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
    )


def _has_duels(conn: sqlite3.Connection) -> bool:
    """False for a store of an older schema opened read-only (it is not migrated)."""
    found = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'duels'")
    return found.fetchone() is not None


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

    def answer(self, duel_id: str, index: int, preference: str, *, by: str) -> DuelRow:
        """Record the preference for pair `index`. The first answer wins: a pair already
        answered is a StateError naming the answer that counts."""
        preference = check_choice("preference", preference, POLICY_ANSWERS)
        by = check_text("by", by)
        with self._db.write() as conn:
            duel = _get(conn, duel_id)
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
