"""Checkpoint uploads through the real server: validated safely, stored once, listed, run by
a job; malicious, broken, oversized and badly named uploads refused with nothing stored."""

from __future__ import annotations

from pathlib import Path

import torch

from dexdash.api import Settings
from dexdash.api.uploads import CHECKPOINTS_DIRNAME
from dexdash.policy.agents.files import demo_checkpoint_path
from tests.helpers.policies import claim_member_size, write_bc_checkpoint
from tests.helpers.server import no_new_jobs, start_server, wait_for_job

DEMO_BYTES = demo_checkpoint_path().read_bytes()


class _WritesMarker:
    """Unpickling this object would create `path` (the server must never do it)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


def _upload(client, data: bytes, name: str = "policy.pth"):
    return client.post(
        "/api/checkpoints",
        params={"name": name},
        content=data,
        headers={"Content-Type": "application/octet-stream"},
    )


def _stored(server) -> list[str]:
    folder = server.settings.runs_dir / CHECKPOINTS_DIRNAME
    return sorted(p.name for p in folder.iterdir()) if folder.is_dir() else []


def test_an_uploaded_checkpoint_is_validated_listed_and_run_by_a_job(client):
    response = _upload(client, DEMO_BYTES, "demo_copy.pth")
    assert response.status_code == 201, response.text
    record = response.json()
    assert record["agent"] == f"upload:{record['id']}" and record["name"] == "demo_copy.pth"
    assert record["algo_name"] == "diffusion_policy" and record["env_name"] == "lift_box"
    assert record["size_bytes"] == len(DEMO_BYTES) and not record["builtin"]

    again = _upload(client, DEMO_BYTES, "demo_copy.pth")
    assert again.status_code == 200 and again.json()["id"] == record["id"]

    listed = client.get("/api/checkpoints").json()["data"]
    assert [c["agent"] for c in listed if c["builtin"]] == [
        "demo", "demo_vision", "demo_packaging", "expert",
    ]  # fmt: skip
    assert [c["id"] for c in listed if not c["builtin"]].count(record["id"]) == 1

    body = {"agent": record["agent"], "n_rollouts": 1, "horizon": 8, "seed": 1}
    job = client.post("/api/jobs", json=body)
    assert job.status_code == 201, job.text
    assert job.json()["spec"]["agent_name"] == record["agent"]
    done = wait_for_job(client, job.json()["id"], 120)
    assert done["status"] == "completed", done["error"]
    assert done["stats"]["Num_Episode"] == 1


def test_a_malicious_checkpoint_is_refused_without_running_anything(client, server, tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pth"
    torch.save({"model": _WritesMarker(marker), "algo_name": "bc"}, path)
    before = _stored(server)
    response = _upload(client, path.read_bytes(), "evil.pth")
    assert response.status_code == 422, response.text
    assert "evil.pth" in response.json()["detail"]
    assert "refused" in response.json()["detail"]
    assert not marker.exists()
    assert _stored(server) == before


def test_broken_and_badly_named_uploads_are_refused_and_nothing_is_stored(client, server):
    before = _stored(server)
    cases = [
        (b"not a checkpoint at all", "junk.pth", 422, "junk.pth"),
        (b"", "empty.pth", 422, "empty"),
        (DEMO_BYTES, "../escape.pth", 422, "not allowed"),
        (DEMO_BYTES, "model.txt", 422, "ending in .pth or .pt"),
        (DEMO_BYTES, ".hidden.pth", 422, "not allowed"),
    ]
    for data, name, code, text in cases:
        response = _upload(client, data, name)
        assert response.status_code == code, (name, response.text)
        assert text in response.json()["detail"], (name, response.text)
    response = client.post("/api/checkpoints", content=DEMO_BYTES)
    assert response.status_code == 422 and "name" in response.text
    response = client.post("/api/jobs", json={"agent": "upload:0123456789ab_nope.pth"})
    assert response.status_code == 422
    assert "no such uploaded checkpoint" in response.json()["detail"]
    with server.client(token=None) as anonymous:
        assert _upload(anonymous, DEMO_BYTES).status_code == 401
    assert _stored(server) == before


def test_an_upload_past_the_size_limit_is_refused(tmp_path):
    settings = Settings(runs_dir=tmp_path / "runs", workers=1, max_upload_bytes=1000)
    small = start_server(settings)
    try:
        with small.client(token=None) as client:
            response = _upload(client, DEMO_BYTES)
            assert response.status_code == 413 and "1000 bytes" in response.json()["detail"]

            def chunks():  # no Content-Length: the limit holds while the body streams in
                for start in range(0, 5000, 500):
                    yield DEMO_BYTES[start : start + 500]

            response = client.post(
                "/api/checkpoints", params={"name": "streamed.pth"}, content=chunks()
            )
            assert response.status_code == 413, response.text
        assert _stored(small) == []
    finally:
        small.stop()


def test_a_zip_bomb_is_refused_unread_uploaded_or_named_by_path(client, server, tmp_path):
    """A checkpoint whose members claim gigabytes is a 422 naming the bound, as an upload
    and as a file under the server's checkpoint directories; nothing is stored or queued."""
    bomb = claim_member_size(write_bc_checkpoint(tmp_path / "bomb.pth"), "/data/0", 4 * 10**9)
    before = _stored(server)
    response = _upload(client, bomb.read_bytes(), "bomb.pth")
    assert response.status_code == 422, response.text
    assert "refused unread" in response.json()["detail"]
    assert "20 times its stored bytes" in response.json()["detail"]
    assert _stored(server) == before
    with no_new_jobs(client):
        body = {"agent": str(bomb), "env": "lift_box", "n_rollouts": 1}
        response = client.post("/api/jobs", json=body)
    assert response.status_code == 422 and "refused unread" in response.json()["detail"]
