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

import h5py
import pytest

from dexdash.api import Settings, create_app
from dexdash.errors import DexdashError
from dexdash.jobs import EpisodeRow, PromptRow
from dexdash.jobs.ray_pool import RAY_MISSING, RayPool, parse_resources
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import WorkerInfo
from dexdash.rollout.plan import RunPlan
from dexdash.seeding import derive_seed
from tests.helpers.jobs import ENV_ARGS, LONG_HORIZON, add_job, running_episode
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


def test_a_cancelled_job_stops_its_episode_on_the_actor_within_a_step(
    ray_instance, tmp_path, hold_dataset
):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, f"replay:{hold_dataset}", 2, horizon=LONG_HORIZON)
    with RayPool(store.path, tmp_path, 1) as pool:
        episode = wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "an episode")
        wait_for(lambda: claimed_by_pool(pool, episode), what="the claim report")
        store.cancel_job(job_id)
        stopped = wait_for(
            lambda: (e := store.get_episode(job_id, 0)).finished_at is not None and e,
            RAY_WAIT_S,
            "the running episode to stop",
        )
        # The same actor goes on: it was told to stop the episode, not lost.
        wait_for(lambda: pool.workers()[0].episode_index is None, what="the actor to be idle")
        (worker,) = pool.workers()
        assert worker.alive and worker.restarts == 0
    assert stopped.status == "cancelled" and stopped.attempts == 1
    assert stopped.error.startswith("cancelled: job ")
    assert "before its next control step" in stopped.error
    assert store.get_episode(job_id, 1).status == "cancelled"
    assert not (tmp_path / job_id / "episodes").exists()  # nothing was recorded for it
    store.close()


def test_an_actor_runs_a_batch_whose_rows_get_the_next_index_from_the_server(
    ray_instance, tmp_path
):
    store = Store(tmp_path / "store.sqlite")
    job_id = add_job(store, "expert", 5, horizon=40, batch_size=2)
    with RayPool(store.path, tmp_path, 1) as pool:
        batch = wait_for(
            lambda: (w := pool.workers()[0]).episodes == 2 and w, RAY_WAIT_S, "a batch of two"
        )
        assert batch.job_id == job_id
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to finish")
        (worker,) = pool.workers()
    assert store.get_job(job_id).status == "completed"
    episodes = store.episodes(job_id)
    assert [(e.status, e.attempts, e.worker) for e in episodes] == [
        ("completed", 1, worker.name)
    ] * 5
    for e in episodes:
        with h5py.File(tmp_path / job_id / e.artifacts["hdf5"]) as f:
            assert f[f"data/demo_{e.index}"].attrs["seed"] == e.seed == derive_seed(3, e.index)
    assert json.loads((tmp_path / job_id / "stats.json").read_text())["Num_Episode"] == 5
    store.close()


def test_an_agent_the_actor_cannot_load_fails_the_job_with_its_traceback(ray_instance, tmp_path):
    store = Store(tmp_path / "store.sqlite")
    broken = tmp_path / "broken.hdf5"
    broken.write_bytes(b"not an HDF5 file")
    job_id = add_job(store, f"replay:{broken}", 2, horizon=10)
    missing = add_job(store, f"replay:{tmp_path / 'missing.hdf5'}", 1, horizon=10)
    with RayPool(store.path, tmp_path, 1) as pool:
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to fail")
        wait_for(lambda: store.get_job(missing).finished, RAY_WAIT_S, "the other job to fail")
        assert pool.workers()[0].restarts == 0
    job = store.get_job(job_id)
    assert job.status == "failed"
    assert "could not be loaded" in job.error and "broken.hdf5" in job.error
    assert [e.status for e in store.episodes(job_id)] == ["failed", "cancelled"]
    error = (tmp_path / job_id / "errors" / "episode_0000.txt").read_text()
    assert error == store.get_episode(job_id, 0).error
    assert "dexdash/jobs/ray_actor.py" in error  # the actor's own traceback, carried over
    # A file the server does not have is refused before it reaches an actor.
    assert store.get_job(missing).status == "failed"
    assert "no such file" in store.get_job(missing).error
    assert "on the server, which sends it to the actors' nodes" in store.get_job(missing).error
    store.close()


def test_ray_resources_are_a_json_object_of_amounts():
    assert parse_resources(None) == {"CPU": 1.0}
    assert parse_resources('{"GPU": 1}') == {"CPU": 1.0, "GPU": 1.0}
    assert parse_resources({"CPU": 2, "dexdash_node": 0.5}) == {"CPU": 2.0, "dexdash_node": 0.5}
    for bad, why in (
        ("GPU=1", "a JSON object of Ray resources per worker"),
        ("[1]", "a JSON object of Ray resources per worker"),
        ('{"GPU": -1}', "an amount >= 0; got 'GPU': -1"),
        ('{"GPU": "one"}', "an amount >= 0; got 'GPU': 'one'"),
        ('{"GPU": true}', "an amount >= 0; got 'GPU': True"),
    ):
        with pytest.raises(DexdashError, match=re.escape(why)):
            parse_resources(bad)


