"""`store.tracked`: what the server's trackers took and logged, by destination; a version 4
store gains the table when opened, and reads as holding nothing before."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from dexdash.jobs import SCHEMA_VERSION
from dexdash.jobs.store import Store


def test_an_item_is_taken_once_and_pending_until_logged(tmp_path: Path):
    with Store(tmp_path / "s.db") as store:
        tracked = store.tracked
        assert tracked.take("tensorboard:a", ["j1", "j2"]) == ["j1", "j2"]
        assert tracked.take("tensorboard:a", ["j2", "j3"]) == ["j3"]  # j2 was taken
        assert tracked.take("mlflow:b", ["j2"]) == ["j2"]  # each destination its own
        tracked.logged("tensorboard:a", "j2")
        assert tracked.pending("tensorboard:a") == ["j1", "j3"]
        assert tracked.pending("mlflow:b") == ["j2"]
    with Store(tmp_path / "s.db") as reopened:
        assert reopened.tracked.pending("tensorboard:a") == ["j1", "j3"]


def test_a_version_4_store_gains_the_table(tmp_path: Path):
    path = tmp_path / "old.db"
    Store(path).close()
    conn = sqlite3.connect(path)
    conn.execute("DROP TABLE tracked")
    conn.execute("ALTER TABLE duels DROP COLUMN cancelled_at")  # version 6's
    conn.execute("PRAGMA user_version = 4")
    conn.commit()
    conn.close()
    with Store(path, read_only=True) as old:
        assert old.tracked.pending("tensorboard:a") == []
    with Store(path) as store:
        assert store.tracked.take("tensorboard:a", ["j1"]) == ["j1"]
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 6
    conn.close()
