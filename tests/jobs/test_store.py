"""The job store on real SQLite files: schema, claiming, retries, restarts, labels, prompts."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from dexdash.errors import UnknownNameError
from dexdash.jobs import (
    SCHEMA_VERSION,
    EpisodeRow,
    LabelChange,
    PromptAlreadyAnswered,
    PromptWithdrawn,
    SchemaVersionError,
    StateError,
    StoreError,
    UnknownEpisodeError,
    UnknownJobError,
    UnknownPromptError,
    stats_to_json,
)
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from tests.helpers.waiting import wait_for

# A job's spec is its plan (`RunPlan.to_json()`) beside the request's fields.
SPEC = {
    "agent": "demo",
    "algo_name": "bc",
    "env_args": {"env_name": "lift_box"},
    "horizon": 10,
    "seed": 100,
    "n_rollouts": 3,
    "env_kwargs": {"task": "lift_box", "noise": [0.1, 2]},
}


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "store.db"


@pytest.fixture
def store(db: Path):
    with Store(db) as s:
        yield s


def make_job(store: Store, n: int = 3, **kwargs) -> str:
    return store.create_job(
        new_job(SPEC, n_episodes=n, seeds=list(range(100, 100 + n)), **kwargs)
    ).id


def finish(store: Store, episode: EpisodeRow, success: bool = True) -> EpisodeRow:
    return store.complete_episode(
        episode.job_id,
        episode.index,
        worker=episode.worker,
        stats={"index": episode.index},
        success=success,
        label_source="auto",
    )


def dump(path: Path) -> list[str]:
    conn = sqlite3.connect(path)
    try:
        return list(conn.iterdump())
    finally:
        conn.close()


# --- schema -------------------------------------------------------------------------------


def test_a_fresh_file_gets_the_schema_in_wal_mode(db: Path) -> None:
    Store(db).close()
    conn = sqlite3.connect(db)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"jobs", "episodes", "prompts"} <= tables
    conn.close()
    with Store(db) as again:  # reopening an existing store keeps its rows
        job_id = make_job(again)
    with Store(db) as third:
        assert third.get_job(job_id).n_episodes == 3
        conn = third._conn()
        assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert conn.execute("PRAGMA busy_timeout").fetchone()[0] == 10_000


def test_a_newer_schema_version_is_refused(db: Path) -> None:
    Store(db).close()
    conn = sqlite3.connect(db)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.commit()
    conn.close()
    with pytest.raises(SchemaVersionError, match=rf"version {SCHEMA_VERSION + 1}.*newer dexdash"):
        Store(db)


def test_files_that_are_not_stores_are_refused(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.db"
    conn = sqlite3.connect(foreign)
    conn.execute("CREATE TABLE notes (x)")
    conn.commit()
    conn.close()
    with pytest.raises(StoreError, match=r"not a dexdash store.*notes"):
        Store(foreign)
    text = tmp_path / "text.db"
    text.write_text("hello, this is not a database at all, not even close to one" * 20)
    with pytest.raises(StoreError, match=r"cannot open .* as a dexdash store: file is not a"):
        Store(text)
    with pytest.raises(ValueError, match="database file"):
        Store(":memory:")
    with pytest.raises(StoreError, match=r"cannot open .* as a dexdash store"):
        Store(tmp_path / "missing" / "dir" / "store.db")


def test_a_closed_store_says_so(db: Path) -> None:
    with Store(db) as s:
        make_job(s)
    with pytest.raises(StoreError, match="closed"):
        s.list_jobs()
    s.close()  # idempotent


# --- jobs and episodes --------------------------------------------------------------------


def test_jobs_and_episodes_read_back(store: Store) -> None:
    job = store.create_job(new_job(SPEC, n_episodes=3, seeds=[7, 8, 9], priority=2, workers=2))
    assert job.id.isalnum() and job.id.islower() and job.id[0].isalpha()
    assert job.spec == SPEC and job.status == "queued" and not job.finished
    assert (job.priority, job.real, job.n_episodes, job.workers) == (2, False, 3, 2)
    assert job.started_at is None and job.finished_at is None and job.error is None
    assert abs(job.created_at - time.time()) < 5
    assert store.get_job(job.id) == job
    episodes = store.episodes(job.id)
    assert [(e.index, e.seed, e.status, e.attempts) for e in episodes] == [
        (0, 7, "queued", 0),
        (1, 8, "queued", 0),
        (2, 9, "queued", 0),
    ]
    assert episodes[0].label_history == () and episodes[0].artifacts == {}
    assert store.get_episode(job.id, 2) == episodes[2]
    progress = store.job_progress(job.id)
    assert progress.as_dict() == {
        "n_episodes": 3,
        "queued": 3,
        "running": 0,
        "completed": 0,
        "failed": 0,
        "cancelled": 0,
        "successes": 0,
    }

    with pytest.raises(UnknownJobError, match="unknown job 'nope'") as err:
        store.get_job("nope")
    assert isinstance(err.value, KeyError) and str(err.value) == "unknown job 'nope'"
    with pytest.raises(UnknownEpisodeError, match=r"no episode 3; its episodes are 0\.\.2"):
        store.get_episode(job.id, 3)
    with pytest.raises(UnknownJobError):
        store.episodes("nope")


def test_list_jobs_newest_first_filtered_and_paged(store: Store) -> None:
    ids = [make_job(store, 1) for _ in range(5)]
    store.cancel_job(ids[1])
    assert [j.id for j in store.list_jobs()] == ids[::-1]
    assert [j.id for j in store.list_jobs(limit=2, offset=1)] == [ids[3], ids[2]]
    assert [j.id for j in store.list_jobs("cancelled")] == [ids[1]]
    assert store.count_jobs() == 5
    assert store.count_jobs("queued") == 4
    assert store.count_jobs("completed") == 0
    with pytest.raises(UnknownNameError, match="unknown job status 'done'; valid: queued"):
        store.list_jobs("done")


def test_stats_artifacts_and_episode_stats_round_trip(store: Store) -> None:
    from dexdash.jobs import LABEL_SOURCES
    from dexdash.rollout.averages import aggregate
    from dexdash.rollout.runner import LABEL_AUTO, LABEL_OPERATOR, EpisodeStats

    assert (LABEL_AUTO, LABEL_OPERATOR) == LABEL_SOURCES
    job_id = make_job(store, 1)
    stats = EpisodeStats(
        index=0,
        seed=100,
        return_=1.5,
        horizon=3,
        success=False,
        exception=False,
        time_s=0.25,
        label_source="auto",
        policy_latency_mean_s=0.002,
        policy_latency_p95_s=0.003,
        control_rate_hz=19.5,
        stopped_early=False,
        error=None,
        policy_latencies_s=(0.001, 0.002, 0.003),
    )
    episode = store.claim_next_episode("w1")
    artifacts = {"video": "videos/ep_0.mp4", "hdf5": "demo.hdf5"}
    done = store.complete_episode(
        job_id,
        0,
        worker="w1",
        stats=stats_to_json(stats),
        success=False,
        label_source="auto",
        artifacts=artifacts,
    )
    assert done.stats == stats_to_json(stats) and done.stats["robomimic"]["Horizon"] == 3.0
    assert done.artifacts == artifacts and done.worker == "w1" and done.status == "completed"
    assert done.finished_at >= done.started_at == episode.started_at
    assert done.to_episode_stats() == stats
    store.set_label(job_id, 0, True, by="alice")
    relabelled = store.get_episode(job_id, 0).to_episode_stats()
    assert relabelled.success is True and relabelled.label_source == "operator"
    assert aggregate([relabelled])["Success_Rate"] == 1.0
    assert "Policy_Server_Time_Mean_s" not in aggregate([relabelled])
    assert "policy_server_s" not in done.stats  # only for a policy server's episodes


def _stored_episode(store: Store, **extra: Any) -> tuple[Any, Any]:
    """A one-episode job's episode completed with stats of `extra` fields: (stats, row)."""
    from dexdash.rollout.runner import EpisodeStats

    job_id = make_job(store, 1)
    stats = EpisodeStats(
        index=0, seed=1, return_=0.0, horizon=2, success=False, exception=False, time_s=0.1,
        label_source="auto", policy_latency_mean_s=0.01, policy_latency_p95_s=0.012,
        control_rate_hz=20.0, stopped_early=False, error=None, **extra,
    )  # fmt: skip
    store.claim_next_episode("w1")
    done = store.complete_episode(
        job_id, 0, worker="w1", stats=stats_to_json(stats), success=False,
        label_source="auto", artifacts={},
    )  # fmt: skip
    return stats, done


