"""`RayPool` on a real multi-node Ray cluster on this machine (`tests.helpers.ray_cluster`):
a head with no CPUs, and worker nodes whose processes run as another Unix user that cannot
read the runs directory (0700, root's). Jobs run on those nodes' actors with every file
written by the server; a node is lost mid-job and another takes over; the server itself is
killed mid-job and its restart finishes the job."""

from __future__ import annotations

import json
import logging
import os
import pwd
import signal
import subprocess
from pathlib import Path

import pytest

from dexdash.jobs.ray_pool import RayPool
from dexdash.jobs.ray_wire import file_digest
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from dexdash.rollout.plan import RunPlan, VideoPlan
from dexdash.viz.channel import PoseFrame, PoseReceiver
from tests.helpers.jobs import ENV_ARGS, add_job, running_episode
from tests.helpers.server import serve_process, wait_for_job
from tests.helpers.waiting import wait_for

ray = pytest.importorskip("ray")
if os.geteuid() != 0:
    pytest.skip("runs Ray nodes as another Unix user: needs root", allow_module_level=True)

from tests.helpers.ray_cluster import NODE_USER, RayCluster, prepare_node_user  # noqa: E402

# Steps of an episode that holds still (about 2 ms each): seconds, so that its node can be
# lost while it runs.
LOSS_HORIZON = 1_500
WAIT_S = 240.0  # a bound on waits for Ray (nodes starting, actors placed) on a loaded machine


@pytest.fixture(scope="module")
def cluster():
    prepare_node_user()
    with pytest.MonkeyPatch.context() as patch, RayCluster() as cluster:
        cluster.start_head()
        # This process is the server: it joins the cluster as its driver, with its token.
        patch.setenv("RAY_AUTH_TOKEN", cluster.token)
        ray.init(address=cluster.address, logging_level=logging.WARNING)
        try:
            yield cluster
        finally:
            ray.shutdown()
            patch.undo()
            # Ray keeps the token it read for the process: the next tests' local instance
            # has its own.
            from ray._raylet import AuthenticationTokenLoader

            AuthenticationTokenLoader.instance().reset_cache()


def alive_nodes_with_cpus() -> list[str]:
    return [n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("CPU", 0) > 0]


