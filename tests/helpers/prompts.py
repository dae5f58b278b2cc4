"""Real-robot stand-in jobs driven over HTTP: submit one, wait for a prompt, answer it."""

from __future__ import annotations

from typing import Any

import httpx

from tests.helpers.jobs import LONG_HORIZON
from tests.helpers.waiting import wait_for


def real_job(client: httpx.Client, **extra: Any) -> str:
    """A 2-episode expert job on the real-robot stand-in (`"real": true`); its id."""
    body = {
        "agent": "expert",
        "env": "lift_box",
        "n_rollouts": 2,
        "horizon": LONG_HORIZON,
        "seed": 3,
        "env_kwargs": {"real": True},
        **extra,
    }
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 201, response.text
    assert response.json()["real"] is True
    return response.json()["id"]


def wait_prompt(
    client: httpx.Client, job_id: str, kind: str, episode: int | None = None
) -> dict[str, Any]:
    """The job's prompt state once it asks `kind` about `episode` (the `stop` offer counts
    for kind "stop")."""

    def asked() -> dict[str, Any] | None:
        state = client.get(f"/api/jobs/{job_id}/prompt").json()
        prompt = state["stop"] if kind == "stop" else state["prompt"]
        if prompt and prompt["kind"] == kind and prompt["episode_index"] == episode:
            return state
        return None

    return wait_for(asked, 60, f"a {kind} prompt for episode {episode} of job {job_id}")


def act(client: httpx.Client, job_id: str, **body: Any) -> httpx.Response:
    """POST an operator action (`action=...`, and its fields) for the job."""
    return client.post(f"/api/jobs/{job_id}/operator", json=body)