def test_a_policy_servers_own_times_are_stored_and_averaged(store: Store) -> None:
    from dexdash.rollout.averages import aggregate

    stats, done = _stored_episode(
        store, policy_latencies_s=(0.008, 0.012), policy_server_s=(0.004, 0.006)
    )
    assert done.stats["policy_server_mean_s"] == pytest.approx(0.005)
    assert done.to_episode_stats() == stats
    summary = aggregate([done.to_episode_stats()])
    assert summary["Policy_Server_Time_Mean_s"] == pytest.approx(0.005)
    assert summary["Policy_Server_Time_P95_s"] == pytest.approx(0.0059)


def test_a_timed_episodes_figures_are_stored_and_averaged(store: Store) -> None:
    from dexdash.rollout.averages import aggregate
    from dexdash.rollout.timing import TimingModel, TimingStats

    model = TimingModel(latency_ms=100, jitter_ms=20).describe()
    timing = TimingStats(stalled_steps=7, late_chunks=2, seam_jerk=0.25, model=model)
    stats, done = _stored_episode(store, policy_latencies_s=(0.01,), timing=timing)
    assert done.stats["stalled_steps"] == 7 and done.stats["seam_jerk"] == 0.25
    assert done.to_episode_stats() == stats
    summary = aggregate([done.to_episode_stats()])
    assert (summary["Stalled_Steps"], summary["Late_Chunks"]) == (7.0, 2.0)
    assert summary["Latency_Model"] == "latency 100 ms + U(0, 20) ms per request"


