"""`ChangeFeed`: what changed in the store since the last look, as typed changes.

The server's event stream (`dexdash.api.events`) follows the store through one feed. Every
`poll()` asks SQLite whether anything was committed since the last one (`PRAGMA
data_version`, a few microseconds, no disk read). Only then does it read the light state of
the jobs it follows (new ones and unfinished ones, plus finished ones whose episodes still
run) and of their episodes and prompts, and returns what changed:

- `JobChange` when a job appears or its status, error or episode counts change;
- `EpisodeChange` when an episode leaves its initial `queued` state or changes again (a
  label correction included);
- `PromptChange` when the operator is asked something, and when it is answered or withdrawn.

Workers in other processes write the store, so the store (not in-process calls) is the
source of every change. The feed reads on its own read-only connection, from one thread at
a time. It stops following a job once the job and its episodes have ended, so the one later
change, a label corrected over the API, is published by that route itself.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.jobs.db import SCHEMA_VERSION, sql_list
from dexdash.jobs.errors import StoreError
from dexdash.jobs.records import EPISODE_STATUSES, JOB_ACTIVE, JOB_FINAL, JobProgress, verdict_of

__all__ = ["Change", "ChangeFeed", "EpisodeChange", "JobChange", "PromptChange"]

_INITIAL_EPISODE = ("queued", 0, None, None, None, None, "[]")
_CHUNK = 500  # SQLite's bound-parameter limit, with room to spare


@dataclass(frozen=True)
class JobChange:
    """A job as it is now: its status, error and episode counts."""

    id: str
    status: str
    error: str | None
    progress: JobProgress


@dataclass(frozen=True)
class EpisodeChange:
    """An episode's light state now (no stats, no artifacts)."""

    job_id: str
    index: int
    status: str
    attempts: int
    worker: str | None
    success: bool | None
    label: bool | None
    label_source: str | None

    @property
    def verdict(self) -> bool | None:
        """The success that counts, once the episode has completed (`verdict_of`)."""
        return verdict_of(self.label, self.success) if self.status == "completed" else None


@dataclass(frozen=True)
class PromptChange:
    """A question to the operator: `status` is pending, answered or withdrawn."""

    id: int
    job_id: str
    episode_index: int | None
    kind: str
    status: str
    answer: Any
    answered_by: str | None


Change = JobChange | EpisodeChange | PromptChange


def _flag(value: int | None) -> bool | None:
    return None if value is None else bool(value)


