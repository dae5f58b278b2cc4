"""`/api/sweeps` on a real server: one job per agent on the same seeds, ordered by epoch,
the best named and tested against the runner-up; all or nothing when an agent is bad."""

from __future__ import annotations

import pytest
import torch

from dexdash.policy.agents.files import demo_checkpoint_path
from tests.helpers.server import wait_for_group, wait_for_job


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    """The demo checkpoint saved as epochs 30, 10 and 20 (given in that order)."""
    root = tmp_path_factory.mktemp("training_run")
    raw = torch.load(demo_checkpoint_path(), weights_only=True)
    paths = []
    for epoch in (30, 10, 20):
        raw["variable_state"] = {"epoch": epoch}
        path = root / f"model_{epoch}.pth"
        torch.save(raw, path)
        paths.append(str(path))
    return paths


def test_a_sweep_runs_every_agent_on_the_same_seeds_in_epoch_order(client, epochs):
    body = {"agents": epochs, "env": "lift_box", "n_rollouts": 3, "horizon": 4, "seed": 11}
    reply = client.post("/api/sweeps", json=body)
    assert reply.status_code == 201, reply.text
    sweep = wait_for_group(client, f"/api/sweeps/{reply.json()['id']}")
    assert sweep["status"] == "completed" and sweep["seed"] == 11
    assert [p["epoch"] for p in sweep["points"]] == [10, 20, 30]
    assert [p["agent"] for p in sweep["points"]] == [epochs[1], epochs[2], epochs[0]]
    seeds = [
        [e["seed"] for e in client.get(f"/api/jobs/{j}/episodes").json()["data"]]
        for j in sweep["job_ids"]
    ]
    assert seeds[0] == seeds[1] == seeds[2] and len(seeds[0]) == 3
    # Four steps lift nothing: every rate is 0, and the tie goes to the earlier epoch.
    assert all(p["successes"] == 0 and p["n"] == 3 for p in sweep["points"])
    assert sweep["best"]["epoch"] == 10 and sweep["runner_up"]["epoch"] == 20
    assert sweep["comparison"]["discordant"] == [0, 0]
    assert sweep["comparison"]["p_value"] == 1.0
    assert not sweep["comparison"]["distinguishable"]
    assert sweep["comparison"]["tied"] is True
    listed = client.get("/api/sweeps").json()
    assert listed["count"] >= 1 and listed["data"][0]["id"] == sweep["id"]


def test_the_best_is_named_and_tested_against_the_runner_up(client, hold_dataset):
    body = {"agents": [f"replay:{hold_dataset}", "expert"], "env": "lift_box",
            "n_rollouts": 4, "horizon": 200}  # fmt: skip
    reply = client.post("/api/sweeps", json=body)
    assert reply.status_code == 201, reply.text
    sweep = wait_for_group(client, f"/api/sweeps/{reply.json()['id']}")
    assert isinstance(sweep["seed"], int)  # drawn once, for both
    assert [p["agent"] for p in sweep["points"]] == body["agents"]  # no epochs: as given
    best, runner_up = sweep["best"], sweep["runner_up"]
    assert best["agent"] == "expert" and best["successes"] == 4 and best["ci95"][0] > 0.4
    assert runner_up["successes"] == 0
    comparison = sweep["comparison"]
    assert comparison["test"] == "mcnemar_exact" and comparison["n_pairs"] == 4
    assert comparison["discordant"] == [4, 0]
    assert comparison["p_value"] == pytest.approx(2 / 16)  # four pairs: not yet distinguishable
    assert comparison["distinguishable"] is False
    assert comparison["tied"] is False


def test_a_bad_agent_refuses_the_whole_sweep(client, epochs):
    before = client.get("/api/jobs", params={"limit": 1}).json()["count"]
    body = {"agents": [epochs[0], "/no/such/model.pth"], "env": "lift_box", "n_rollouts": 2}
    reply = client.post("/api/sweeps", json=body)
    assert reply.status_code in (403, 422)
    assert "/no/such/model.pth" in reply.text
    assert client.get("/api/jobs", params={"limit": 1}).json()["count"] == before
    for bad, message in (
        ({"agents": ["expert"]}, "at least 2 items"),
        ({"agent": "expert", "agents": ["expert", "demo"]}, "not agent"),
        ({"agents": ["expert", "expert"]}, "more than once"),
        ({"agents": ["expert", "demo"], "early_stop": {"versus": "x"}}, "versus rule"),
        ({"agents": ["expert", "demo"], "video_path": "x.mp4"}, "not taken by the server"),
    ):
        reply = client.post("/api/sweeps", json={"env": "lift_box", **bad})
        assert reply.status_code == 422, reply.text
        assert message in reply.text, reply.text
    assert client.get("/api/sweeps/nosuchsweep").status_code == 404


def test_cancelling_a_sweep_cancels_its_unfinished_jobs(client, epochs):
    body = {"agents": epochs[:2], "env": "lift_box", "n_rollouts": 50, "horizon": 2000,
            "seed": 1}  # fmt: skip
    sweep = client.post("/api/sweeps", json=body).json()
    cancelled = client.delete(f"/api/sweeps/{sweep['id']}").json()
    assert cancelled["status"] == "cancelled"
    for job_id in sweep["job_ids"]:
        assert wait_for_job(client, job_id, 60)["status"] == "cancelled"
