"""Jobs through the real server: submit, follow the events, results and files; cancel;
fair scheduling; a worker killed mid-episode."""

from __future__ import annotations

import io
import json
import os
import signal
import time

import h5py
import imageio

from dexdash.seeding import derive_seed
from tests.helpers.replay import REPLAY_SEED
from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for

# Steps of an episode that holds still (about 2 ms each): one runs far longer than a test.
LONG_HORIZON = 20_000


def test_a_job_runs_to_completion_with_events_stats_and_artifacts(client, events):
    body = {
        "agent": "expert",
        "env": "lift_box",
        "n_rollouts": 3,
        "horizon": 80,
        "seed": 5,
        "video": True,
        "camera_names": ["agentview"],
        "camera_height": 64,
        "camera_width": 64,
    }
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["status"] == "queued" and job["n_episodes"] == 3
    assert job["spec"]["seed"] == 5 and job["spec"]["horizon"] == 80
    job_id = job["id"]

    job = wait_for_job(client, job_id)
    assert job["status"] == "completed", job["error"]
    assert job["progress"]["completed"] == 3
    stats = job["stats"]
    assert stats["Num_Episode"] == 3
    assert 0.0 <= stats["Success_Rate"] <= 1.0
    lo, hi = stats["Success_Rate_CI95"]
    assert lo <= stats["Success_Rate"] <= hi
    assert job["success_rate_ci95"] == [lo, hi]

    wait_for(lambda: events.of("job", id=job_id, status="completed"), 10, "the final job event")
    done = events.of("episode", job_id=job_id, status="completed")
    assert sorted(e["index"] for e in done) == [0, 1, 2]
    assert events.of("episode", job_id=job_id, status="running")
    assert events.content_type.startswith("text/event-stream")

    episodes = client.get(f"/api/jobs/{job_id}/episodes").json()
    assert episodes["count"] == 3
    for episode in episodes["data"]:
        assert episode["seed"] == derive_seed(5, episode["index"])
        assert episode["stats"]["steps"] <= 80 and "policy_latencies_s" not in episode["stats"]
        assert set(episode["artifacts"]) >= {"hdf5", "video"}

    names = {a["name"] for a in client.get(f"/api/jobs/{job_id}/artifacts").json()["data"]}
    assert {"stats.json", "episodes/episode_0002.hdf5", "videos/episode_0002.mp4"} <= names
    on_disk = client.get(f"/api/jobs/{job_id}/artifacts/stats.json")
    assert on_disk.status_code == 200
    assert on_disk.json()["Num_Episode"] == 3
    assert len(on_disk.json()["episodes"]) == 3
    hdf5 = client.get(f"/api/jobs/{job_id}/artifacts/episodes/episode_0001.hdf5")
    assert hdf5.status_code == 200
    with h5py.File(io.BytesIO(hdf5.content)) as f:
        assert f["data/demo_1/actions"].shape[1] == 46
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "lift_box"
    video = client.get(f"/api/jobs/{job_id}/artifacts/videos/episode_0000.mp4")
    assert video.headers["content-type"] == "video/mp4"
    frames = imageio.v3.imread(video.content, extension=".mp4")
    assert frames.shape[1:] == (64, 64, 3)

    listed = client.get("/api/jobs", params={"status": "completed"}).json()
    assert job_id in [j["id"] for j in listed["data"]]
    assert all(j["stats"] is None for j in listed["data"])