# --- claiming -----------------------------------------------------------------------------


def test_round_robin_does_not_starve_a_small_job(store: Store) -> None:
    big = make_job(store, 50)
    small = make_job(store, 3)
    claims = [store.claim_next_episode("w1") for _ in range(6)]
    assert sorted(c.index for c in claims if c.job_id == small) == [0, 1, 2]
    # Each job gives its episodes in index order.
    assert [c.index for c in claims if c.job_id == big] == [0, 1, 2]
    # The same with one worker that finishes each episode before the next claim.
    with Store(store.path.with_name("serial.db")) as serial:
        big = make_job(serial, 50)
        small = make_job(serial, 3)
        taken = []
        for _ in range(6):
            episode = serial.claim_next_episode("w1")
            taken.append(episode.job_id)
            finish(serial, episode)
        assert taken.count(small) == 3
        assert serial.get_job(small).status == "completed"
        assert serial.get_job(big).status == "running"


def test_higher_priority_first_and_the_workers_cap(store: Store) -> None:
    low = make_job(store, 5)
    high = make_job(store, 3, priority=5)
    assert [store.claim_next_episode("w").job_id for _ in range(3)] == [high] * 3
    assert store.claim_next_episode("w").job_id == low

    capped = make_job(store, 4, priority=9, workers=2)
    claims = [store.claim_next_episode("w") for _ in range(4)]
    assert [c.job_id for c in claims] == [capped, capped, low, low]
    finish(store, claims[0])
    assert store.claim_next_episode("w").job_id == capped
    assert store.claim_next_episode("w", job_id=capped) is None  # at its cap
    with pytest.raises(UnknownJobError):
        store.claim_next_episode("w", job_id="nope")


def test_real_robot_jobs_run_one_episode_at_a_time_in_order(store: Store) -> None:
    real = make_job(store, 3, real=True)
    second_real = make_job(store, 2, real=True, priority=1)
    sim = make_job(store, 10)
    first = store.claim_next_episode("robot")
    assert (first.job_id, first.index) == (second_real, 0)  # higher priority starts first
    # While it runs, only the simulated job gets claims; the other real job waits.
    others = [store.claim_next_episode(f"w{i}") for i in range(3)]
    assert {o.job_id for o in others} == {sim}
    store.fail_episode(second_real, 0, error="gripper fault", retry=True)
    again = store.claim_next_episode("robot")
    assert (again.job_id, again.index, again.attempts) == (second_real, 0, 2)
    finish(store, again)
    order = []
    while (episode := store.claim_next_episode("robot", job_id=second_real)) is not None:
        order.append(episode.index)
        assert len(store.episodes(second_real, status="running")) == 1
        finish(store, episode)
    assert order == [1]
    assert store.get_job(second_real).status == "completed"
    # The robot is free: the other real job starts, still one at a time and in order.
    order = []
    for _ in range(3):
        episode = store.claim_next_episode("robot")
        while episode is not None and episode.job_id != real:
            episode = store.claim_next_episode("robot")
        order.append(episode.index)
        assert store.claim_next_episode("robot", job_id=real) is None
        finish(store, episode)
    assert order == [0, 1, 2]
    with pytest.raises(ValueError, match="workers must be 1 or None for a real-robot job"):
        make_job(store, 2, real=True, workers=2)


