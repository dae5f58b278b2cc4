"""What the server refuses (bad specs, unknown ids, no token, paths out of a job's folder)
and what it tells about itself (health, tasks, the OpenAPI schema)."""

from __future__ import annotations

import http.client
import itertools
import os
from urllib.parse import urlsplit

import pytest

from dexdash.contract import ACTION_DIM, CAMERAS
from dexdash.sim.tasks import task_types
from tests.helpers.server import EventReader, no_new_jobs, wait_for_job
from tests.helpers.waiting import wait_for

GOOD = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 10, "seed": 0}


@pytest.mark.parametrize(
    ("change", "names"),
    [
        ({"env": "stack_cups"}, ["--env", "stack_cups", "lift_box"]),
        ({"camera_names": ["agentview", "nope"]}, ["--camera_names", "'nope'", "agentview"]),
        ({"agent": "/tmp/no/such/policy.pth"}, ["--agent", "no such file"]),
        ({"agent": ""}, ["--agent"]),
        ({"n_rollouts": 0}, ["--n_rollouts", ">= 1"]),
        ({"n_rollouts": -3}, ["--n_rollouts"]),
        ({"horizon": 0}, ["--horizon", ">= 1"]),
        ({"workers": 0}, ["--workers", ">= 1"]),
        ({"dp_eval_steps": 5}, ["--dp_eval_steps", "diffusion_policy"]),
        ({"env": None}, ["--env", "does not say which env"]),
        ({"env_kwargs": {"bogus": 1}}, ["--env_kwargs", "bogus", "hand_convention"]),
        ({"env_kwargs": {"real": True}, "workers": 2}, ["--workers 2", "real-robot job"]),
        ({"video": True, "camera_height": 63}, ["camera_height", "even"]),
        ({"n_rollouts": 10**9}, ["--n_rollouts", "<= 10000"]),
        ({"trust_checkpoint": True}, ["trust_checkpoint", "safe loader"]),
        ({"video_path": "/tmp/x.mp4"}, ["video_path", "video: true"]),
        ({"n_rollout": 3}, ["n_rollout", "extra"]),
        ({"n_rollouts": "3"}, ["n_rollouts", "integer"]),
        ({"priority": 10**7}, ["priority"]),
        ({"env_kwargs": {"seed": "x"}}, ["--env_kwargs", "seed", "valid integer"]),
        ({"env_kwargs": {"hand_convention": "zzz"}}, ["hand_convention", "'dexcap'"]),
        ({"env_kwargs": {"camera_height": -1}}, ["camera_height", "greater than or equal to 1"]),
        ({"env_kwargs": {"camera_names": 5}}, ["camera_names", "tuple"]),
        (
            {"env_kwargs": {"pointcloud": True, "pointcloud_points": 10**12}},
            ["pointcloud_points", "less than or equal to 1000000"],
        ),
        ({"env_kwargs": {"real": "yes"}}, ["real", "valid boolean"]),
        ({"horizon": 10**9}, ["--horizon must be <= 100000 on this server"]),
        ({"video": True, "camera_height": 10**6}, ["--camera_height must be <= 4096"]),
        ({"video": True, "camera_width": 2048}, ["--camera_width must be <= 1024 on this server"]),
        ({"env_kwargs": {"camera_height": 2048}}, ["env_kwargs.camera_height must be <= 1024"]),
        (
            {"env_kwargs": {"pointcloud": True, "pointcloud_points": 10**5}},
            ["env_kwargs.pointcloud_points must be <= 65536"],
        ),
        ({"workers": 2**63}, ["--workers must be <= 1024"]),
        ({"seed": 2**63}, ["--seed must be <= 9223372036854775807"]),
        ({"agent": "x" * 5000}, ["agent", "at most 4096 characters"]),
        ({"agent": "/tmp/" + "a" * 300 + ".pth"}, ["--agent", "File name too long"]),
        ({"camera_names": ["agentview"] * 17}, ["camera_names", "at most 16 items"]),
    ],
)
def test_a_bad_spec_is_a_422_naming_the_field_and_stores_nothing(client, change, names):
    with no_new_jobs(client):
        response = client.post("/api/jobs", json={**GOOD, **change})
    assert response.status_code == 422, response.text
    for name in names:
        assert name in response.text


