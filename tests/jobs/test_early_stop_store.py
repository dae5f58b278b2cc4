"""Early stopping in the store: decided in the transaction that records an episode, in
index order, against a target or another job; the schema migration that holds it."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from dexdash.jobs import SCHEMA_VERSION
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store

SPEC = {
    "agent": "demo",
    "algo_name": "bc",
    "n_rollouts": 30,
    "horizon": 10,
    "seed": 7,
    "env_args": {"env_name": "lift_box"},
}


@pytest.fixture
def store(tmp_path: Path):
    with Store(tmp_path / "store.db") as s:
        yield s


def _job(store: Store, n: int = 30, **early_stop: object) -> str:
    spec = {**SPEC, "early_stop": {"level": 0.05, **early_stop}}
    return store.create_job(new_job(spec, n_episodes=n, seeds=[1000 + i for i in range(n)])).id


def _run(store: Store, job_id: str, outcomes: list[bool], worker: str = "w") -> None:
    """Claim and complete the job's episodes in index order with `outcomes`."""
    for success in outcomes:
        episode = store.claim_next_episode(worker, job_id=job_id)
        assert episode is not None
        store.complete_episode(
            job_id, episode.index, worker=worker, stats={}, success=success, label_source="auto"
        )


def test_a_target_job_stops_once_decided_and_keeps_what_ran(store: Store):
    job_id = _job(store, target=0.5)
    _run(store, job_id, [True] * 7)
    assert store.get_job(job_id).decision is None  # M_7(1/2) = 128/8 < 20
    assert store.early_stop(job_id)["decided"] is None
    _run(store, job_id, [True])
    job = store.get_job(job_id)
    assert job.status == "completed"
    assert job.decision["decided"] == "above" and job.decision["decided_at"] == 8
    assert job.decision["episodes_saved"] == 22
    progress = store.job_progress(job_id)
    assert (progress.completed, progress.cancelled, progress.successes) == (8, 22, 8)
    cancelled = store.episodes(job_id, status="cancelled")
    assert "decided it (above after 8 episodes)" in cancelled[0].error
    view = store.early_stop(job_id)
    assert view["stopped_early"] and view["episodes_saved"] == 22
    assert view["rule"] == "target" and view["target"] == 0.5 and view["n"] == 8
    assert len(view["history"]) == 8 and view["interval"][0] > 0.5


def test_episodes_running_when_it_decides_finish_and_are_recorded(store: Store):
    job_id = _job(store, n=20, target=0.5)
    late = store.claim_next_episode("slow", job_id=job_id)  # index 0, still running
    _run(store, job_id, [True] * 10, worker="fast")  # indices 1..10: index 0 holds the prefix
    assert store.get_job(job_id).decision is None
    store.complete_episode(
        job_id, late.index, worker="slow", stats={}, success=True, label_source="auto"
    )
    job = store.get_job(job_id)
    assert job.decision["decided_at"] == 8  # decided on the first 8 of the prefix 0..10
    assert job.status == "completed" and store.job_progress(job_id).completed == 11


def test_out_of_order_successes_do_not_decide_before_the_earlier_episodes(store: Store):
    """Successes that end sooner finish first: the rule waits for the lower indices."""
    job_id = _job(store, n=20, target=0.5)
    held = [store.claim_next_episode(f"w{i}", job_id=job_id) for i in range(4)]
    _run(store, job_id, [True] * 12)  # indices 4..15
    assert store.get_job(job_id).decision is None
    for episode in held:
        store.complete_episode(
            job_id, episode.index, worker=episode.worker, stats={}, success=False,
            label_source="auto",
        )  # fmt: skip
    # 12 of 16 in index order: M_16(1/2) < 20, no decision; the job runs on.
    assert store.get_job(job_id).decision is None
    assert store.job_progress(job_id).queued == 4


def test_a_versus_job_is_decided_on_its_discordant_pairs(store: Store):
    other = store.create_job(new_job(SPEC, n_episodes=30, seeds=[1000 + i for i in range(30)])).id
    _run(store, other, [False] * 30)
    mine = _job(store, versus=other)
    _run(store, mine, [True] * 8)  # 8 discordant pairs won: M_8(1/2) >= 20
    job = store.get_job(mine)
    assert job.decision["decided"] == "better" and job.status == "completed"
    view = store.early_stop(mine)
    assert view["rule"] == "versus" and view["versus"] == other and view["n"] == 8


def test_a_versus_job_is_decided_by_the_other_jobs_episodes(store: Store):
    other = store.create_job(new_job(SPEC, n_episodes=30, seeds=[1000 + i for i in range(30)])).id
    mine = _job(store, versus=other)
    _run(store, mine, [False] * 10)
    assert store.get_job(mine).decision is None  # no pairs yet
    _run(store, other, [True] * 8)
    job = store.get_job(mine)
    assert job.decision["decided"] == "worse"
    assert job.status == "completed" and job.decision["episodes_saved"] == 20


def test_a_label_correction_can_decide_but_never_undoes_a_decision(store: Store):
    job_id = _job(store, target=0.5)
    _run(store, job_id, [True] * 7 + [False])
    assert store.get_job(job_id).decision is None
    store.set_label(job_id, 7, True, by="operator")
    job = store.get_job(job_id)
    assert job.decision["decided"] == "above" and job.decision["decided_at"] == 8
    store.set_label(job_id, 0, False, by="operator")
    assert store.get_job(job_id).decision["decided"] == "above"
    assert store.early_stop(job_id)["successes"] == 7  # the interval shows the data now


def test_a_job_without_a_rule_is_untouched(store: Store):
    job_id = store.create_job(new_job(SPEC, n_episodes=10, seeds=list(range(10)))).id
    _run(store, job_id, [True] * 10)
    assert store.early_stop(job_id) is None and store.get_job(job_id).decision is None


def test_a_version_1_store_is_migrated_in_place_and_keeps_its_jobs(tmp_path: Path):
    path = tmp_path / "old.db"
    with Store(path) as s:
        kept = s.create_job(new_job(SPEC, n_episodes=2, seeds=[1, 2])).id
    conn = sqlite3.connect(path)  # back to version 1's schema
    conn.execute("ALTER TABLE jobs DROP COLUMN decision")
    conn.execute("DROP TABLE sweeps")
    conn.execute("DROP TABLE duels")
    conn.execute("DROP TABLE robustness")
    conn.execute("DROP TABLE tracked")
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()
    with Store(path, read_only=True) as old:  # read as it is
        assert old.get_job(kept).decision is None
    with Store(path) as s:
        assert s.get_job(kept).n_episodes == 2
        job_id = _job(s, target=0.5)
        _run(s, job_id, [True] * 8)
        assert s.get_job(job_id).decision["decided"] == "above"
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 6
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"sweeps", "duels", "robustness", "tracked"} <= tables
    duel_columns = {r[1] for r in conn.execute("PRAGMA table_info(duels)")}
    assert "cancelled_at" in duel_columns
    conn.close()
