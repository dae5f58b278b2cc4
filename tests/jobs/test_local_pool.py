"""`dexdash.jobs.local_pool.LocalPool`: real spawned workers, a real store, real MuJoCo, no HTTP."""

from __future__ import annotations

import json
import os
import signal
import time

import h5py

from dexdash.jobs.local_pool import LocalPool
from dexdash.jobs.store import Store
from dexdash.seeding import derive_seed
from tests.helpers.jobs import LONG_HORIZON, add_job, running_episode
from tests.helpers.waiting import wait_for


def test_pool_runs_a_job_and_writes_its_artifacts(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 3, horizon=60)
    with LocalPool(store.path, tmp_path, 2) as pool:
        assert len(pool.worker_pids()) == 2
        wait_for(lambda: store.get_job(job_id).finished, what="the job to finish")
    job = store.get_job(job_id)
    assert job.status == "completed", job.error
    episodes = store.episodes(job_id)
    assert [e.seed for e in episodes] == [derive_seed(3, i) for i in range(3)]
    assert {e.worker for e in episodes} <= {w.name for w in pool.workers()}
    for episode in episodes:
        assert episode.status == "completed" and episode.attempts == 1
        assert episode.stats["seed"] == episode.seed
        assert episode.artifacts["hdf5"] == f"episodes/episode_{episode.index:04d}.hdf5"
        with h5py.File(tmp_path / job_id / episode.artifacts["hdf5"]) as f:
            demo = f[f"data/demo_{episode.index}"]
            assert demo.attrs["seed"] == episode.seed
            assert demo["actions"].shape == (episode.stats["steps"], 46)
            assert json.loads(f["data"].attrs["env_args"])["env_name"] == "lift_box"
    stats = json.loads((tmp_path / job_id / "stats.json").read_text())
    assert stats["Num_Episode"] == 3
    assert stats["Success_Rate"] == sum(e.success for e in episodes) / 3
    assert len(stats["Success_Rate_CI95"]) == 2
    store.close()


def test_a_killed_worker_is_replaced_and_its_episode_retried_until_max_attempts(
    tmp_path, hold_dataset
):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 1, horizon=LONG_HORIZON)
    with LocalPool(store.path, tmp_path, 1, max_attempts=2) as pool:
        for attempt in (1, 2):
            episode = wait_for(
                lambda a=attempt: (e := running_episode(store, job_id)) and e.attempts == a and e,
                what=f"attempt {attempt} to run",
            )
            (worker,) = pool.workers()
            assert worker.name == episode.worker and worker.alive
            os.kill(worker.pid, signal.SIGKILL)
            wait_for(lambda: store.get_episode(job_id, 0).status != "running", what="requeue")
        wait_for(lambda: store.get_job(job_id).finished, what="the job to fail")
        wait_for(lambda: pool.workers()[0].alive and pool.workers()[0].restarts == 2)
    episode = store.get_episode(job_id, 0)
    assert episode.status == "failed" and episode.attempts == 2
    assert "worker died: exit code -9 (SIGKILL)" in episode.error
    job = store.get_job(job_id)
    assert job.status == "failed" and "worker died" in job.error
    store.close()


def test_close_abandons_the_running_episode_back_to_the_queue(tmp_path, hold_dataset):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 2, horizon=LONG_HORIZON)
    pool = LocalPool(store.path, tmp_path, 1, grace_s=0.0)
    pool.start()
    wait_for(lambda: running_episode(store, job_id), what="an episode to run")
    t0 = time.monotonic()
    pool.close()
    assert time.monotonic() - t0 < 3.0
    assert not pool.worker_pids()
    statuses = [(e.status, e.attempts) for e in store.episodes(job_id)]
    assert statuses == [("queued", 1), ("queued", 0)]
    assert "interrupted" in store.get_episode(job_id, 0).error
    assert store.get_job(job_id).status == "running"
    store.close()


def test_an_agent_that_cannot_load_fails_the_job_with_the_reason(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{tmp_path / 'missing.hdf5'}", 3, horizon=10)
    with LocalPool(store.path, tmp_path, 1):
        wait_for(lambda: store.get_job(job_id).finished, what="the job to fail")
    job = store.get_job(job_id)
    assert job.status == "failed"
    assert "could not be loaded" in job.error and "missing.hdf5" in job.error
    statuses = [e.status for e in store.episodes(job_id)]
    assert statuses == ["failed", "cancelled", "cancelled"]
    assert "Traceback" in store.get_episode(job_id, 0).error
    assert (tmp_path / job_id / "errors" / "episode_0000.txt").is_file()
    store.close()


def test_a_worker_runs_a_jobs_episodes_in_batches_and_records_each_as_it_ends(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 7, horizon=60, batch_size=3)
    with LocalPool(store.path, tmp_path, 1) as pool:
        batch = wait_for(
            lambda: (w := pool.workers()[0]).episodes == 3 and w, 60, "a batch of three"
        )
        assert len(store.episodes(job_id, status="running")) == 3
        assert batch.job_id == job_id
        wait_for(lambda: store.get_job(job_id).finished, 60, "the job to finish")
    episodes = store.episodes(job_id)
    assert store.get_job(job_id).status == "completed"
    assert all(e.status == "completed" and e.attempts == 1 for e in episodes)
    assert [e.seed for e in episodes] == [derive_seed(3, i) for i in range(7)]
    for e in episodes:
        with h5py.File(tmp_path / job_id / e.artifacts["hdf5"]) as f:
            assert f[f"data/demo_{e.index}"].attrs["seed"] == e.seed
    stats = json.loads((tmp_path / job_id / "stats.json").read_text())
    assert stats["Num_Episode"] == 7
    store.close()


def test_a_killed_batch_worker_loses_no_finished_episode(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 12, horizon=150, batch_size=3)
    with LocalPool(store.path, tmp_path, 1, max_attempts=3) as pool:

        def mid_job():
            done = store.episodes(job_id, status="completed")
            running = store.episodes(job_id, status="running")
            return len(done) >= 3 and len(running) == 3 and done

        finished = wait_for(mid_job, 120, "a batch to run after three episodes finished")
        os.kill(pool.workers()[0].pid, signal.SIGKILL)
        wait_for(lambda: store.get_job(job_id).finished, 120, "the job to finish")
    assert store.get_job(job_id).status == "completed"
    after = {e.index: e for e in store.episodes(job_id)}
    for e in finished:  # recorded before the kill: never run again
        assert after[e.index].attempts == 1 and after[e.index].finished_at == e.finished_at
    assert all(e.status == "completed" for e in after.values())
    assert any(e.attempts == 2 for e in after.values())  # the batch the kill cut short
    store.close()


def test_a_batch_takes_only_its_share_of_a_job_so_every_worker_gets_some(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 6, horizon=60, batch_size=16)
    with LocalPool(store.path, tmp_path, 2):
        wait_for(lambda: store.get_job(job_id).finished, 60, "the job to finish")
    episodes = store.episodes(job_id)
    assert all(e.status == "completed" for e in episodes)
    by_worker = {e.worker for e in episodes}
    assert len(by_worker) == 2, by_worker  # 3 rows each, not 6 on the first to claim
    store.close()
