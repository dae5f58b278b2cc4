"""`dexdash.jobs.ray_pool.RayPool`: real Ray actors on a local Ray instance (started once for
the module), a real store, real MuJoCo, and once the real HTTP server."""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import socket
import sys

import pytest

from dexdash.api import Settings, create_app
from dexdash.errors import DexdashError
from dexdash.jobs import EpisodeRow
from dexdash.jobs.ray_pool import RAY_MISSING, RayPool
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import WorkerInfo
from tests.helpers.jobs import LONG_HORIZON, add_job, running_episode
from tests.helpers.server import start_server, wait_for_job
from tests.helpers.waiting import wait_for

# Steps of an episode that holds still (about 2 ms each): seconds, so that a worker can be
# killed while it runs, and short enough to be run again.
KILL_HORIZON = 1_000
# A bound on waits for Ray work (actor start-ups included) on a loaded machine.
RAY_WAIT_S = 180.0


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


def claimed_by_pool(pool: RayPool, episode: EpisodeRow) -> WorkerInfo | None:
    """The pool's worker that has reported the claim of `episode`, once it has."""
    for worker in pool.workers():
        if worker.name == episode.worker and worker.episode_index == episode.index:
            return worker
    return None


def test_without_ray_the_backend_is_refused_with_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` does without Ray
    with pytest.raises(DexdashError, match=re.escape(RAY_MISSING)):
        create_app(Settings(runs_dir=tmp_path, backend="ray"))
    with pytest.raises(DexdashError, match=re.escape(RAY_MISSING)):
        RayPool(tmp_path / "store.sqlite", tmp_path, 1).start()


def test_a_job_runs_to_completion_on_ray_actors(ray_instance, tmp_path):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 3, horizon=20)
    with RayPool(store.path, tmp_path, 2) as pool:
        workers = pool.workers()
        assert all(w.alive and w.restarts == 0 for w in workers)
        assert len({w.pid for w in workers}) == 2 and os.getpid() not in {w.pid for w in workers}
        prefix = f"{socket.gethostname()}:{os.getpid()}:w"
        assert [w.name for w in workers] == [f"{prefix}0.0", f"{prefix}1.0"]
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to finish")
    job = store.get_job(job_id)
    assert job.status == "completed", job.error
    episodes = store.episodes(job_id)
    for episode in episodes:
        assert episode.status == "completed" and episode.attempts == 1
        assert episode.worker in {w.name for w in workers}
        assert (tmp_path / job_id / episode.artifacts["hdf5"]).is_file()
    stats = json.loads((tmp_path / job_id / "stats.json").read_text())
    assert stats["Num_Episode"] == 3
    assert not any(w.alive for w in pool.workers())
    assert ray_instance.is_initialized()  # not the pool's to shut down
    store.close()


def test_a_killed_actor_is_replaced_and_its_episode_run_again(ray_instance, tmp_path, hold_dataset):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 2, horizon=KILL_HORIZON)
    with RayPool(store.path, tmp_path, 1) as pool:
        episode = wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "an episode")
        killed = wait_for(lambda: claimed_by_pool(pool, episode), what="the claim report")
        assert episode.index == 0 and killed.alive
        os.kill(killed.pid, signal.SIGKILL)
        rerun = wait_for(
            lambda: (e := store.get_episode(job_id, 0)).attempts == 2 and e,
            RAY_WAIT_S,
            "episode 0 to run again",
        )
        assert rerun.error.startswith("worker died: ")
        assert f"(worker {killed.name}, pid {killed.pid}) while running episode 0" in rerun.error
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to finish")
        (replacement,) = pool.workers()
    assert replacement.restarts == 1 and replacement.pid != killed.pid
    assert killed.name.endswith(":w0.0")
    assert replacement.name == killed.name.removesuffix("0.0") + "0.1"
    assert store.get_job(job_id).status == "completed"
    episodes = store.episodes(job_id)
    assert [(e.status, e.attempts, e.worker) for e in episodes] == [
        ("completed", 2, replacement.name),
        ("completed", 1, replacement.name),
    ]
    assert sorted(p.name for p in (tmp_path / job_id / "episodes").iterdir()) == [
        "episode_0000.hdf5",
        "episode_0001.hdf5",
    ]
    assert json.loads((tmp_path / job_id / "stats.json").read_text())["Num_Episode"] == 2
    store.close()


def test_an_actor_that_crashes_on_the_last_attempt_fails_the_episode(
    ray_instance, tmp_path, hold_dataset
):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 1, horizon=LONG_HORIZON)
    with RayPool(store.path, tmp_path, 1, max_attempts=1, grace_s=0.0) as pool:
        episode = wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "the episode")
        crashed = wait_for(lambda: claimed_by_pool(pool, episode), what="the claim report")
        os.kill(crashed.pid, signal.SIGSEGV)
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to fail")
    episode = store.get_episode(job_id, 0)
    assert episode.status == "failed" and episode.attempts == 1
    assert episode.error.startswith("worker died: ") and crashed.name in episode.error
    job = store.get_job(job_id)
    assert job.status == "failed" and "worker died" in job.error
    store.close()


def test_close_abandons_the_running_episode_back_to_the_queue(ray_instance, tmp_path, hold_dataset):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 2, horizon=LONG_HORIZON)
    pool = RayPool(store.path, tmp_path, 1, grace_s=0.0)
    pool.start()
    episode = wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "an episode to run")
    wait_for(lambda: claimed_by_pool(pool, episode), what="the claim report")
    pool.close()
    assert not any(w.alive for w in pool.workers())
    assert store.episodes(job_id, status="running") == []
    assert [(e.status, e.attempts) for e in store.episodes(job_id)] == [
        ("queued", 1),
        ("queued", 0),
    ]
    assert "interrupted" in store.get_episode(job_id, 0).error
    pool.close()  # idempotent
    store.close()


def test_the_server_runs_a_job_on_ray(ray_instance, tmp_path):
    settings = Settings(
        runs_dir=tmp_path, backend="ray", workers=1, token=None, shutdown_grace_s=0.0
    )
    server = start_server(settings)
    try:
        with server.client(token=None) as client:
            assert client.get("/api/health").json()["backend"] == "ray"
            body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 20}
            response = client.post("/api/jobs", json=body)
            assert response.status_code == 201, response.text
            job = wait_for_job(client, response.json()["id"], RAY_WAIT_S)
            assert job["status"] == "completed", job["error"]
            assert job["progress"]["completed"] == 2 and job["stats"]["Num_Episode"] == 2
    finally:
        server.stop()
    with Store(settings.store_path) as store:
        episodes = store.episodes(job["id"])
        assert [(e.status, e.attempts) for e in episodes] == [("completed", 1)] * 2
    assert ray_instance.is_initialized()