def process_user(pid: int) -> str:
    """The user a process runs as (its real uid)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Uid:"):
            return pwd.getpwuid(int(line.split()[1])).pw_name
    raise AssertionError(f"no Uid line for pid {pid}")


def can_read_as(user: str, path: Path) -> bool:
    command = ["runuser", "-u", user, "--", "ls", str(path)]
    return subprocess.run(command, capture_output=True).returncode == 0


def video_job(store: Store, n: int) -> str:
    plan = RunPlan(
        agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=30, seed=5,
        n_rollouts=n, video=VideoPlan(("agentview",), 48, 48, 20.0), video_skip=5,
    )  # fmt: skip
    seeds = [plan.episode_seed(i) for i in range(n)]
    return store.create_job(new_job(plan.to_json(), n_episodes=n, seeds=seeds)).id


def frames_of(receiver: PoseReceiver, job_id: str) -> list[PoseFrame]:
    frames = []
    while (frame := receiver.recv(timeout_s=0.5)) is not None:
        if isinstance(frame, PoseFrame) and frame.meta.job_id == job_id:
            frames.append(frame)
    return frames


def test_jobs_run_on_other_nodes_and_survive_losing_one(cluster, tmp_path, hold_dataset):
    runs = tmp_path / "runs"
    runs.mkdir(mode=0o700)
    assert not can_read_as(NODE_USER, runs)
    # The replay dataset is the server's too: the nodes cannot read it, it is shipped.
    dataset = runs / "hold.hdf5"
    dataset.write_bytes(hold_dataset.read_bytes())
    node_a = cluster.add_node("node-a")
    wait_for(lambda: len(alive_nodes_with_cpus()) == 1, WAIT_S, "node a to join")
    store = Store(runs / "dexdash.sqlite")
    with PoseReceiver() as viewer:
        first = video_job(store, 3)
        pool = RayPool(store.path, runs, 1, address=cluster.address, viewer_address=viewer.address)
        with pool:
            (worker,) = pool.workers()
            assert process_user(worker.pid) == NODE_USER
            assert worker.pid in node_a.pids()
            wait_for(lambda: store.get_job(first).finished, WAIT_S, "the first job")
            assert store.get_job(first).status == "completed", store.get_job(first).error
            frames = frames_of(viewer, first)
            assert frames and {f.meta.worker for f in frames} == {worker.name}
            assert {f.meta.episode_index for f in frames} == {0, 1, 2}

            second = add_job(store, f"replay:{dataset}", 2, horizon=LOSS_HORIZON)
            running = wait_for(lambda: running_episode(store, second), WAIT_S, "an episode")
            assert running.index == 0 and running.worker == worker.name
            node_a.kill()
            lost = wait_for(
                lambda: (e := store.get_episode(second, 0)).status == "queued" and e.error and e,
                WAIT_S,
                "the lost node's episode to be queued again",
            )
            assert lost.attempts == 1 and lost.error.startswith("worker died: ")
            assert f"(worker {worker.name}, pid {worker.pid}) while running episode 0" in lost.error
            wait_for(lambda: not alive_nodes_with_cpus(), WAIT_S, "the head to see node a lost")
            assert store.get_episode(second, 1).status == "queued"  # no node to run it

            node_b = cluster.add_node("node-b")
            wait_for(lambda: store.get_job(second).finished, WAIT_S, "the second job")
            (replacement,) = pool.workers()
            # Once, or more when Ray placed a replacement on node a before it saw it lost.
            assert replacement.restarts >= 1 and replacement.name != worker.name
            assert process_user(replacement.pid) == NODE_USER
            assert replacement.pid in node_b.pids()
    store_second = store.get_job(second)
    assert store_second.status == "completed", store_second.error
    assert [(e.status, e.attempts, e.worker) for e in store.episodes(second)] == [
        ("completed", 2, replacement.name),
        ("completed", 1, replacement.name),
    ]
    for episode in store.episodes(first):
        assert (episode.status, episode.attempts, episode.worker) == ("completed", 1, worker.name)
        assert set(episode.artifacts) == {"hdf5", "video"}
        for name in episode.artifacts.values():
            assert (runs / first / name).stat().st_size > 0
    # Every file of both jobs is the server's (root's), in a directory the nodes cannot read.
    files = [p for job in (first, second) for p in (runs / job).rglob("*") if p.is_file()]
    assert {p.relative_to(runs).as_posix() for p in files} >= {
        f"{first}/stats.json",
        f"{first}/videos/episode_0002.mp4",
        f"{second}/episodes/episode_0001.hdf5",
    }
    assert {p.stat().st_uid for p in files} == {0}
    assert json.loads((runs / second / "stats.json").read_text())["Num_Episode"] == 2
    # The dataset reached the nodes through Ray, into their cache named by its content.
    cache = Path("/tmp") / f"dexdash-shipped-{pwd.getpwnam(NODE_USER).pw_uid}"
    assert (cache / file_digest(dataset) / "hold.hdf5").read_bytes() == dataset.read_bytes()
    store.close()


def test_a_server_killed_mid_job_on_the_cluster_loses_no_finished_episode(
    cluster, tmp_path, hold_dataset
):
    if not alive_nodes_with_cpus():
        cluster.add_node("node-c")
        wait_for(alive_nodes_with_cpus, WAIT_S, "node c to join")
    runs = tmp_path / "runs"
    runs.mkdir(mode=0o700)
    dataset = runs / "hold.hdf5"
    dataset.write_bytes(hold_dataset.read_bytes())
    args = ("--backend", "ray", "--ray_address", cluster.address, "--ray_resources", '{"CPU": 1}')
    env = {**os.environ, "RAY_AUTH_TOKEN": cluster.token, "RAY_USAGE_STATS_ENABLED": "0"}
    body = {"agent": f"replay:{dataset}", "n_rollouts": 4, "horizon": 600}
    with serve_process(runs, *args, workers=1, env=env) as (process, client):
        job_id = client.post("/api/jobs", json=body).json()["id"]

        def one_done_one_running() -> bool:
            progress = client.get(f"/api/jobs/{job_id}").json()["progress"]
            return progress["completed"] >= 1 and progress["running"] >= 1

        wait_for(one_done_one_running, WAIT_S, "an episode completed and another running")
        process.send_signal(signal.SIGKILL)
        process.wait(30)
    with Store(runs / "dexdash.sqlite") as store:
        before = {e.index: e for e in store.episodes(job_id)}
    done_before = {i for i, e in before.items() if e.status == "completed"}
    cut_short = {i for i, e in before.items() if e.status == "running"}
    assert done_before and cut_short

    with serve_process(runs, *args, workers=1, env=env) as (process, client):
        job = wait_for_job(client, job_id, WAIT_S)
        assert job["status"] == "completed", job["error"]
    with Store(runs / "dexdash.sqlite") as store:
        after = {e.index: e for e in store.episodes(job_id)}
    assert all(e.status == "completed" for e in after.values())
    for i in done_before:  # recorded before the kill: never run again
        assert (after[i].attempts, after[i].finished_at) == (1, before[i].finished_at)
    for i in cut_short:  # run again from the start
        assert after[i].attempts == before[i].attempts + 1
    files = [p for p in (runs / job_id).rglob("*") if p.is_file()]
    assert {p.name for p in files if p.suffix == ".hdf5"} == {
        f"episode_{i:04d}.hdf5" for i in range(4)
    }
    assert {p.stat().st_uid for p in files} == {0}


def test_workers_go_to_the_nodes_that_have_what_they_ask_for(cluster, tmp_path):
    if not alive_nodes_with_cpus():  # a node without GPUs beside the one with
        cluster.add_node("node-d")
    gpu_node = cluster.add_node("node-gpu", cpus=2, gpus=1)

    def with_gpus() -> list[str]:
        return [n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("GPU")]

    wait_for(with_gpus, WAIT_S, "the GPU node to join")
    wait_for(lambda: len(alive_nodes_with_cpus()) >= 2, WAIT_S, "both nodes")
    runs = tmp_path / "runs"
    runs.mkdir(mode=0o700)
    store = Store(runs / "dexdash.sqlite")
    job_id = add_job(store, "expert", 2, horizon=20)
    with RayPool(store.path, runs, 1, address=cluster.address, resources={"GPU": 1}) as pool:
        (worker,) = pool.workers()
        assert worker.pid in gpu_node.pids()  # the one node with a GPU (as Ray counts)
        wait_for(lambda: not ray.available_resources().get("GPU"), WAIT_S, "the GPU taken")
        wait_for(lambda: store.get_job(job_id).finished, WAIT_S, "the job")
    assert store.get_job(job_id).status == "completed"
    assert {e.worker for e in store.episodes(job_id)} == {worker.name}
    gpu_node.stop()
    store.close()