def test_malformed_or_missing_bodies_are_422(client):
    with no_new_jobs(client):
        bad_json = client.post(
            "/api/jobs", content=b'{"agent": ', headers={"Content-Type": "application/json"}
        )
        no_agent = client.post("/api/jobs", json={"n_rollouts": 2})
        not_an_object = client.post("/api/jobs", json=["expert"])
    assert bad_json.status_code == 422 and "json" in bad_json.text.lower()
    assert no_agent.status_code == 422 and "agent" in no_agent.text
    assert not_an_object.status_code == 422


def test_no_input_is_a_server_error(client):
    """The findings of a probe that once got 500s: integers beyond what SQLite stores, text
    that is not valid Unicode, bodies larger than the server reads."""
    job_id = client.post("/api/jobs", json=GOOD).json()["id"]
    wait_for_job(client, job_id)
    surrogate = b'{"agent": "\\ud800", "env": "lift_box"}'
    responses = {
        "offset": client.get("/api/jobs", params={"offset": 2**63}),
        "surrogate": client.post(
            "/api/jobs", content=surrogate, headers={"Content-Type": "application/json"}
        ),
        "prompt_id": client.post(
            f"/api/jobs/{job_id}/operator", json={"action": "stop", "prompt_id": 2**63}
        ),
        "episode": client.post(
            f"/api/jobs/{job_id}/operator",
            json={"action": "label", "success": True, "episode": 2**63},
        ),
        "viewer": client.post("/api/viewer/show", json={"job_id": job_id, "episode_index": 2**63}),
        "body": client.post("/api/jobs", json={**GOOD, "env_kwargs": {"x": "y" * 2**21}}),
    }
    for name, response in responses.items():
        assert 400 <= response.status_code < 500, (name, response.status_code, response.text)
    assert responses["body"].status_code == 413
    assert "DEXDASH_MAX_REQUEST_BYTES" in responses["body"].json()["detail"]
    assert responses["surrogate"].status_code in (403, 422)
    assert "\\ud800" in responses["surrogate"].text  # escaped, not a failed encoding


def test_a_replay_agent_needs_a_demo_per_episode(client, hold_dataset):
    with no_new_jobs(client):
        response = client.post(
            "/api/jobs", json={**GOOD, "agent": f"replay:{hold_dataset}", "n_rollouts": 5}
        )
    assert response.status_code == 422
    assert "--n_rollouts 5" in response.text and "holds 4" in response.text


def test_unknown_ids_and_filters(client):
    for response in (
        client.get("/api/jobs/nosuchjob"),
        client.delete("/api/jobs/nosuchjob"),
        client.get("/api/jobs/nosuchjob/episodes"),
        client.get("/api/jobs/nosuchjob/artifacts/stats.json"),
    ):
        assert response.status_code == 404
        assert response.json() == {"detail": "unknown job 'nosuchjob'", "error": "UnknownJobError"}
    bad_status = client.get("/api/jobs", params={"status": "done"})
    assert bad_status.status_code == 422
    assert "unknown job status 'done'" in bad_status.text and "completed" in bad_status.text
    assert client.get("/api/jobs", params={"limit": 0}).status_code == 422


def test_cancelling_a_finished_job_is_a_409(client):
    job_id = client.post("/api/jobs", json=GOOD).json()["id"]
    assert wait_for_job(client, job_id)["status"] == "completed"
    response = client.delete(f"/api/jobs/{job_id}")
    assert response.status_code == 409
    assert "already completed" in response.json()["detail"]