def test_ray_resources_need_the_ray_backend_and_must_parse(tmp_path):
    refused = """--ray_resources '{"GPU": 1}' needs --backend ray"""
    with pytest.raises(DexdashError, match=re.escape(refused)):
        create_app(Settings(runs_dir=tmp_path, ray_resources='{"GPU": 1}'))
    with pytest.raises(DexdashError, match="--ray_resources is a JSON object"):
        create_app(Settings(runs_dir=tmp_path, backend="ray", ray_resources="GPU"))


def test_a_pool_whose_actors_no_node_can_place_says_what_they_ask_for(ray_instance, tmp_path):
    pool = RayPool(
        tmp_path / "store.sqlite", tmp_path, 1, resources={"gpu_node": 1}, start_timeout_s=2.0
    )
    with pytest.raises(DexdashError) as raised:
        pool.start()
    message = str(raised.value)
    assert "did not start worker" in message and "within 2 s" in message
    assert "an actor of CPU 1, gpu_node 1 (--ray_resources)" in message
    assert "the cluster has CPU 2, gpu_node 0 for 1 workers" in message


def _real_robot_job(store: Store, dataset, n: int) -> str:
    """A job of `n` real-robot stand-in episodes replaying `dataset`; its id."""
    plan = RunPlan(
        agent=f"replay:{dataset}", algo_name="replay", horizon=LONG_HORIZON, seed=3,
        env_args={**ENV_ARGS, "env_kwargs": {"real": True}}, n_rollouts=n, real=True,
    )  # fmt: skip
    seeds = [plan.episode_seed(i) for i in range(n)]
    return store.create_job(new_job(plan.to_json(), n_episodes=n, seeds=seeds, real=True)).id


def _pending(store: Store, job_id: str, kind: str, index: int | None) -> PromptRow:
    return wait_for(
        lambda: (p := store.prompts.pending(job_id, kind)) and p.episode_index == index and p,
        RAY_WAIT_S,
        f"a {kind} prompt for episode {index}",
    )


def test_a_real_robot_episode_on_an_actor_asks_the_servers_operator(
    ray_instance, tmp_path, hold_dataset
):
    store = Store(tmp_path / "store.sqlite")
    job_id = _real_robot_job(store, hold_dataset, 2)

    def pending(kind: str, index: int | None) -> PromptRow:
        return _pending(store, job_id, kind, index)

    with RayPool(store.path, tmp_path, 1) as pool:
        store.prompts.answer(pending("ready", 0).id, True, by="op")
        wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "episode 0 to run")
        store.prompts.answer(pending("stop", 0).id, True, by="op")  # asked before every step
        store.prompts.answer(pending("label", 0).id, {"success": True}, by="op")
        pending("ready", 1)
        store.cancel_job(job_id)
        wait_for(lambda: store.get_job(job_id).finished, RAY_WAIT_S, "the job to end")
        assert pool.workers()[0].restarts == 0
    first = store.get_episode(job_id, 0)
    assert first.status == "completed" and first.stats["stopped_early"] is True
    assert (first.success, first.label_source, first.label_history[-1].by) == (
        True,
        "operator",
        "op",
    )
    with h5py.File(tmp_path / job_id / first.artifacts["hdf5"]) as f:
        assert f["data/demo_0"].attrs["labelled_by"] == "op"
    assert store.get_episode(job_id, 1).status == "cancelled"
    store.close()


def test_a_real_robot_episode_cancelled_at_its_label_on_an_actor_is_kept_unlabelled(
    ray_instance, tmp_path, hold_dataset
):
    store = Store(tmp_path / "store.sqlite")
    job_id = _real_robot_job(store, hold_dataset, 1)
    with RayPool(store.path, tmp_path, 1):
        store.prompts.answer(_pending(store, job_id, "ready", 0).id, True, by="op")
        wait_for(lambda: running_episode(store, job_id), RAY_WAIT_S, "episode 0 to run")
        store.prompts.answer(_pending(store, job_id, "stop", 0).id, True, by="op")
        _pending(store, job_id, "label", 0)  # nobody labels it
        store.cancel_job(job_id)
        kept = wait_for(
            lambda: (e := store.get_episode(job_id, 0)).status != "running" and e,
            RAY_WAIT_S,
            "episode 0 recorded",
        )
    assert kept.status == "cancelled" and "kept, unlabelled" in (kept.error or "")
    assert kept.verdict is None and kept.stats is not None
    assert kept.stats["label_source"] == "unlabelled"
    with h5py.File(tmp_path / job_id / kept.artifacts["hdf5"]) as f:
        demo = f["data/demo_0"]
        assert demo["actions"].shape[0] == kept.stats["steps"]
        assert demo.attrs["label_source"] == "unlabelled" and "success" not in demo.attrs
    store.close()