def test_cancel_stops_running_episodes_and_keeps_finished_ones(client, expert_then_hold_dataset):
    body = {
        "agent": f"replay:{expert_then_hold_dataset}",
        "env": "lift_box",
        "n_rollouts": 4,
        "horizon": LONG_HORIZON,
        "seed": REPLAY_SEED,
    }
    job_id = client.post("/api/jobs", json=body).json()["id"]

    def first_done_and_one_running() -> bool:
        progress = client.get(f"/api/jobs/{job_id}").json()["progress"]
        return progress["completed"] == 1 and progress["running"] >= 1

    wait_for(first_done_and_one_running, 30, "episode 0 done and another running")
    t_cancel = time.time()
    response = client.delete(f"/api/jobs/{job_id}")
    assert response.status_code == 200
    assert response.json()["status"] == "cancelled"

    def none_running() -> list | None:
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        return None if any(e["status"] == "running" for e in episodes) else episodes

    episodes = wait_for(none_running, 5, "the running episodes to stop")
    assert [e["status"] for e in episodes] == ["completed", "cancelled", "cancelled", "cancelled"]
    assert episodes[0]["success"] is True
    stopped = [e for e in episodes[1:] if e["started_at"] is not None]
    assert stopped, "an episode was running when the job was cancelled"
    for episode in stopped:
        assert episode["finished_at"] - t_cancel < 2.0
        assert "cancelled" in episode["error"]
    job = client.get(f"/api/jobs/{job_id}").json()
    assert job["status"] == "cancelled"
    assert job["stats"]["Num_Episode"] == 1
    assert client.delete(f"/api/jobs/{job_id}").status_code == 200  # again: no change


def test_two_jobs_share_the_workers_fairly(client):
    body = {"agent": "expert", "env": "lift_box", "horizon": 60, "seed": 1}
    big = client.post("/api/jobs", json={**body, "n_rollouts": 6}).json()["id"]
    small = client.post("/api/jobs", json={**body, "n_rollouts": 2}).json()["id"]
    wait_for_job(client, big)
    wait_for_job(client, small)

    def starts(job_id: str) -> list[float]:
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        assert all(e["status"] == "completed" for e in episodes)
        return sorted(e["started_at"] for e in episodes)

    big_starts, small_starts = starts(big), starts(small)
    # The small job did not wait for the big one: both of its episodes started before the
    # big job's last two did.
    assert small_starts[-1] < big_starts[-2]


def test_a_killed_worker_is_replaced_and_its_episode_run_again(client, hold_dataset):
    body = {
        "agent": f"replay:{hold_dataset}",
        "env": "lift_box",
        "n_rollouts": 1,
        "horizon": 1500,
        "seed": 2,
    }
    job_id = client.post("/api/jobs", json=body).json()["id"]

    def running_worker() -> dict | None:
        for worker in client.get("/api/health").json()["workers"]:
            if worker["job_id"] == job_id and worker["alive"]:
                return worker
        return None

    worker = wait_for(running_worker, 30, "a worker to run the episode")
    episode = client.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
    assert episode["status"] == "running" and episode["worker"] == worker["name"]
    os.kill(worker["pid"], signal.SIGKILL)

    job = wait_for_job(client, job_id, timeout_s=60)
    assert job["status"] == "completed", job["error"]
    episode = client.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
    assert episode["attempts"] == 2 and episode["error"] is None
    assert episode["stats"]["steps"] == 1500
    slots = {w["slot"]: w for w in client.get("/api/health").json()["workers"]}
    replaced = slots[worker["slot"]]
    assert replaced["alive"] and replaced["pid"] != worker["pid"] and replaced["restarts"] >= 1


def test_a_job_runs_its_episodes_in_batches(client):
    response = client.post(
        "/api/jobs",
        json={"agent": "demo", "n_rollouts": 6, "seed": 0, "horizon": 30, "batch_size": 4},
    )
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["spec"]["batch_size"] == 4
    done = wait_for_job(client, job["id"], 120)
    assert done["status"] == "completed" and done["progress"]["completed"] == 6
    episodes = client.get(f"/api/jobs/{job['id']}/episodes").json()["data"]
    assert all(e["attempts"] == 1 for e in episodes)
    default = client.post("/api/jobs", json={"agent": "demo", "n_rollouts": 2, "horizon": 5})
    assert default.json()["spec"]["batch_size"] == 2  # 16 for a network, at most the episodes
    refused = client.post(
        "/api/jobs",
        json={"agent": "expert", "env": "lift_box", "env_kwargs": {"real": True}, "batch_size": 2},
    )
    assert refused.status_code == 422
    assert "a real robot runs one episode at a time" in refused.json()["detail"]