def test_mutating_requests_need_the_token(server, client):
    with server.client(token=None) as anonymous, server.client(token="wrong") as wrong:
        with no_new_jobs(client):
            for c in (anonymous, wrong):
                response = c.post("/api/jobs", json=GOOD)
                assert response.status_code == 401
                assert response.headers["www-authenticate"] == "Bearer"
                assert "Authorization: Bearer" in response.json()["detail"]
        assert anonymous.get("/api/jobs").status_code == 200
        assert anonymous.get("/api/health").status_code == 200
        job_id = client.post("/api/jobs", json=GOOD).json()["id"]
        assert anonymous.delete(f"/api/jobs/{job_id}").status_code == 401
    assert client.get(f"/api/jobs/{job_id}").status_code == 200


def _raw_get(url: str, path: str) -> tuple[int, bytes]:
    """GET `path` exactly as written (httpx would normalise '..' away)."""
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=10)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def test_artifact_names_cannot_leave_the_jobs_folder(server, client):
    job_id = client.post("/api/jobs", json=GOOD).json()["id"]
    wait_for_job(client, job_id)
    base = f"/api/jobs/{job_id}/artifacts/"
    assert _raw_get(server.url, base + "stats.json")[0] == 200
    job_dir = server.settings.runs_dir / job_id
    os.symlink("/etc/passwd", job_dir / "passwd_link")
    for name in (
        "../../etc/passwd",
        "..%2f..%2f..%2fetc%2fpasswd",
        "%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "episodes/../../../../etc/passwd",
        "%2fetc%2fpasswd",
        "passwd_link",
        "..",
        "%00",
    ):
        status, body = _raw_get(server.url, base + name)
        assert status == 400, (name, status, body)
        assert b"root:" not in body
        assert b"leaves the job's folder" in body or b"NUL" in body
    missing = client.get(base + "no_such_file.txt")
    assert missing.status_code == 404 and missing.json()["error"] == "UnknownArtifactError"


def test_health_and_tasks(client):
    health = client.get("/api/health").json()
    assert health["status"] == "ok" and health["backend"] == "local"
    assert len(health["workers"]) == 2
    assert all(w["alive"] and w["pid"] for w in health["workers"])
    tasks = client.get("/api/tasks").json()
    assert [(t["name"], t["description"]) for t in tasks["tasks"]] == [
        (name, cls.description) for name, cls in task_types().items()
    ]
    by_name = {t["name"]: t for t in tasks["tasks"]}
    assert by_name["packaging"]["object_sets"] == ["train", "unseen"]
    assert by_name["lift_box"]["object_sets"] == ["train"]
    assert tasks["cameras"] == list(CAMERAS)
    assert tasks["action_dim"] == ACTION_DIM
    layout = tasks["action_layout"]
    assert layout[0] == {"name": "right_pos", "start": 0, "stop": 3}
    assert [s["stop"] for s in layout][-1] == ACTION_DIM
    assert all(a["stop"] == b["start"] for a, b in itertools.pairwise(layout))


def test_openapi_documents_the_api(client):
    schema = client.get("/openapi.json").json()
    assert {"/api/jobs", "/api/jobs/{job_id}", "/api/events", "/api/tasks"} <= set(schema["paths"])
    assert "JobCreate" in schema["components"]["schemas"]
    # A job and a sweep are refused alike (`SUBMIT_ERRORS`), each with its own 422.
    for path in ("/api/jobs", "/api/sweeps"):
        responses = schema["paths"][path]["post"]["responses"]
        assert {"403", "422", "504", "507"} <= set(responses), path
        assert responses["507"]["description"] == "no space for new work (the disk)"


def test_the_event_stream_beats_and_notices_a_client_leaving(server, client):
    def clients() -> int:
        return client.get("/api/health").json()["event_clients"]

    base = clients()
    reader = EventReader(server.url)
    assert reader.content_type.startswith("text/event-stream")
    assert clients() == base + 1
    wait_for(lambda: reader.heartbeats >= 1, 5, "a heartbeat")
    reader.close()
    wait_for(lambda: clients() == base, 5, "the server to notice the client left")
