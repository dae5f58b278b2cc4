"""The durable job store: jobs, their episodes and operator prompts in one SQLite file.

`Store(path)` opens (or creates) the file in WAL mode with foreign keys on and a busy timeout,
so several threads of one process and several processes can use it at once. Each thread gets
its own connection (SQLite serialises writers across connections; readers never wait for a
writer in WAL), so the same locking path serves threads and processes alike. Every write is
one `BEGIN IMMEDIATE` transaction: claiming an episode or answering a prompt is atomic across
processes, and bad input is refused before anything is written.

Times are seconds since the Unix epoch (UTC), as floats. Rows come back as frozen
dataclasses (`JobRow`, `EpisodeRow`, `PromptRow`), snapshots of the moment they were read;
they, the errors and the input checks live in `dexdash.jobs.records` (re-exported here).

Job status follows its episodes: `queued` until its first episode is claimed, then
`running`, `awaiting_operator` while a ready / label / confirm prompt is pending, and once no
episode is queued or running `completed` (every episode completed) or `failed` (some failed:
the error names them). `cancel_job` and `set_job_status(..., "failed")` finish it at once:
queued episodes are cancelled and `is_cancelled` tells the workers of running ones to stop.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.jobs.records import (
    _JOB_TRANSITIONS,
    _MAX_SEED,
    BLOCKING_PROMPT_KINDS,
    EPISODE_STATUSES,
    JOB_ACTIVE,
    JOB_FINAL,
    JOB_STATUSES,
    LABEL_SOURCES,
    PROMPT_KINDS,
    EpisodeRow,
    JobProgress,
    JobRow,
    LabelChange,
    PromptAlreadyAnswered,
    PromptClosed,
    PromptRow,
    PromptWithdrawn,
    SchemaVersionError,
    StateError,
    StoreError,
    UnknownEpisodeError,
    UnknownJobError,
    UnknownPromptError,
    _artifacts,
    _choice,
    _dumps,
    _episode,
    _flag,
    _int,
    _job,
    _json_object,
    _last_line,
    _new_job_id,
    _prompt,
    _text,
    stats_to_json,
)

if TYPE_CHECKING:
    import os


__all__ = [
    "APPLICATION_ID",
    "BLOCKING_PROMPT_KINDS",
    "EPISODE_STATUSES",
    "JOB_ACTIVE",
    "JOB_FINAL",
    "JOB_STATUSES",
    "LABEL_SOURCES",
    "PROMPT_KINDS",
    "SCHEMA_VERSION",
    "EpisodeRow",
    "JobProgress",
    "JobRow",
    "LabelChange",
    "PromptAlreadyAnswered",
    "PromptClosed",
    "PromptRow",
    "PromptWithdrawn",
    "SchemaVersionError",
    "StateError",
    "Store",
    "StoreError",
    "UnknownEpisodeError",
    "UnknownJobError",
    "UnknownPromptError",
    "stats_to_json",
]

SCHEMA_VERSION = 1
# PRAGMA application_id of a dexdash store ("dexd"), so a foreign SQLite file is recognised.
APPLICATION_ID = 0x64657864


def _sql_list(values: Sequence[str]) -> str:
    """`('a', 'b')` for `IN` clauses over this module's own constants (never user input)."""
    return "(" + ", ".join(f"'{v}'" for v in values) + ")"


