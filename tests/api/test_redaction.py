"""On a server with a token, readers without it are told no server paths, no tracebacks and
no process ids; the token reads everything."""

from __future__ import annotations

import re

import torch

from tests.helpers.policies import write_bc_checkpoint
from tests.helpers.server import EventReader, wait_for_job
from tests.helpers.waiting import wait_for


def _broken_checkpoint(path):
    """A bc checkpoint whose config reads fine (so it is queued) and whose weights lack a
    layer (so its worker fails to load it, with a traceback)."""
    write_bc_checkpoint(path)
    raw = torch.load(path, weights_only=True)
    raw["model"].pop(next(iter(raw["model"])))
    torch.save(raw, path)
    return path


def test_readers_without_the_token_get_no_paths_tracebacks_or_pids(server, client, tmp_path):
    events = EventReader(server.url)
    try:
        agent = str(_broken_checkpoint(tmp_path / "broken.pth"))
        body = {"agent": agent, "env": "lift_box", "n_rollouts": 1, "horizon": 5, "seed": 0}
        job_id = client.post("/api/jobs", json=body).json()["id"]
        assert wait_for_job(client, job_id)["status"] == "failed"
        job_events = wait_for(lambda: [e for e in events.of("job", id=job_id) if e["error"]], 10)
    finally:
        events.close()

    full = client.get(f"/api/jobs/{job_id}").json()
    episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert full["spec"]["agent"] == agent and str(tmp_path) in full["error"]
    assert episodes[0]["error"].startswith("Traceback")
    error_file = f"/api/jobs/{job_id}/artifacts/errors/episode_0000.txt"
    assert client.get(error_file).status_code == 200
    assert all(isinstance(w["pid"], int) for w in client.get("/api/health").json()["workers"])

    with server.client(token=None) as anonymous:
        texts = [
            anonymous.get(f"/api/jobs/{job_id}").text,
            anonymous.get("/api/jobs").text,
            anonymous.get(f"/api/jobs/{job_id}/episodes").text,
        ]
        told = anonymous.get(f"/api/jobs/{job_id}").json()
        told_episode = anonymous.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
        assert anonymous.get(error_file).status_code == 401
        workers = anonymous.get("/api/health").json()["workers"]
    for text in [*texts, str(job_events)]:
        assert str(tmp_path) not in text and "Traceback" not in text
    assert told["spec"]["agent"] == "broken.pth" and "broken.pth" in told["error"]
    assert told_episode["error"] and "CheckpointError" in told_episode["error"]
    assert workers and all(w["pid"] is None for w in workers)
    # Worker names say which slot, not which host and server process.
    assert all(re.fullmatch(r"w\d+\.\d+", w["name"]) for w in workers), workers
    assert re.fullmatch(r"w\d+\.\d+", told_episode["worker"]), told_episode
    assert all(":" not in h["by"] for h in told_episode["label_history"])
    episode_events = events.of("episode", job_id=job_id)
    assert episode_events and all(":" not in (e["worker"] or "") for e in episode_events)
    assert ":" in episodes[0]["worker"]  # the token reads the whole name
