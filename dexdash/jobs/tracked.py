"""What the server's experiment trackers have logged (`dexdash serve --log_to`), kept in the
store so that a restart neither logs a job again nor forgets one still waiting for its
tracker (`store.tracked`).

An item (a job's id, or a robustness run's, `dexdash.api.tracking`) is taken for a
destination once it ends, and marked logged when the destination has it; an item taken
and not logged is pending, and is tried again after a restart.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dexdash.jobs.db import Database

__all__ = ["TrackedItems"]


def _exists(conn: sqlite3.Connection) -> bool:
    found = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'tracked'")
    return found.fetchone() is not None


class TrackedItems:
    """The tracked table of the store `db`, by destination (`"tensorboard:DIR"`)."""

    def __init__(self, db: Database) -> None:
        self._db = db

    def take(self, destination: str, items: Iterable[str]) -> list[str]:
        """Record `items` as to be logged to `destination`; those not taken before, in the
        order given."""
        now = time.time()
        taken = []
        with self._db.write() as conn:
            for item in items:
                added = conn.execute(
                    "INSERT OR IGNORE INTO tracked (destination, item, taken_at) VALUES (?, ?, ?)",
                    (destination, item, now),
                )
                if added.rowcount:
                    taken.append(item)
        return taken

    def logged(self, destination: str, item: str) -> None:
        """Mark `item` logged to `destination`."""
        with self._db.write() as conn:
            conn.execute(
                "UPDATE tracked SET logged_at = ? WHERE destination = ? AND item = ?",
                (time.time(), destination, item),
            )

    def pending(self, destination: str) -> list[str]:
        """The items taken for `destination` and not logged there, oldest first."""
        with self._db.read() as conn:
            if not _exists(conn):
                return []
            rows = conn.execute(
                "SELECT item FROM tracked WHERE destination = ? AND logged_at IS NULL "
                "ORDER BY taken_at, item",
                (destination,),
            ).fetchall()
        return [row[0] for row in rows]
