"""The SQLite file of the job store: its schema, its connections and its transactions.

`Database(path)` opens (or creates) the file in WAL mode with foreign keys on and a busy
timeout, so several threads of one process and several processes can use it at once. Each
thread gets its own connection (SQLite serialises writers across connections; readers never
wait for a writer in WAL), so the same locking path serves threads and processes alike.
Every write is one `BEGIN IMMEDIATE` transaction (`_write`): claiming an episode or answering
a prompt is atomic across processes. A write that finds the disk full raises
`dexdash.io.disk.DiskFullError` (rolled back, nothing half-recorded). `Database(path,
read_only=True)` opens a store that cannot be written, on a disk too full even to open it
for writing: it reads the file as it is, and every write raises `DiskFullError`.
`dexdash.jobs.store.Store` is the database with its rules; nothing outside the
`dexdash.jobs` package runs SQL on it.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.closing import Closing
from dexdash.io import faults
from dexdash.io.disk import DiskFullError, free_mb, is_disk_full_at
from dexdash.jobs.errors import SchemaVersionError, StoreError
from dexdash.jobs.records import EPISODE_STATUSES, JOB_STATUSES, LABEL_SOURCES, PROMPT_KINDS

if TYPE_CHECKING:
    import os

__all__ = ["APPLICATION_ID", "SCHEMA_VERSION", "Database", "sql_list"]

SCHEMA_VERSION = 6
# PRAGMA application_id of a dexdash store ("dexd"), so a foreign SQLite file is recognised.
APPLICATION_ID = 0x64657864


def sql_list(values: Sequence[str]) -> str:
    """`('a', 'b')` for `IN` clauses over this module's own constants (never user input)."""
    return "(" + ", ".join(f"'{v}'" for v in values) + ")"


SCHEMA = (
    f"""CREATE TABLE jobs (
        seq INTEGER PRIMARY KEY,
        id TEXT NOT NULL UNIQUE,
        spec TEXT NOT NULL,
        status TEXT NOT NULL CHECK (status IN {sql_list(JOB_STATUSES)}),
        priority INTEGER NOT NULL,
        real INTEGER NOT NULL CHECK (real IN (0, 1)),
        n_episodes INTEGER NOT NULL CHECK (n_episodes >= 1),
        workers INTEGER CHECK (workers IS NULL OR workers >= 1),
        created_at REAL NOT NULL,
        started_at REAL,
        finished_at REAL,
        error TEXT,
        last_served INTEGER NOT NULL DEFAULT 0,
        decision TEXT
    )""",
    "CREATE INDEX jobs_by_status ON jobs (status, priority)",
    f"""CREATE TABLE episodes (
        job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
        episode_index INTEGER NOT NULL CHECK (episode_index >= 0),
        seed INTEGER NOT NULL,
        status TEXT NOT NULL CHECK (status IN {sql_list(EPISODE_STATUSES)}),
        stats TEXT,
        success INTEGER CHECK (success IN (0, 1)),
        label INTEGER CHECK (label IN (0, 1)),
        label_source TEXT CHECK (label_source IN {sql_list(LABEL_SOURCES)}),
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
        kind TEXT NOT NULL CHECK (kind IN {sql_list(PROMPT_KINDS)}),
        created_at REAL NOT NULL,
        answer TEXT,
        answered_at REAL,
        answered_by TEXT,
        withdrawn_at REAL,
        FOREIGN KEY (job_id, episode_index) REFERENCES episodes (job_id, episode_index)
    )""",
    "CREATE INDEX prompts_pending ON prompts (job_id) "
    "WHERE answered_at IS NULL AND withdrawn_at IS NULL",
    _SWEEPS := """CREATE TABLE sweeps (
        seq INTEGER PRIMARY KEY,
        id TEXT NOT NULL UNIQUE,
        created_at REAL NOT NULL,
        points TEXT NOT NULL
    )""",
    _DUELS := """CREATE TABLE duels (
        seq INTEGER PRIMARY KEY,
        id TEXT NOT NULL UNIQUE,
        created_at REAL NOT NULL,
        agents TEXT NOT NULL,
        job_ids TEXT NOT NULL,
        orders TEXT NOT NULL,
        real INTEGER NOT NULL CHECK (real IN (0, 1)),
        answers TEXT NOT NULL DEFAULT '{}'
    )""",
    _DUELS_CANCELLED := "ALTER TABLE duels ADD COLUMN cancelled_at REAL",
    _ROBUSTNESS := """CREATE TABLE robustness (
        seq INTEGER PRIMARY KEY,
        id TEXT NOT NULL UNIQUE,
        created_at REAL NOT NULL,
        points TEXT NOT NULL
    )""",
    _TRACKED := """CREATE TABLE tracked (
        destination TEXT NOT NULL,
        item TEXT NOT NULL,
        taken_at REAL NOT NULL,
        logged_at REAL,
        PRIMARY KEY (destination, item)
    )""",
)
# What brings a store of version v to v + 1, in the transaction that opens it: a store
# written by an older dexdash is read as it is and gains what this one records.
MIGRATIONS = {
    # 2: an early-stopped job's decision (`jobs.decision`), and sweeps of several agents.
    1: ("ALTER TABLE jobs ADD COLUMN decision TEXT", _SWEEPS),
    # 3: blind A/B duels (`dexdash.jobs.duels`).
    2: (_DUELS,),
    # 4: robustness runs (a control and factor levels, `dexdash.jobs.robustness`).
    3: (_ROBUSTNESS,),
    # 5: what the server's trackers have logged (`dexdash.jobs.tracked`).
    4: (_TRACKED,),
    # 6: a duel at a robot cancelled while a pair still waited for its preference.
    5: (_DUELS_CANCELLED,),
}