def _claim_until_empty(path: str, worker: str, start: mp.synchronize.Barrier, out) -> None:
    claimed = []
    with Store(path) as store:
        start.wait()
        while (episode := store.claim_next_episode(worker)) is not None:
            claimed.append(episode.index)
            time.sleep(0.005)  # the episode's work: the other process claims meanwhile
            store.complete_episode(
                episode.job_id,
                episode.index,
                worker=worker,
                stats={},
                success=True,
                label_source="auto",
            )
    out.put((worker, claimed))


def test_claims_from_two_processes_take_each_episode_exactly_once(store: Store) -> None:
    job_id = make_job(store, 40)
    ctx = mp.get_context("spawn")
    start, out = ctx.Barrier(2), ctx.Queue()
    procs = [
        ctx.Process(target=_claim_until_empty, args=(str(store.path), f"p{i}", start, out))
        for i in range(2)
    ]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=60) for _ in procs)
    for p in procs:
        p.join(timeout=30)
        assert p.exitcode == 0
    assert results["p0"] and results["p1"], results  # they did compete
    claimed = results["p0"] + results["p1"]
    assert sorted(claimed) == list(range(40))
    episodes = store.episodes(job_id)
    assert all(e.status == "completed" and e.attempts == 1 for e in episodes)
    assert {e.worker for e in episodes} <= {"p0", "p1"}
    assert store.get_job(job_id).status == "completed"


