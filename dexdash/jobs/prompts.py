"""Questions to the operator of a real-robot job, and their answers: `store.prompts`.

A worker asks (`open`: ready, stop, label or confirm) and waits (`wait_for_answer`); the
operator answers over HTTP (`answer`); the first answer wins, and a later one is refused
with the answer that counts. A prompt the episode no longer waits for is withdrawn. While
a ready, label or confirm prompt is pending, its job is `awaiting_operator`
(`dexdash.jobs.rules.settle`).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from dexdash.jobs.errors import PromptAlreadyAnswered, PromptWithdrawn, StateError
from dexdash.jobs.records import (
    PROMPT_KINDS,
    PromptRow,
    check_choice,
    check_text,
    prompt_row,
    to_json_text,
)
from dexdash.jobs.rules import get_episode, get_job, get_prompt, settle

if TYPE_CHECKING:
    from dexdash.jobs.db import Database

__all__ = ["Prompts"]


class Prompts:
    """The prompts table of the store `db` (`Store.prompts`)."""

    def __init__(self, db: Database) -> None:
        self._db = db

    def open(self, job_id: str, kind: str, episode_index: int | None = None) -> PromptRow:
        """Ask the operator (`kind`: ready, stop, label or confirm), about `episode_index` or
        the job as a whole. While a ready, label or confirm prompt is pending the job is
        `awaiting_operator`. If the same question is already pending it is returned."""
        kind = check_choice("prompt kind", kind, PROMPT_KINDS)
        now = time.time()
        with self._db.write() as conn:
            job = get_job(conn, job_id)
            if episode_index is not None:
                get_episode(conn, job.id, episode_index)
            if job.finished:
                raise StateError(f"job {job.id!r} is {job.status}; it asks nothing more")
            row = conn.execute(
                "SELECT * FROM prompts WHERE job_id = ? AND kind = ? AND episode_index IS ? "
                "AND answered_at IS NULL AND withdrawn_at IS NULL",
                (job.id, kind, episode_index),
            ).fetchone()
            if row is not None:
                return prompt_row(row)
            cursor = conn.execute(
                "INSERT INTO prompts (job_id, episode_index, kind, created_at) VALUES (?, ?, ?, ?)",
                (job.id, episode_index, kind, now),
            )
            settle(conn, job.id, now)
            return get_prompt(conn, cursor.lastrowid)

    def get(self, prompt_id: int) -> PromptRow:
        with self._db.read() as conn:
            return get_prompt(conn, prompt_id)

    def pending(self, job_id: str, kind: str | None = None) -> PromptRow | None:
        """The job's newest unanswered prompt (of `kind` when given), or None."""
        if kind is not None:
            kind = check_choice("prompt kind", kind, PROMPT_KINDS)
        with self._db.read() as conn:
            get_job(conn, job_id)
            row = conn.execute(
                "SELECT * FROM prompts WHERE job_id = ? AND answered_at IS NULL "
                "AND withdrawn_at IS NULL AND (? IS NULL OR kind = ?) ORDER BY id DESC LIMIT 1",
                (job_id, kind, kind),
            ).fetchone()
            return None if row is None else prompt_row(row)

    def of_job(self, job_id: str) -> list[PromptRow]:
        """Every prompt of the job, oldest first."""
        with self._db.read() as conn:
            get_job(conn, job_id)
            rows = conn.execute("SELECT * FROM prompts WHERE job_id = ? ORDER BY id", (job_id,))
            return [prompt_row(r) for r in rows]

    def answer(self, prompt_id: int, answer: Any, *, by: str) -> PromptRow:
        """Record `by`'s answer (any JSON value). The first answer wins: a prompt already
        answered raises `PromptAlreadyAnswered` carrying the recorded answer, a withdrawn one
        `PromptWithdrawn`."""
        answer_json = to_json_text("answer", answer)
        by = check_text("by", by)
        now = time.time()
        with self._db.write() as conn:
            cursor = conn.execute(
                "UPDATE prompts SET answer = ?, answered_at = ?, answered_by = ? "
                "WHERE id = ? AND answered_at IS NULL AND withdrawn_at IS NULL",
                (answer_json, now, by, prompt_id),
            )
            prompt = get_prompt(conn, prompt_id)
            if cursor.rowcount == 0:
                if prompt.withdrawn_at is not None:
                    raise PromptWithdrawn(prompt)
                raise PromptAlreadyAnswered(prompt)
            settle(conn, prompt.job_id, now)
            return prompt

    def withdraw(self, prompt_id: int) -> PromptRow:
        """Stop waiting for an answer (e.g. the episode's stop prompt when it ends); a prompt
        already answered or withdrawn is returned unchanged."""
        now = time.time()
        with self._db.write() as conn:
            conn.execute(
                "UPDATE prompts SET withdrawn_at = ? "
                "WHERE id = ? AND answered_at IS NULL AND withdrawn_at IS NULL",
                (now, prompt_id),
            )
            prompt = get_prompt(conn, prompt_id)
            settle(conn, prompt.job_id, now)
            return prompt

    def wait_for_answer(
        self, prompt_id: int, timeout_s: float, poll_s: float = 0.05
    ) -> PromptRow | None:
        """Poll until the prompt is answered or withdrawn (returns the row) or `timeout_s`
        passes (returns None)."""
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"timeout_s must be finite seconds >= 0; got {timeout_s!r}")
        if not (isinstance(poll_s, int | float) and math.isfinite(poll_s) and poll_s > 0):
            raise ValueError(f"poll_s must be finite seconds > 0; got {poll_s!r}")
        deadline = time.monotonic() + timeout_s
        while True:
            prompt = self.get(prompt_id)
            if not prompt.pending:
                return prompt
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            time.sleep(min(poll_s, remaining))