def _schema_of(conn: sqlite3.Connection) -> tuple[int, int, list[str]]:
    """The file's schema version, application id and table names."""
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    app_id = conn.execute("PRAGMA application_id").fetchone()[0]
    tables = [
        r[0]
        for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' "
            "AND name NOT LIKE 'sqlite_%' ORDER BY name"
        )
    ]
    return version, app_id, tables


class Database(Closing):
    """The store's SQLite file at `path` (created if missing), with one connection per thread.

    Safe to share between the threads of a process (each thread uses its own connection,
    opened on first use) and to open from several processes at once. Connections of threads
    that have ended are closed when a new thread connects; `close()` closes all of them.
    With `read_only`, the file is only read (see the module docstring).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        busy_timeout_s: float = 10.0,
        read_only: bool = False,
    ) -> None:
        if str(path) in ("", ":memory:") or str(path).startswith("file:"):
            raise ValueError(
                f"path must be a database file (the store is shared by connections and "
                f"processes); got {str(path)!r}"
            )
        if not (isinstance(busy_timeout_s, int | float) and busy_timeout_s >= 0):
            raise ValueError(f"busy_timeout_s must be seconds >= 0; got {busy_timeout_s!r}")
        self.path = Path(path)
        self.read_only = bool(read_only)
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
        return f"{type(self).__name__}({str(self.path)!r})"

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
        if self.read_only:
            return self._connect_read_only()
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

    def _connect_read_only(self) -> sqlite3.Connection:
        """A connection that never writes. SQLite's read-only mode still needs the WAL index
        (`-shm`), which a full disk may not let it create; then, if the WAL holds nothing
        (the last server closed cleanly), the file is read as immutable."""
        base = self.path.resolve().as_uri()
        wal = self.path.with_name(self.path.name + "-wal")
        for query in ("mode=ro", "immutable=1"):
            if query == "immutable=1" and wal.exists() and wal.stat().st_size > 0:
                break  # its last changes are in the WAL: immutable would not see them
            conn = None
            try:
                conn = sqlite3.connect(
                    f"{base}?{query}",
                    uri=True,
                    timeout=self._busy_timeout_s,
                    isolation_level=None,
                    check_same_thread=False,
                )
                conn.row_factory = sqlite3.Row
                conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
                return conn
            except sqlite3.Error:
                if conn is not None:
                    conn.close()
        raise StoreError(
            f"cannot open {self.path} even to read it: its disk is full "
            f"({free_mb(self.path.parent):.0f} MB free) and its last changes are still in "
            f"{wal.name}; free some space and start again"
        )

    def _full(self, exc: BaseException) -> DiskFullError:
        return DiskFullError(
            f"the store {self.path} cannot record this: {exc} "
            f"({free_mb(self.path.parent):.0f} MB free on its disk)"
        )

    @contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction, holding the database's write lock from its first statement
        (so read-then-update is atomic across processes); rolled back on any exception. A
        full disk raises `DiskFullError`."""
        if self.read_only:
            raise DiskFullError(
                f"the store {self.path} is open read-only (its disk was too full to open it "
                "for writing); nothing can be recorded until there is space"
            )
        conn = self._conn()
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
                faults.check("store", self.path)
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    with contextlib.suppress(sqlite3.Error):
                        conn.execute("ROLLBACK")
                raise
        except sqlite3.Error as exc:
            if is_disk_full_at(exc, self.path.parent):
                raise self._full(exc) from exc
            raise

    @contextmanager
    def read(self) -> Iterator[sqlite3.Connection]:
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
        if self.read_only:
            with self.read() as c:
                version, app_id, tables = _schema_of(c)
            if version == 0 and app_id == 0 and not tables:
                raise StoreError(f"{self.path} holds no store yet, and it is opened read-only")
            self._check_schema(version, app_id, tables)
            return
        try:
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"cannot open {self.path} as a dexdash store: {exc}") from exc
        if str(mode).lower() != "wal":
            raise StoreError(
                f"{self.path}: SQLite would not use WAL mode (journal_mode is {mode}); "
                "the store needs a file on a local file system"
            )
        with self.write() as c:
            version, app_id, tables = _schema_of(c)
            if version == 0 and app_id == 0 and not tables:
                for statement in SCHEMA:
                    c.execute(statement)
                c.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                return
            self._check_schema(version, app_id, tables)
            for old in range(version, SCHEMA_VERSION):
                for statement in MIGRATIONS[old]:
                    c.execute(statement)
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def _check_schema(self, version: int, app_id: int, tables: list[str]) -> None:
        """A dexdash store of this version, or of an older one (migrated when opened for
        writing, read as it is when opened read-only)."""
        if app_id != APPLICATION_ID:
            raise StoreError(
                f"{self.path} is an SQLite database but not a dexdash store "
                f"(application_id {app_id}, tables: {', '.join(tables) or 'none'})"
            )
        if version != SCHEMA_VERSION and not (1 <= version < SCHEMA_VERSION):
            raise SchemaVersionError(
                f"{self.path} has store schema version {version}; this dexdash reads "
                f"versions 1 to {SCHEMA_VERSION}"
                + (" (it was written by a newer dexdash)" if version > SCHEMA_VERSION else "")
            )