def test_threads_sharing_one_store_take_each_episode_once(store: Store) -> None:
    job_id = make_job(store, 30)
    claimed: list[int] = []
    start = threading.Barrier(4)

    def work(name: str) -> None:
        start.wait()
        while (episode := store.claim_next_episode(name)) is not None:
            claimed.append(episode.index)
            finish(store, episode)

    threads = [threading.Thread(target=work, args=(f"t{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == list(range(30))
    assert store.job_progress(job_id).completed == 30


# --- finishing, retries, restarts ---------------------------------------------------------


def test_complete_fail_and_retry_up_to_max_attempts(store: Store) -> None:
    job_id = make_job(store, 2)
    ok = store.claim_next_episode("w1")
    assert store.get_job(job_id).status == "running"
    finish(store, ok)
    for attempt in (1, 2):
        episode = store.claim_next_episode("w1")
        assert (episode.index, episode.attempts) == (1, attempt)
        back = store.fail_episode(
            job_id, 1, error=f"worker died ({attempt})", retry=True, worker="w1"
        )
        assert (back.status, back.error, back.worker) == (
            "queued",
            f"worker died ({attempt})",
            None,
        )
    store.claim_next_episode("w2")
    with pytest.raises(StateError, match="running on worker 'w2', not 'w1'"):
        store.fail_episode(job_id, 1, error="x", retry=True, worker="w1")
    failed = store.fail_episode(job_id, 1, error="Traceback...\nSegfault: 11", retry=True)
    assert (failed.status, failed.attempts, failed.error) == (
        "failed",
        3,
        "Traceback...\nSegfault: 11",
    )
    job = store.get_job(job_id)
    assert job.status == "failed" and job.finished_at is not None
    assert job.error == "1 of 2 episodes failed; episode 1: Segfault: 11"
    assert store.job_progress(job_id).completed == 1
    # Without retry an episode fails at once.
    other = make_job(store, 1)
    store.claim_next_episode("w1")
    assert store.fail_episode(other, 0, error="bad", retry=False).status == "failed"


def test_only_the_claiming_worker_completes_a_running_episode(store: Store) -> None:
    job_id = make_job(store, 2)
    with pytest.raises(StateError, match="is queued; only a running episode can be completed"):
        store.complete_episode(job_id, 0, worker="w1", stats={}, success=True, label_source="auto")
    store.claim_next_episode("w1")
    store.requeue_running("w1")
    store.claim_next_episode("w2")
    with pytest.raises(StateError, match="stale claim"):
        store.complete_episode(job_id, 0, worker="w1", stats={}, success=True, label_source="auto")
    assert store.get_episode(job_id, 0).status == "running"


def test_requeue_running_after_a_restart_keeps_completed_episodes(db: Path) -> None:
    with Store(db) as before:
        job_id = make_job(before, 6)
        for _ in range(2):
            finish(before, before.claim_next_episode("w1"))
        before.claim_next_episode("w1")
        before.claim_next_episode("w2")
        done_before = [e for e in before.episodes(job_id) if e.status == "completed"]
    with Store(db) as after:  # the restarted server
        requeued = after.requeue_running()
        assert [(e.index, e.status, e.worker) for e in requeued] == [
            (2, "queued", None),
            (3, "queued", None),
        ]
        assert "interrupted: worker 'w1'" in requeued[0].error
        assert [e for e in after.episodes(job_id) if e.status == "completed"] == done_before
        while (episode := after.claim_next_episode("w9")) is not None:
            finish(after, episode)
        episodes = after.episodes(job_id)
        assert [e.worker for e in episodes] == ["w1", "w1"] + ["w9"] * 4
        assert [e.attempts for e in episodes] == [1, 1, 2, 2, 1, 1]
        assert after.get_job(job_id).status == "completed"
        assert after.requeue_running() == []


def _complete_slowly(path: str, worker: str) -> None:
    with Store(path) as store:
        while (episode := store.claim_next_episode(worker)) is not None:
            time.sleep(0.01)
            store.complete_episode(
                episode.job_id,
                episode.index,
                worker=worker,
                stats={"index": episode.index},
                success=True,
                label_source="auto",
            )


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_a_process_killed_mid_job_loses_no_completed_episode(store: Store) -> None:
    job_id = make_job(store, 200)
    proc = mp.get_context("spawn").Process(
        target=_complete_slowly, args=(str(store.path), "doomed")
    )
    proc.start()
    wait_for(lambda: store.job_progress(job_id).completed >= 5, 30, "5 completed episodes")
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    completed_then = store.job_progress(job_id).completed
    assert 5 <= completed_then < 200
    with Store(store.path) as restarted:
        restarted.requeue_running()
        while (episode := restarted.claim_next_episode("fresh")) is not None:
            finish(restarted, episode)
        episodes = restarted.episodes(job_id)
    assert [e.index for e in episodes] == list(range(200))
    assert all(e.status == "completed" for e in episodes)
    assert sum(e.worker == "doomed" for e in episodes) >= completed_then
    assert store.get_job(job_id).status == "completed"


# --- job status ---------------------------------------------------------------------------


def test_cancel_stops_the_job_and_keeps_what_finished(store: Store) -> None:
    job_id = make_job(store, 5)
    done = store.claim_next_episode("w1")
    finish(store, done)
    running = [store.claim_next_episode("w1"), store.claim_next_episode("w2")]
    prompt = store.prompts.open(job_id, "stop", running[0].index)
    assert not store.is_cancelled(job_id)
    job = store.cancel_job(job_id)
    assert job.status == "cancelled" and job.finished_at is not None
    assert store.is_cancelled(job_id)
    assert [e.status for e in store.episodes(job_id)] == [
        "completed",
        "running",
        "running",
        "cancelled",
        "cancelled",
    ]
    assert store.prompts.get(prompt.id).withdrawn_at is not None
    assert store.claim_next_episode("w3") is None
    # A running episode that still completes is kept; one stopped early ends cancelled.
    finish(store, running[0])
    stopped = store.fail_episode(job_id, running[1].index, error="cancelled", retry=True)
    assert stopped.status == "cancelled"
    assert store.job_progress(job_id).as_dict() | {"n_episodes": 0} == {
        "n_episodes": 0,
        "queued": 0,
        "running": 0,
        "completed": 2,
        "failed": 0,
        "cancelled": 3,
        "successes": 2,
    }
    assert store.get_job(job_id).status == "cancelled"
    assert store.cancel_job(job_id) == store.get_job(job_id)  # again: no change
    with pytest.raises(StateError, match="already completed"):
        other = make_job(store, 1)
        finish(store, store.claim_next_episode("w1"))
        store.cancel_job(other)
    with pytest.raises(StateError, match="cancelled; it asks nothing more"):
        store.prompts.open(job_id, "ready")


def test_job_status_follows_its_episodes(store: Store) -> None:
    job_id = make_job(store, 2)
    assert store.get_job(job_id).status == "queued"
    first = store.claim_next_episode("w1")
    job = store.get_job(job_id)
    assert job.status == "running" and job.started_at == first.started_at
    finish(store, first, success=False)
    assert store.get_job(job_id).status == "running"
    finish(store, store.claim_next_episode("w1"))
    job = store.get_job(job_id)
    assert job.status == "completed" and job.error is None and job.finished_at is not None
    assert store.job_progress(job_id).successes == 1  # an unsuccessful episode still completes
    assert store.refresh_job_status(job_id) == job


def test_job_status_transitions_are_enforced(store: Store) -> None:
    job_id = make_job(store, 2)
    assert store.set_job_status(job_id, "running").status == "running"
    assert store.set_job_status(job_id, "running").status == "running"  # no-op
    assert store.set_job_status(job_id, "awaiting_operator").status == "awaiting_operator"
    with pytest.raises(StateError, match="still has 2 queued and 0 running"):
        store.set_job_status(job_id, "completed")
    with pytest.raises(ValueError, match="error must be a non-empty string"):
        store.set_job_status(job_id, "failed")
    with pytest.raises(ValueError, match="error is recorded only with status failed"):
        store.set_job_status(job_id, "running", error="why")
    failed = store.set_job_status(job_id, "failed", error="checkpoint does not load")
    assert (failed.status, failed.error) == ("failed", "checkpoint does not load")
    assert [e.status for e in store.episodes(job_id)] == ["cancelled", "cancelled"]
    with pytest.raises(StateError, match=r"is failed \(that is final\); got 'running'"):
        store.set_job_status(job_id, "running")
    fresh = make_job(store, 1)
    store.set_job_status(fresh, "running")
    with pytest.raises(StateError, match="it can go to awaiting_operator, completed, failed"):
        store.set_job_status(fresh, "queued")


# --- labels -------------------------------------------------------------------------------


def test_label_corrections_keep_who_and_when(store: Store) -> None:
    job_id = make_job(store, 2)
    episode = finish(store, store.claim_next_episode("w1"), success=False)
    assert (episode.success, episode.label, episode.label_source, episode.verdict) == (
        False,
        None,
        "auto",
        False,
    )
    store.set_label(job_id, 0, True, by="alice")
    labelled = store.set_label(job_id, 0, False, by="bob")
    relabelled = store.set_label(job_id, 0, True, by="alice")
    assert relabelled.success is False  # the env's verdict stays
    assert (relabelled.label, relabelled.label_source, relabelled.verdict) == (
        True,
        "operator",
        True,
    )
    history = relabelled.label_history
    assert [(c.label, c.source, c.by) for c in history] == [
        (False, "auto", "w1"),
        (True, "operator", "alice"),
        (False, "operator", "bob"),
        (True, "operator", "alice"),
    ]
    assert all(isinstance(c, LabelChange) for c in history)
    assert [c.at for c in history] == sorted(c.at for c in history)
    assert labelled.label_history == history[:3]
    assert store.job_progress(job_id).successes == 1
    with pytest.raises(StateError, match="is queued; only completed episodes can be labelled"):
        store.set_label(job_id, 1, True, by="alice")
    # A real-robot episode's success is the operator's label from the start.
    real = make_job(store, 1, real=True)
    claim = store.claim_next_episode("robot")
    done = store.complete_episode(
        real,
        claim.index,
        worker="robot",
        stats={},
        success=True,
        label_source="operator",
        labelled_by="carol",
    )
    assert (done.success, done.label, done.label_source) == (True, True, "operator")
    assert done.label_history[0].by == "carol"


# --- prompts ------------------------------------------------------------------------------


def test_the_first_answer_wins_across_threads(store: Store) -> None:
    job_id = make_job(store, 1, real=True)
    store.claim_next_episode("robot")
    prompt = store.prompts.open(job_id, "label", 0)
    start = threading.Barrier(6)
    won: list[str] = []
    lost: list[PromptAlreadyAnswered] = []

    def answer(i: int) -> None:
        start.wait()
        try:
            won.append(
                store.prompts.answer(prompt.id, {"success": i % 2 == 0}, by=f"b{i}").answered_by
            )
        except PromptAlreadyAnswered as exc:
            lost.append(exc)

    threads = [threading.Thread(target=answer, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(won) == 1 and len(lost) == 5
    recorded = store.prompts.get(prompt.id)
    assert recorded.answered_by == won[0] and not recorded.pending
    assert recorded.answer == {"success": int(won[0][1:]) % 2 == 0}
    assert all(exc.prompt == recorded for exc in lost)
    assert f"already answered by {won[0]}" in str(lost[0])


def test_blocking_prompts_make_the_job_await_the_operator(store: Store) -> None:
    job_id = make_job(store, 2, real=True)
    claim = store.claim_next_episode("robot")
    ready = store.prompts.open(job_id, "ready", claim.index)
    assert store.prompts.open(job_id, "ready", claim.index) == ready  # the same question
    assert store.get_job(job_id).status == "awaiting_operator"
    assert store.prompts.pending(job_id) == ready
    assert store.prompts.answer(ready.id, True, by="op").answer is True
    assert store.get_job(job_id).status == "running"
    stop = store.prompts.open(job_id, "stop", claim.index)
    assert store.get_job(job_id).status == "running"  # a stop offer does not block
    label = store.prompts.open(job_id, "label", claim.index)
    assert store.prompts.pending(job_id) == label
    assert store.prompts.pending(job_id, "stop") == stop
    assert store.prompts.withdraw(stop.id).withdrawn_at is not None
    with pytest.raises(PromptWithdrawn, match="withdrawn"):
        store.prompts.answer(stop.id, True, by="op")
    store.prompts.answer(label.id, {"success": True}, by="op")
    assert store.prompts.pending(job_id) is None
    assert [p.kind for p in store.prompts.of_job(job_id)] == ["ready", "stop", "label"]
    with pytest.raises(UnknownPromptError, match="unknown prompt 999"):
        store.prompts.answer(999, True, by="op")
    with pytest.raises(UnknownEpisodeError):
        store.prompts.open(job_id, "ready", 5)


def test_wait_for_answer(store: Store) -> None:
    job_id = make_job(store, 1)
    prompt = store.prompts.open(job_id, "confirm")
    t0 = time.monotonic()
    assert store.prompts.wait_for_answer(prompt.id, timeout_s=0.1, poll_s=0.02) is None
    assert 0.1 <= time.monotonic() - t0 < 2
    timer = threading.Timer(0.1, store.prompts.answer, (prompt.id, "yes"), {"by": "op"})
    timer.start()
    answered = store.prompts.wait_for_answer(prompt.id, timeout_s=10, poll_s=0.01)
    timer.join()
    assert (answered.answer, answered.answered_by) == ("yes", "op")
    other = store.prompts.open(job_id, "ready")
    store.cancel_job(job_id)  # the prompt is withdrawn: the waiter stops waiting
    assert store.prompts.wait_for_answer(other.id, timeout_s=10).withdrawn_at is not None
    with pytest.raises(ValueError, match="timeout_s"):
        store.prompts.wait_for_answer(other.id, timeout_s=-1)


# --- bad input ----------------------------------------------------------------------------


def test_bad_input_names_the_field_and_changes_nothing(store: Store) -> None:
    job_id = make_job(store, 2)
    store.claim_next_episode("w1")
    prompt = store.prompts.open(job_id, "confirm")
    before = dump(store.path)

    def create(spec: Any, **fields: Any) -> None:
        store.create_job(new_job(spec, **fields))

    bad = [
        (lambda: create(SPEC, n_episodes=-1, seeds=[]), "n_episodes must be an int >= 1"),
        (lambda: create(SPEC, n_episodes=0, seeds=[]), "n_episodes must be an int >= 1"),
        (lambda: create(SPEC, n_episodes=3, seeds=[1, 2]), "seeds has 2 entries"),
        (lambda: create(SPEC, n_episodes=1, seeds=[-1]), r"seeds\[0\] must be an int"),
        (lambda: create(SPEC, n_episodes=1, seeds="1"), "seeds must be a sequence"),
        (lambda: create(SPEC, n_episodes=True, seeds=[1]), "n_episodes must be an int"),
        (lambda: create([1], n_episodes=1, seeds=[1]), "spec must be a JSON object"),
        (
            lambda: create({"x": float("nan")}, n_episodes=1, seeds=[1]),
            "spec must be JSON-serialisable",
        ),
        (
            lambda: create({"x": object()}, n_episodes=1, seeds=[1]),
            "spec must be JSON-serialisable",
        ),
        (lambda: create(SPEC, n_episodes=1, seeds=[1], real=1), "real must be True"),
        (lambda: create(SPEC, n_episodes=1, seeds=[1], priority=1.5), "priority"),
        (lambda: create(SPEC, n_episodes=1, seeds=[1], workers=0), "workers"),
        (lambda: store.set_job_status(job_id, "done"), "unknown job status 'done'; valid:"),
        (lambda: store.episodes(job_id, status="paused"), "unknown episode status 'paused'"),
        (lambda: store.claim_next_episode(""), "worker must be a non-empty string"),
        (
            lambda: store.complete_episode(
                job_id, 0, worker="w1", stats={}, success=True, label_source="human"
            ),
            "unknown label source 'human'; valid: auto, operator",
        ),
        (
            lambda: store.complete_episode(
                job_id, 0, worker="w1", stats={}, success="yes", label_source="auto"
            ),
            "success must be True, False or None",
        ),
        (
            lambda: store.complete_episode(
                job_id, 0, worker="w1", stats={}, success=None, label_source="operator"
            ),
            "success must be True or False when the operator labelled it",
        ),
        (
            lambda: store.complete_episode(
                job_id,
                0,
                worker="w1",
                stats={},
                success=True,
                label_source="auto",
                artifacts={"video": "../../etc/passwd"},
            ),
            "artifact 'video': path must be relative to the job's folder",
        ),
        (
            lambda: store.complete_episode(
                job_id,
                0,
                worker="w1",
                stats={},
                success=True,
                label_source="auto",
                artifacts={"video": "/abs/ep.mp4"},
            ),
            "artifact 'video': path must be relative",
        ),
        (
            lambda: store.complete_episode(
                job_id, 0, worker="w1", stats=[1], success=True, label_source="auto"
            ),
            "stats must be a JSON object",
        ),
        (lambda: store.fail_episode(job_id, 0, error="", retry=True), "error must be a non-empty"),
        (
            lambda: store.fail_episode(job_id, 0, error="x", retry=True, max_attempts=0),
            "max_attempts must be an int >= 1",
        ),
        (lambda: store.set_label(job_id, 0, True, by=""), "by must be a non-empty string"),
        (lambda: store.set_label(job_id, 0, None, by="a"), "success must be True or False"),
        (lambda: store.prompts.open(job_id, "maybe"), "unknown prompt kind 'maybe'"),
        (lambda: store.prompts.answer(prompt.id, {1, 2}, by="op"), "answer must be JSON"),
        (lambda: store.list_jobs(limit=0), "limit must be an int >= 1"),
        (lambda: store.list_jobs(offset=-1), "offset must be an int >= 0"),
    ]
    for call, message in bad:
        with pytest.raises(ValueError, match=message):
            call()
    # Unknown ids and wrong states are errors too, and change nothing either.
    for call, error in [
        (lambda: store.get_job(123), UnknownJobError),
        (
            lambda: store.complete_episode(
                "nope", 0, worker="w", stats={}, success=True, label_source="auto"
            ),
            UnknownJobError,
        ),
        (lambda: store.fail_episode(job_id, 7, error="x", retry=True), UnknownEpisodeError),
        (lambda: store.fail_episode(job_id, 1, error="x", retry=True), StateError),
        (lambda: store.prompts.get(True), UnknownPromptError),
    ]:
        with pytest.raises(error):
            call()
    assert dump(store.path) == before


def test_the_progress_of_a_page_of_jobs_is_read_at_once(store: Store) -> None:
    small, large = make_job(store, 2), make_job(store, 4)
    finish(store, store.claim_next_episode("w1", job_id=large), success=True)
    finish(store, store.claim_next_episode("w1", job_id=large), success=False)
    store.claim_next_episode("w1", job_id=large)
    finish(store, store.claim_next_episode("w2", job_id=small), success=True)
    store.set_label(small, 0, False, by="dana")  # a corrected label counts
    many = store.jobs_progress([small, large, "nosuchjob", small])
    assert set(many) == {small, large}  # unknown ids are left out, duplicates read once
    for job_id in (small, large):
        assert many[job_id] == store.job_progress(job_id)
    assert many[large].as_dict() == {
        "n_episodes": 4, "queued": 1, "running": 1, "completed": 2, "failed": 0,
        "cancelled": 0, "successes": 1,
    }  # fmt: skip
    assert (many[small].completed, many[small].successes) == (1, 0)
    assert store.jobs_progress([]) == {}
    with pytest.raises(UnknownJobError):
        store.job_progress("nosuchjob")
