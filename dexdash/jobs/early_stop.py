"""A job's early-stopping rule in the store: decided inside the transaction that records an
episode, and the job's queued episodes cancelled the moment it is.

The rule (the plan's `early_stop`, `dexdash.stats.early_stop.EarlyStop`) is weighed on the
job's completed episodes in index order up to the first queued or running one; a `versus`
rule on the discordant pairs with the other job (so a completion in either job may decide
it). The first decision is recorded in `jobs.decision` with the time and the episodes it
saved (those still queued, now cancelled); episodes already running finish and are
recorded as usual, and the job completes when the last of them ends. A later label
correction changes the interval shown (`job_early_stop`), never the decision recorded.
"""

from __future__ import annotations

import json
import sqlite3
from typing import Any

from dexdash.jobs import rules
from dexdash.jobs.records import VERDICT_SQL, JobRow
from dexdash.stats.early_stop import Decision, EarlyStop, decide, verdict_prefix
from dexdash.stats.pairing import paired_stream

__all__ = ["check_early_stop", "job_early_stop", "rule_of"]

_NOT_RUN = "not run: the job's early-stopping rule decided it ({decided} after {n} {what})"


def rule_of(job: JobRow) -> EarlyStop | None:
    """The job's early-stopping rule, if its plan has one."""
    return job.plan.early_stop


def _verdicts(
    conn: sqlite3.Connection, job_id: str
) -> tuple[dict[int, tuple[int, bool | None]], list[int]]:
    """Completed episodes' index -> (seed, verdict), and the indices queued or running."""
    done: dict[int, tuple[int, bool | None]] = {}
    pending = []
    rows = conn.execute(
        f"SELECT episode_index, seed, status, {VERDICT_SQL} AS verdict FROM episodes "
        "WHERE job_id = ? ORDER BY episode_index",
        (job_id,),
    )
    for index, seed, status, verdict in rows:
        if status == "completed":
            done[index] = (seed, None if verdict is None else bool(verdict))
        elif status in ("queued", "running"):
            pending.append(index)
    return done, pending


def _decision(conn: sqlite3.Connection, job: JobRow, rule: EarlyStop) -> Decision:
    mine, pending = _verdicts(conn, job.id)
    if rule.versus is None:
        outcomes = verdict_prefix({i: v for i, (_, v) in mine.items()}, pending)
    else:
        theirs, their_pending = _verdicts(conn, rule.versus)
        outcomes = paired_stream(mine, theirs, pending=pending + their_pending)
    return decide(rule, outcomes)


def job_early_stop(conn: sqlite3.Connection, job: JobRow) -> dict[str, Any] | None:
    """The job's rule on its episodes now (`Decision.as_json()`), with what was recorded
    when it decided: `decided`, `decided_at`, `stopped_early` and `episodes_saved`. None for
    a job without a rule."""
    rule = rule_of(job)
    if rule is None:
        return None
    out = _decision(conn, job, rule).as_json()
    recorded = job.decision or {}
    out["decided"] = recorded.get("decided")
    out["decided_at"] = recorded.get("decided_at")
    out["stopped_early"] = bool(recorded)
    out["episodes_saved"] = int(recorded.get("episodes_saved", 0))
    return out


def check_early_stop(conn: sqlite3.Connection, job_id: str, now: float) -> None:
    """Decide the rules that an episode change of job `job_id` may decide: its own, and
    those of the unfinished jobs `versus` it."""
    others = [
        row[0]
        for row in conn.execute(
            "SELECT id FROM jobs WHERE status NOT IN ('completed', 'failed', 'cancelled') "
            "AND decision IS NULL AND json_extract(spec, '$.early_stop.versus') = ?",
            (job_id,),
        )
    ]
    for candidate in (job_id, *others):
        _decide(conn, rules.get_job(conn, candidate), now)


def _decide(conn: sqlite3.Connection, job: JobRow, now: float) -> None:
    rule = rule_of(job)
    if rule is None or job.finished or job.decision is not None:
        return
    decision = _decision(conn, job, rule)
    if decision.decided is None:
        return
    what = "episodes" if rule.versus is None else "discordant pairs"
    note = _NOT_RUN.format(decided=decision.decided, n=decision.decided_at, what=what)
    saved = conn.execute(
        "UPDATE episodes SET status = 'cancelled', error = ?, finished_at = ? "
        "WHERE job_id = ? AND status = 'queued'",
        (note, now, job.id),
    ).rowcount
    record = {
        "decided": decision.decided,
        "decided_at": decision.decided_at,
        "interval": list(decision.interval),
        "episodes_saved": saved,
        "at": now,
    }
    conn.execute("UPDATE jobs SET decision = ? WHERE id = ?", (json.dumps(record), job.id))
    rules.settle(conn, job.id, now)  # a versus job may have nothing left running