_SCHEMA = (
    f"""CREATE TABLE jobs (
        seq INTEGER PRIMARY KEY,
        id TEXT NOT NULL UNIQUE,
        spec TEXT NOT NULL,
        status TEXT NOT NULL CHECK (status IN {_sql_list(JOB_STATUSES)}),
        priority INTEGER NOT NULL,
        real INTEGER NOT NULL CHECK (real IN (0, 1)),
        n_episodes INTEGER NOT NULL CHECK (n_episodes >= 1),
        workers INTEGER CHECK (workers IS NULL OR workers >= 1),
        created_at REAL NOT NULL,
        started_at REAL,
        finished_at REAL,
        error TEXT,
        last_served INTEGER NOT NULL DEFAULT 0
    )""",
    "CREATE INDEX jobs_by_status ON jobs (status, priority)",
    f"""CREATE TABLE episodes (
        job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
        episode_index INTEGER NOT NULL CHECK (episode_index >= 0),
        seed INTEGER NOT NULL,
        status TEXT NOT NULL CHECK (status IN {_sql_list(EPISODE_STATUSES)}),
        stats TEXT,
        success INTEGER CHECK (success IN (0, 1)),
        label INTEGER CHECK (label IN (0, 1)),
        label_source TEXT CHECK (label_source IN {_sql_list(LABEL_SOURCES)}),
        label_history TEXT NOT NULL DEFAULT '[]',
        worker TEXT,
        artifacts TEXT NOT NULL DEFAULT '{{}}',
        error TEXT,
        attempts INTEGER NOT NULL DEFAULT 0,
        started_at REAL,
        finished_at REAL,
        PRIMARY KEY (job_id, episode_index)
    )""",
    "CREATE INDEX episodes_by_status ON episodes (job_id, status)",
    f"""CREATE TABLE prompts (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
        episode_index INTEGER,
        kind TEXT NOT NULL CHECK (kind IN {_sql_list(PROMPT_KINDS)}),
        created_at REAL NOT NULL,
        answer TEXT,
        answered_at REAL,
        answered_by TEXT,
        withdrawn_at REAL,
        FOREIGN KEY (job_id, episode_index) REFERENCES episodes (job_id, episode_index)
    )""",
    "CREATE INDEX prompts_pending ON prompts (job_id) "
    "WHERE answered_at IS NULL AND withdrawn_at IS NULL",
)


# --- the store ---------------------------------------------------------------------------


