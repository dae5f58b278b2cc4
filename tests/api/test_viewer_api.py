"""The live viewer through the server: workers publish, `GET /api/viewer` sees the running
episode, `POST /api/viewer/show` picks an episode (live, then its replay)."""

from __future__ import annotations

import httpx

from tests.helpers.server import wait_for_job
from tests.helpers.viser_client import ViserTestClient
from tests.helpers.waiting import wait_for

# Steps of an episode that holds still (about 2 ms each): one runs far longer than a test.
LONG_HORIZON = 20_000


def test_the_viewer_shows_a_running_episode_then_its_replay(client, hold_dataset):
    viewer = client.get("/api/viewer").json()
    assert viewer["enabled"] and viewer["url"].startswith("http://127.0.0.1:")
    assert httpx.get(viewer["url"]).status_code == 200  # viser serves its page

    body = {"agent": f"replay:{hold_dataset}", "n_rollouts": 1, "horizon": LONG_HORIZON}
    job_id = client.post("/api/jobs", json=body).json()["id"]

    def running() -> list[dict]:
        live = client.get("/api/viewer").json()["running"]
        return [e for e in live if e["job_id"] == job_id]

    episode = wait_for(running, 60, "frames of the running episode")[0]
    assert episode["episode_index"] == 0 and episode["task"] == "lift_box"
    assert episode["worker"] in {w["name"] for w in client.get("/api/health").json()["workers"]}
    shown = client.post("/api/viewer/show", json={"job_id": job_id, "episode_index": 0})
    assert shown.status_code == 200, shown.text
    assert shown.json() == {"kind": "live", "job_id": job_id, "episode_index": 0}
    assert client.get("/api/viewer").json()["showing"]["job_id"] == job_id

    browser = ViserTestClient(viewer["port"])  # a real websocket client gets the poses
    try:
        browser.wait_for(lambda c: len(c.pose_updates) > 5, 60)
        # The overlay is its own GUI message: it may follow the first poses by a frame.
        browser.wait_for(lambda c: f"job {job_id}" in c.overlay().replace("`", ""), 30)
    finally:
        browser.close()

    client.delete(f"/api/jobs/{job_id}")
    wait_for_job(client, job_id)
    missing = client.post("/api/viewer/show", json={"job_id": "nosuchjob", "episode_index": 5})
    assert missing.status_code == 404, missing.text
    assert "nosuchjob" in missing.json()["detail"]
    assert client.post("/api/viewer/follow").json()["showing"] is None


def test_a_finished_episode_is_shown_as_a_replay(client):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 60, "seed": 2}
    job_id = client.post("/api/jobs", json=body).json()["id"]
    assert wait_for_job(client, job_id)["status"] == "completed"

    def replay() -> dict | None:
        response = client.post("/api/viewer/show", json={"job_id": job_id, "episode_index": 0})
        return response.json() if response.json().get("kind") == "replay" else None

    assert wait_for(replay, 30, "the recording to be found") == {
        "kind": "replay", "job_id": job_id, "episode_index": 0,
    }  # fmt: skip
    bad = client.post("/api/viewer/show", json={"job_id": job_id, "episode_index": -1})
    assert bad.status_code == 422
    client.post("/api/viewer/follow")


def test_the_viewer_shows_every_row_of_a_batch(client, hold_dataset):
    body = {
        "agent": f"replay:{hold_dataset}", "n_rollouts": 3, "horizon": LONG_HORIZON,
        "batch_size": 3, "workers": 3,
    }  # fmt: skip
    job_id = client.post("/api/jobs", json=body).json()["id"]

    def rows() -> set[int]:
        live = client.get("/api/viewer").json()["running"]
        found = {e["episode_index"] for e in live if e["job_id"] == job_id}
        return found if len(found) == 3 else set()

    assert wait_for(rows, 60, "frames of the batch's three episodes") == {0, 1, 2}
    shown = client.post("/api/viewer/show", json={"job_id": job_id, "episode_index": 2})
    assert shown.json() == {"kind": "live", "job_id": job_id, "episode_index": 2}
    client.delete(f"/api/jobs/{job_id}")
    wait_for_job(client, job_id)
    client.post("/api/viewer/follow")