class ChangeFeed:
    """Diffs the store at `store_path` between polls (see the module docstring)."""

    def __init__(self, store_path: str | Path) -> None:
        uri = f"{Path(store_path).resolve().as_uri()}?mode=ro"
        self._conn = sqlite3.connect(
            uri, uri=True, isolation_level=None, check_same_thread=False, timeout=10.0
        )
        version = self._conn.execute("PRAGMA user_version").fetchone()[0]
        if version != SCHEMA_VERSION:
            self._conn.close()
            raise StoreError(
                f"{store_path}: store schema version {version}; the change feed reads "
                f"version {SCHEMA_VERSION}"
            )
        self._data_version: int | None = None
        self._max_seq = 0
        self._jobs: dict[str, tuple[Any, ...]] = {}  # followed jobs: id -> (status, error, counts)
        self._episodes: dict[tuple[str, int], tuple[Any, ...]] = {}
        self._max_prompt = 0
        self._pending_prompts: set[int] = set()
        self.poll()  # the present state is the baseline: no changes for it

    def close(self) -> None:
        self._conn.close()

    def poll(self) -> list[Change]:
        """The changes since the last poll (none if nothing was committed)."""
        version = self._conn.execute("PRAGMA data_version").fetchone()[0]
        if version == self._data_version:
            return []
        baseline = self._data_version is None
        self._data_version = version
        followed = list(self._jobs)
        marks = ", ".join("?" for _ in followed)
        self._conn.execute("BEGIN")
        try:
            job_rows = self._conn.execute(
                f"SELECT id, seq, status, error FROM jobs WHERE seq > ? "
                f"OR status IN {sql_list(JOB_ACTIVE)}"
                + (f" OR id IN ({marks})" if followed else ""),
                (self._max_seq, *followed),
            ).fetchall()
            ids = [r[0] for r in job_rows]
            episode_rows = []
            for start in range(0, len(ids), _CHUNK):
                chunk = ids[start : start + _CHUNK]
                episode_rows += self._conn.execute(
                    "SELECT job_id, episode_index, status, attempts, worker, success, label, "
                    "label_source, label_history "
                    f"FROM episodes WHERE job_id IN ({', '.join('?' for _ in chunk)})",
                    chunk,
                ).fetchall()
            pending = list(self._pending_prompts)
            prompt_rows = self._conn.execute(
                "SELECT id, job_id, episode_index, kind, answer, answered_at, answered_by, "
                "withdrawn_at FROM prompts WHERE id > ?"
                + (f" OR id IN ({', '.join('?' for _ in pending)})" if pending else ""),
                (self._max_prompt, *pending),
            ).fetchall()
        finally:
            self._conn.execute("ROLLBACK")
        changes = self._diff(job_rows, episode_rows, emit=not baseline)
        return changes + self._diff_prompts(prompt_rows, emit=not baseline)

    def _diff_prompts(self, rows: list[Any], *, emit: bool) -> list[Change]:
        changes: list[Change] = []
        for prompt_id, job_id, index, kind, answer, answered_at, by, withdrawn_at in rows:
            self._max_prompt = max(self._max_prompt, prompt_id)
            status = "answered" if answered_at is not None else "pending"
            if withdrawn_at is not None:
                status = "withdrawn"
            was_pending = prompt_id in self._pending_prompts
            if status == "pending":
                self._pending_prompts.add(prompt_id)
                if was_pending:
                    continue
            else:
                self._pending_prompts.discard(prompt_id)
            if emit:
                changes.append(
                    PromptChange(
                        id=prompt_id,
                        job_id=job_id,
                        episode_index=index,
                        kind=kind,
                        status=status,
                        answer=None if answer is None else json.loads(answer),
                        answered_by=by,
                    )
                )
        return changes

    def _diff(self, job_rows: list[Any], episode_rows: list[Any], *, emit: bool) -> list[Change]:
        changes: list[Change] = []
        by_job: dict[str, list[Any]] = {}
        for row in episode_rows:
            by_job.setdefault(row[0], []).append(row)
        for job_id, seq, status, error in job_rows:
            self._max_seq = max(self._max_seq, seq)
            counts = dict.fromkeys(EPISODE_STATUSES, 0)
            successes = 0
            for row in by_job.get(job_id, []):
                _, index, ep_status, attempts, worker, success, label, source, history = row
                counts[ep_status] += 1
                episode = EpisodeChange(
                    job_id=job_id,
                    index=index,
                    status=ep_status,
                    attempts=attempts,
                    worker=worker,
                    success=_flag(success),
                    label=_flag(label),
                    label_source=source,
                )
                successes += episode.verdict is True
                state = (ep_status, attempts, worker, success, label, source, history)
                key = (job_id, index)
                if state != self._episodes.get(key, _INITIAL_EPISODE):
                    self._episodes[key] = state
                    if emit:
                        changes.append(episode)
            progress = JobProgress(n_episodes=sum(counts.values()), successes=successes, **counts)
            job_state = (status, error, tuple(progress.as_dict().values()))
            if emit and job_state != self._jobs.get(job_id):
                changes.append(JobChange(id=job_id, status=status, error=error, progress=progress))
            if status in JOB_FINAL and counts["running"] == 0:
                self._jobs.pop(job_id, None)  # nothing about it changes by itself any more
                for index in range(progress.n_episodes):
                    self._episodes.pop((job_id, index), None)
            else:
                self._jobs[job_id] = job_state
        return changes