class Store:
    """Jobs, episodes and prompts in the SQLite file at `path` (created if missing).

    Safe to share between the threads of a process (each thread uses its own connection,
    opened on first use) and to open from several processes at once. Connections of threads
    that have ended are closed when a new thread connects; `close()` closes all of them.
    """

    def __init__(self, path: str | os.PathLike[str], *, busy_timeout_s: float = 10.0) -> None:
        if str(path) in ("", ":memory:") or str(path).startswith("file:"):
            raise ValueError(
                f"path must be a database file (the store is shared by connections and "
                f"processes); got {str(path)!r}"
            )
        if not (isinstance(busy_timeout_s, int | float) and busy_timeout_s >= 0):
            raise ValueError(f"busy_timeout_s must be seconds >= 0; got {busy_timeout_s!r}")
        self.path = Path(path)
        self._busy_timeout_s = float(busy_timeout_s)
        self._local = threading.local()
        self._lock = threading.Lock()
        self._connections: list[tuple[threading.Thread, sqlite3.Connection]] = []
        self._closed = False
        try:
            self._open_schema()
        except BaseException:
            self.close()
            raise

    def __repr__(self) -> str:
        return f"Store({str(self.path)!r})"

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close every connection; the store cannot be used afterwards. Idempotent."""
        with self._lock:
            self._closed = True
            connections, self._connections = self._connections, []
        for _, conn in connections:
            conn.close()

    # -- connections and transactions

    def _conn(self) -> sqlite3.Connection:
        if self._closed:
            raise StoreError(f"the store at {self.path} is closed")
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            return conn
        with self._lock:
            if self._closed:
                raise StoreError(f"the store at {self.path} is closed")
            alive = []
            for thread, other in self._connections:
                if thread.is_alive():
                    alive.append((thread, other))
                else:
                    other.close()
            conn = self._connect()
            alive.append((threading.current_thread(), conn))
            self._connections = alive
        self._local.conn = conn
        return conn

    def _connect(self) -> sqlite3.Connection:
        conn = None
        try:
            # isolation_level=None: no implicit transactions; every write says BEGIN IMMEDIATE.
            # check_same_thread=False only so that close() may close other threads'
            # connections; each is used by the thread that opened it.
            conn = sqlite3.connect(
                self.path,
                timeout=self._busy_timeout_s,
                isolation_level=None,
                check_same_thread=False,
            )
            conn.row_factory = sqlite3.Row
            conn.execute(f"PRAGMA busy_timeout = {int(self._busy_timeout_s * 1000)}")
            conn.execute("PRAGMA foreign_keys = ON")
            # A completed episode must survive a power cut, not only a killed process.
            conn.execute("PRAGMA synchronous = FULL")
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            raise StoreError(f"cannot open {self.path} as a dexdash store: {exc}") from exc
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction, holding the database's write lock from its first statement
        (so read-then-update is atomic across processes); rolled back on any exception."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """One read transaction: its statements see a single snapshot."""
        conn = self._conn()
        conn.execute("BEGIN")
        try:
            yield conn
        finally:
            if conn.in_transaction:
                conn.execute("ROLLBACK")

    def _open_schema(self) -> None:
        conn = self._conn()
        try:
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"cannot open {self.path} as a dexdash store: {exc}") from exc
        if str(mode).lower() != "wal":
            raise StoreError(
                f"{self.path}: SQLite would not use WAL mode (journal_mode is {mode}); "
                "the store needs a file on a local file system"
            )
        with self._write() as c:
            version = c.execute("PRAGMA user_version").fetchone()[0]
            app_id = c.execute("PRAGMA application_id").fetchone()[0]
            tables = [
                r[0]
                for r in c.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table' "
                    "AND name NOT LIKE 'sqlite_%' ORDER BY name"
                )
            ]
            if version == 0 and app_id == 0 and not tables:
                for statement in _SCHEMA:
                    c.execute(statement)
                c.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                return
            if app_id != APPLICATION_ID:
                raise StoreError(
                    f"{self.path} is an SQLite database but not a dexdash store "
                    f"(application_id {app_id}, tables: {', '.join(tables) or 'none'})"
                )
            if version != SCHEMA_VERSION:
                raise SchemaVersionError(
                    f"{self.path} has store schema version {version}; this dexdash reads "
                    f"version {SCHEMA_VERSION} only"
                    + (" (it was written by a newer dexdash)" if version > SCHEMA_VERSION else "")
                )

    # -- lookups inside a transaction

    def _get_job(self, conn: sqlite3.Connection, job_id: object) -> JobRow:
        row = None
        if isinstance(job_id, str):
            row = conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise UnknownJobError(job_id)
        return _job(row)

    def _get_episode(self, conn: sqlite3.Connection, job_id: object, index: object) -> EpisodeRow:
        job = self._get_job(conn, job_id)
        row = None
        if isinstance(index, int) and not isinstance(index, bool):
            row = conn.execute(
                "SELECT * FROM episodes WHERE job_id = ? AND episode_index = ?",
                (job.id, index),
            ).fetchone()
        if row is None:
            raise UnknownEpisodeError(job.id, index, job.n_episodes)
        return _episode(row)

    def _get_prompt(self, conn: sqlite3.Connection, prompt_id: object) -> PromptRow:
        row = None
        if isinstance(prompt_id, int) and not isinstance(prompt_id, bool):
            row = conn.execute("SELECT * FROM prompts WHERE id = ?", (prompt_id,)).fetchone()
        if row is None:
            raise UnknownPromptError(prompt_id)
        return _prompt(row)

    def _counts(self, conn: sqlite3.Connection, job_id: str) -> dict[str, int]:
        rows = conn.execute(
            "SELECT status, COUNT(*) FROM episodes WHERE job_id = ? GROUP BY status", (job_id,)
        )
        counts = dict.fromkeys(EPISODE_STATUSES, 0)
        counts.update({status: n for status, n in rows})
        return counts

    # -- job state changes inside a transaction

    def _withdraw(
        self, conn: sqlite3.Connection, job_id: str, now: float, episode_index: int | None = None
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

    def _finish(
        self, conn: sqlite3.Connection, job_id: str, status: str, error: str | None, now: float
    ) -> None:
        conn.execute(
            "UPDATE episodes SET status = 'cancelled', finished_at = ? "
            "WHERE job_id = ? AND status = 'queued'",
            (now, job_id),
        )
        conn.execute(
            "UPDATE jobs SET status = ?, error = ?, finished_at = ? WHERE id = ?",
            (status, error, now, job_id),
        )
        self._withdraw(conn, job_id, now)

    def _settle(self, conn: sqlite3.Connection, job_id: str, now: float) -> None:
        """Bring an unfinished job's status in line with its episodes and prompts."""
        job = self._get_job(conn, job_id)
        if job.finished:
            return
        counts = self._counts(conn, job_id)
        if counts["queued"] + counts["running"] == 0:
            if counts["failed"]:
                first = conn.execute(
                    "SELECT episode_index, error FROM episodes WHERE job_id = ? "
                    "AND status = 'failed' ORDER BY episode_index LIMIT 1",
                    (job_id,),
                ).fetchone()
                error = (
                    f"{counts['failed']} of {job.n_episodes} episodes failed; episode "
                    f"{first['episode_index']}: {_last_line(first['error'])}"
                )
                self._finish(conn, job_id, "failed", error, now)
            else:
                self._finish(conn, job_id, "completed", None, now)
            return
        blocked = conn.execute(
            "SELECT 1 FROM prompts WHERE job_id = ? AND answered_at IS NULL "
            f"AND withdrawn_at IS NULL AND kind IN {_sql_list(BLOCKING_PROMPT_KINDS)} LIMIT 1",
            (job_id,),
        ).fetchone()
        if blocked:
            status = "awaiting_operator"
        else:
            status = "queued" if job.started_at is None else "running"
        if status != job.status:
            conn.execute("UPDATE jobs SET status = ? WHERE id = ?", (status, job_id))

    # -- jobs

    def create_job(
        self,
        spec: Mapping[str, Any],
        *,
        n_episodes: int,
        seeds: Sequence[int],
        priority: int = 0,
        real: bool = False,
        workers: int | None = None,
    ) -> JobRow:
        """Store a queued job and its `n_episodes` queued episodes (episode i runs with
        `seeds[i]`) in one transaction. Higher `priority` runs first. A `real` job holds the
        robot: its episodes run one at a time, in order. `workers` caps how many episodes of
        the job run at once (None: as many as the pool has; a real job runs one)."""
        spec_json = _json_object("spec", spec)
        n_episodes = _int("n_episodes", n_episodes, low=1)
        if isinstance(seeds, str | bytes | Mapping) or not isinstance(seeds, Iterable):
            raise ValueError(f"seeds must be a sequence of ints, one per episode; got {seeds!r}")
        seed_list = [_int(f"seeds[{i}]", s, low=0, high=_MAX_SEED) for i, s in enumerate(seeds)]
        if len(seed_list) != n_episodes:
            raise ValueError(
                f"seeds has {len(seed_list)} entries but n_episodes is {n_episodes}; "
                "give one seed per episode"
            )
        priority = _int("priority", priority)
        real = bool(_flag("real", real))
        if workers is not None:
            workers = _int("workers", workers, low=1)
            if real and workers != 1:
                raise ValueError(
                    f"workers must be 1 or None for a real-robot job (it holds the robot and "
                    f"runs one episode at a time); got {workers}"
                )
        now = time.time()
        for _ in range(8):
            job_id = _new_job_id()
            try:
                with self._write() as conn:
                    conn.execute(
                        "INSERT INTO jobs (id, spec, status, priority, real, n_episodes, "
                        "workers, created_at) VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                        (job_id, spec_json, priority, int(real), n_episodes, workers, now),
                    )
                    conn.executemany(
                        "INSERT INTO episodes (job_id, episode_index, seed, status) "
                        "VALUES (?, ?, ?, 'queued')",
                        [(job_id, i, seed) for i, seed in enumerate(seed_list)],
                    )
                    return self._get_job(conn, job_id)
            except sqlite3.IntegrityError as exc:
                if "jobs.id" not in str(exc):
                    raise
        raise StoreError("could not draw an unused job id in 8 tries")  # pragma: no cover

    def get_job(self, job_id: str) -> JobRow:
        with self._read() as conn:
            return self._get_job(conn, job_id)

    def list_jobs(
        self, status: str | None = None, *, limit: int = 50, offset: int = 0
    ) -> list[JobRow]:
        """Jobs, newest first, optionally only those with `status`."""
        where, params = self._status_filter(status)
        limit = _int("limit", limit, low=1)
        offset = _int("offset", offset, low=0)
        with self._read() as conn:
            rows = conn.execute(
                f"SELECT * FROM jobs{where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                (*params, limit, offset),
            )
            return [_job(r) for r in rows]

    def count_jobs(self, status: str | None = None) -> int:
        where, params = self._status_filter(status)
        with self._read() as conn:
            return conn.execute(f"SELECT COUNT(*) FROM jobs{where}", params).fetchone()[0]

    @staticmethod
    def _status_filter(status: str | None) -> tuple[str, tuple[str, ...]]:
        if status is None:
            return "", ()
        return " WHERE status = ?", (_choice("job status", status, JOB_STATUSES),)

    def set_job_status(self, job_id: str, status: str, *, error: str | None = None) -> JobRow:
        """Move the job to `status` if its current status allows it (see `_JOB_TRANSITIONS`:
        completed, failed and cancelled are final). `failed` needs an `error` saying why;
        `cancelled` may carry one. A final status cancels the queued episodes, withdraws
        pending prompts and makes `is_cancelled` true for the running ones. `completed` is
        accepted only once no episode is queued or running (it then happens by itself).
        `running` and `awaiting_operator` also follow claims and prompts automatically, so an
        explicit one lasts until the next such change."""
        status = _choice("job status", status, JOB_STATUSES)
        if status == "failed":
            error = _text("error", error)
        elif status == "cancelled":
            error = None if error is None else _text("error", error)
        elif error is not None:
            raise ValueError(
                f"error is recorded only with status failed or cancelled; got error={error!r} "
                f"with status {status!r}"
            )
        now = time.time()
        with self._write() as conn:
            job = self._get_job(conn, job_id)
            if status == job.status and not job.finished:
                return job
            allowed = _JOB_TRANSITIONS[job.status]
            if status not in allowed:
                can = f"it can go to {', '.join(allowed)}" if allowed else "that is final"
                raise StateError(f"job {job.id!r} is {job.status} ({can}); got {status!r}")
            if status == "completed":
                counts = self._counts(conn, job.id)
                if counts["queued"] or counts["running"]:
                    raise StateError(
                        f"job {job.id!r} still has {counts['queued']} queued and "
                        f"{counts['running']} running episodes; it completes by itself when "
                        "the last one finishes"
                    )
            if status in JOB_FINAL:
                self._finish(conn, job.id, status, error, now)
            else:
                conn.execute(
                    "UPDATE jobs SET status = ?, started_at = COALESCE(started_at, ?) WHERE id = ?",
                    (status, now, job.id),
                )
            return self._get_job(conn, job.id)

    def cancel_job(self, job_id: str) -> JobRow:
        """Cancel the job now: queued episodes are cancelled, pending prompts withdrawn, and
        `is_cancelled` turns true so running episodes stop (what they still report is kept).
        Cancelling a cancelled job changes nothing; a completed or failed one is a StateError."""
        now = time.time()
        with self._write() as conn:
            job = self._get_job(conn, job_id)
            if job.status == "cancelled":
                return job
            if job.finished:
                raise StateError(f"job {job.id!r} is already {job.status}; nothing to cancel")
            self._finish(conn, job.id, "cancelled", None, now)
            return self._get_job(conn, job.id)

    def is_cancelled(self, job_id: str) -> bool:
        """Whether running episodes of the job should stop: it was cancelled or has failed
        (any final status)."""
        return self.get_job(job_id).finished

    def refresh_job_status(self, job_id: str) -> JobRow:
        """Recompute an unfinished job's status from its episodes and prompts (every change
        in this store already does this; useful after a crash or for a repair)."""
        with self._write() as conn:
            self._settle(conn, self._get_job(conn, job_id).id, time.time())
            return self._get_job(conn, job_id)

    # -- episodes

    def episodes(self, job_id: str, *, status: str | None = None) -> list[EpisodeRow]:
        """The job's episodes in index order, optionally only those with `status`."""
        sql, params = "SELECT * FROM episodes WHERE job_id = ?", (job_id,)
        if status is not None:
            sql += " AND status = ?"
            params += (_choice("episode status", status, EPISODE_STATUSES),)
        with self._read() as conn:
            self._get_job(conn, job_id)
            return [_episode(r) for r in conn.execute(sql + " ORDER BY episode_index", params)]

    def get_episode(self, job_id: str, index: int) -> EpisodeRow:
        with self._read() as conn:
            return self._get_episode(conn, job_id, index)

    def job_progress(self, job_id: str) -> JobProgress:
        progress = self.jobs_progress([job_id]).get(job_id)
        if progress is None:
            raise UnknownJobError(job_id)
        return progress

    def jobs_progress(self, job_ids: Sequence[str]) -> dict[str, JobProgress]:
        """The progress of many jobs in one read (a page of the job list); unknown ids are
        left out."""
        ids = list(dict.fromkeys(str(i) for i in job_ids))
        sizes: dict[str, int] = {}
        counts: dict[str, dict[str, int]] = {}
        successes: dict[str, int] = {}
        with self._read() as conn:
            for start in range(0, len(ids), 500):  # SQLite's bound-parameter limit
                chunk = ids[start : start + 500]
                marks = ", ".join("?" for _ in chunk)
                for job_id, n in conn.execute(
                    f"SELECT id, n_episodes FROM jobs WHERE id IN ({marks})", chunk
                ):
                    sizes[job_id] = n
                    counts[job_id] = dict.fromkeys(EPISODE_STATUSES, 0)
                    successes[job_id] = 0
                rows = conn.execute(
                    "SELECT job_id, status, COUNT(*), SUM(status = 'completed' AND "
                    f"COALESCE(label, success) = 1) FROM episodes WHERE job_id IN ({marks}) "
                    "GROUP BY job_id, status",
                    chunk,
                )
                for job_id, status, n, won in rows:
                    counts[job_id][status] = n
                    successes[job_id] += won or 0
        return {
            job_id: JobProgress(n_episodes=n, successes=successes[job_id], **counts[job_id])
            for job_id, n in sizes.items()
        }

    def claim_next_episode(self, worker: str, *, job_id: str | None = None) -> EpisodeRow | None:
        """Atomically take the next episode to run for `worker` (None when nothing is
        runnable); it comes back `running` with `attempts` + 1.

        Among unfinished jobs with queued episodes (only `job_id` when given): higher
        priority first; then the job with the fewest running episodes; then the one served
        least recently (round-robin, so a small job is not starved by a large one); then the
        oldest. Its lowest-index queued episode is taken. A job at its `workers` cap is
        skipped. Real-robot jobs share one robot: the real job that has started holds it
        until it finishes, and runs one episode at a time, in index order.
        """
        worker = _text("worker", worker)
        now = time.time()
        with self._write() as conn:
            if job_id is not None:
                self._get_job(conn, job_id)
            holder = conn.execute(
                f"SELECT id FROM jobs WHERE real = 1 AND status IN {_sql_list(JOB_ACTIVE)} "
                "AND started_at IS NOT NULL ORDER BY started_at, seq LIMIT 1"
            ).fetchone()
            candidates = conn.execute(
                "SELECT j.id, j.real, j.workers, (SELECT COUNT(*) FROM episodes e "
                "WHERE e.job_id = j.id AND e.status = 'running') AS n_running "
                f"FROM jobs j WHERE j.status IN {_sql_list(JOB_ACTIVE)} AND EXISTS (SELECT 1 FROM "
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
            self._settle(conn, job["id"], now)
            return self._get_episode(conn, job["id"], index)

    def _running(
        self, conn: sqlite3.Connection, job_id: str, index: int, worker: str | None, what: str
    ) -> EpisodeRow:
        episode = self._get_episode(conn, job_id, index)
        if episode.status != "running":
            raise StateError(
                f"episode {index} of job {job_id!r} is {episode.status}; only a running "
                f"episode can be {what}"
            )
        if worker is not None and episode.worker != worker:
            raise StateError(
                f"episode {index} of job {job_id!r} is running on worker {episode.worker!r}, "
                f"not {worker!r} (a stale claim: it was re-queued and claimed again)"
            )
        return episode

    def complete_episode(
        self,
        job_id: str,
        index: int,
        *,
        worker: str,
        stats: Mapping[str, Any],
        success: bool | None,
        label_source: str,
        artifacts: Mapping[str, str] | None = None,
        labelled_by: str | None = None,
        labelled_at: float | None = None,
    ) -> EpisodeRow:
        """Record a finished episode claimed by `worker`: its `stats` (see `stats_to_json`),
        `success` as judged by `label_source` ("auto": the env; "operator": the operator's
        label, by `labelled_by`, default the worker, at `labelled_at`, default now) and its
        artifact paths. The verdict opens the label history. The job finishes when this was
        its last episode."""
        worker = _text("worker", worker)
        stats_json = _json_object("stats", stats)
        success = _flag("success", success, optional=True)
        label_source = _choice("label source", label_source, LABEL_SOURCES)
        if label_source == "operator" and success is None:
            raise ValueError("success must be True or False when the operator labelled it")
        artifacts_json = _artifacts(artifacts)
        by = worker if labelled_by is None else _text("labelled_by", labelled_by)
        now = time.time()
        at = now if labelled_at is None else float(labelled_at)
        history = []
        if success is not None:
            history.append({"label": success, "source": label_source, "by": by, "at": at})
        with self._write() as conn:
            self._running(conn, job_id, index, worker, "completed")
            conn.execute(
                "UPDATE episodes SET status = 'completed', stats = ?, success = ?, label = ?, "
                "label_source = ?, label_history = ?, artifacts = ?, error = NULL, "
                "finished_at = ? WHERE job_id = ? AND episode_index = ?",
                (
                    stats_json,
                    success,
                    success if label_source == "operator" else None,
                    None if success is None else label_source,
                    json.dumps(history),
                    artifacts_json,
                    now,
                    job_id,
                    index,
                ),
            )
            self._withdraw(conn, job_id, now, index)
            self._settle(conn, job_id, now)
            return self._get_episode(conn, job_id, index)

    def fail_episode(
        self,
        job_id: str,
        index: int,
        *,
        error: str,
        retry: bool,
        max_attempts: int = 3,
        worker: str | None = None,
    ) -> EpisodeRow:
        """Record that a running episode did not finish, with `error` (a traceback, or why
        the worker died). With `retry` and fewer than `max_attempts` attempts it is queued
        again (keeping the error); otherwise it is failed. An episode of a cancelled or failed
        job becomes cancelled. `worker`, when given, must be the one that claimed it."""
        error = _text("error", error)
        retry = bool(_flag("retry", retry))
        max_attempts = _int("max_attempts", max_attempts, low=1)
        worker = None if worker is None else _text("worker", worker)
        now = time.time()
        with self._write() as conn:
            episode = self._running(conn, job_id, index, worker, "failed")
            if self._get_job(conn, job_id).finished:
                status = "cancelled"
            elif retry and episode.attempts < max_attempts:
                status = "queued"
            else:
                status = "failed"
            conn.execute(
                "UPDATE episodes SET status = ?, error = ?, "
                "worker = CASE WHEN ? = 'queued' THEN NULL ELSE worker END, "
                "started_at = CASE WHEN ? = 'queued' THEN NULL ELSE started_at END, "
                "finished_at = CASE WHEN ? = 'queued' THEN NULL ELSE ? END "
                "WHERE job_id = ? AND episode_index = ?",
                (status, error, status, status, status, now, job_id, index),
            )
            self._withdraw(conn, job_id, now, index)
            self._settle(conn, job_id, now)
            return self._get_episode(conn, job_id, index)

    def requeue_running(self, worker: str | None = None) -> list[EpisodeRow]:
        """Put every running episode (only `worker`'s when given) back in the queue, after a
        crash or restart; completed episodes are untouched. Episodes of finished jobs become
        cancelled instead. The attempt that was cut short still counts in `attempts`.
        Returns the episodes changed."""
        worker = None if worker is None else _text("worker", worker)
        now = time.time()
        with self._write() as conn:
            rows = conn.execute(
                "SELECT e.job_id, e.episode_index, e.worker, j.status AS job_status "
                "FROM episodes e JOIN jobs j ON j.id = e.job_id "
                "WHERE e.status = 'running' AND (? IS NULL OR e.worker = ?) "
                "ORDER BY j.seq, e.episode_index",
                (worker, worker),
            ).fetchall()
            for r in rows:
                final = r["job_status"] in JOB_FINAL
                conn.execute(
                    "UPDATE episodes SET status = ?, error = ?, worker = NULL, "
                    "started_at = CASE WHEN ? THEN started_at END, finished_at = ? "
                    "WHERE job_id = ? AND episode_index = ?",
                    (
                        "cancelled" if final else "queued",
                        f"interrupted: worker {r['worker']!r} stopped before the episode ended",
                        final,
                        now if final else None,
                        r["job_id"],
                        r["episode_index"],
                    ),
                )
                self._withdraw(conn, r["job_id"], now, r["episode_index"])
            for job_id in dict.fromkeys(r["job_id"] for r in rows):
                self._settle(conn, job_id, now)
            return [self._get_episode(conn, r["job_id"], r["episode_index"]) for r in rows]

    def set_label(
        self, job_id: str, index: int, success: bool, *, by: str, source: str = "operator"
    ) -> EpisodeRow:
        """Label (or relabel) a completed episode's success; the change is appended to its
        label history with `by` and the time, and `success` keeps the episode's own verdict."""
        success = bool(_flag("success", success))
        by = _text("by", by)
        source = _choice("label source", source, LABEL_SOURCES)
        now = time.time()
        with self._write() as conn:
            episode = self._get_episode(conn, job_id, index)
            if episode.status != "completed":
                raise StateError(
                    f"episode {index} of job {job_id!r} is {episode.status}; only completed "
                    "episodes can be labelled"
                )
            history = [asdict(c) for c in episode.label_history]
            history.append({"label": success, "source": source, "by": by, "at": now})
            conn.execute(
                "UPDATE episodes SET label = ?, label_source = ?, label_history = ? "
                "WHERE job_id = ? AND episode_index = ?",
                (success, source, json.dumps(history), job_id, index),
            )
            return self._get_episode(conn, job_id, index)

    # -- prompts

    def open_prompt(self, job_id: str, kind: str, episode_index: int | None = None) -> PromptRow:
        """Ask the operator (`kind`: ready, stop, label or confirm), about `episode_index` or
        the job as a whole. While a ready, label or confirm prompt is pending the job is
        `awaiting_operator`. If the same question is already pending it is returned."""
        kind = _choice("prompt kind", kind, PROMPT_KINDS)
        now = time.time()
        with self._write() as conn:
            job = self._get_job(conn, job_id)
            if episode_index is not None:
                self._get_episode(conn, job.id, episode_index)
            if job.finished:
                raise StateError(f"job {job.id!r} is {job.status}; it asks nothing more")
            row = conn.execute(
                "SELECT * FROM prompts WHERE job_id = ? AND kind = ? AND episode_index IS ? "
                "AND answered_at IS NULL AND withdrawn_at IS NULL",
                (job.id, kind, episode_index),
            ).fetchone()
            if row is not None:
                return _prompt(row)
            cursor = conn.execute(
                "INSERT INTO prompts (job_id, episode_index, kind, created_at) VALUES (?, ?, ?, ?)",
                (job.id, episode_index, kind, now),
            )
            self._settle(conn, job.id, now)
            return self._get_prompt(conn, cursor.lastrowid)

    def get_prompt(self, prompt_id: int) -> PromptRow:
        with self._read() as conn:
            return self._get_prompt(conn, prompt_id)

    def pending_prompt(self, job_id: str, kind: str | None = None) -> PromptRow | None:
        """The job's newest unanswered prompt (of `kind` when given), or None."""
        if kind is not None:
            kind = _choice("prompt kind", kind, PROMPT_KINDS)
        with self._read() as conn:
            self._get_job(conn, job_id)
            row = conn.execute(
                "SELECT * FROM prompts WHERE job_id = ? AND answered_at IS NULL "
                "AND withdrawn_at IS NULL AND (? IS NULL OR kind = ?) ORDER BY id DESC LIMIT 1",
                (job_id, kind, kind),
            ).fetchone()
            return None if row is None else _prompt(row)

    def prompts(self, job_id: str) -> list[PromptRow]:
        """Every prompt of the job, oldest first."""
        with self._read() as conn:
            self._get_job(conn, job_id)
            rows = conn.execute("SELECT * FROM prompts WHERE job_id = ? ORDER BY id", (job_id,))
            return [_prompt(r) for r in rows]

    def answer_prompt(self, prompt_id: int, answer: Any, *, by: str) -> PromptRow:
        """Record `by`'s answer (any JSON value). The first answer wins: a prompt already
        answered raises `PromptAlreadyAnswered` carrying the recorded answer, a withdrawn one
        `PromptWithdrawn`."""
        answer_json = _dumps("answer", answer)
        by = _text("by", by)
        now = time.time()
        with self._write() as conn:
            cursor = conn.execute(
                "UPDATE prompts SET answer = ?, answered_at = ?, answered_by = ? "
                "WHERE id = ? AND answered_at IS NULL AND withdrawn_at IS NULL",
                (answer_json, now, by, prompt_id),
            )
            prompt = self._get_prompt(conn, prompt_id)
            if cursor.rowcount == 0:
                if prompt.withdrawn_at is not None:
                    raise PromptWithdrawn(prompt)
                raise PromptAlreadyAnswered(prompt)
            self._settle(conn, prompt.job_id, now)
            return prompt

    def withdraw_prompt(self, prompt_id: int) -> PromptRow:
        """Stop waiting for an answer (e.g. the episode's stop prompt when it ends); a prompt
        already answered or withdrawn is returned unchanged."""
        now = time.time()
        with self._write() as conn:
            conn.execute(
                "UPDATE prompts SET withdrawn_at = ? "
                "WHERE id = ? AND answered_at IS NULL AND withdrawn_at IS NULL",
                (now, prompt_id),
            )
            prompt = self._get_prompt(conn, prompt_id)
            self._settle(conn, prompt.job_id, now)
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
            prompt = self.get_prompt(prompt_id)
            if not prompt.pending:
                return prompt
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            time.sleep(min(poll_s, remaining))
