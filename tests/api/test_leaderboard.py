"""`/api/leaderboard` on a real server of its own: entries per agent and settings, best and
pooled intervals, and the Bradley-Terry ranking from paired episodes."""

from __future__ import annotations

import pytest

from tests.helpers.server import shared_settings, start_server, wait_for_job


@pytest.fixture(scope="module")
def board(tmp_path_factory, hold_dataset):
    server = start_server(shared_settings(tmp_path_factory.mktemp("board_runs")))
    jobs = {}
    with server.client() as client:
        for name, body in {
            "good": {"agent": "expert", "horizon": 200, "seed": 1, "n_rollouts": 4},
            "good_again": {"agent": "expert", "horizon": 200, "seed": 2, "n_rollouts": 3},
            "short": {"agent": "expert", "horizon": 3, "seed": 1, "n_rollouts": 4},
            "hold": {"agent": f"replay:{hold_dataset}", "horizon": 200, "seed": 1,
                     "n_rollouts": 4},
        }.items():  # fmt: skip
            reply = client.post("/api/jobs", json={"env": "lift_box", **body})
            assert reply.status_code == 201, reply.text
            jobs[name] = reply.json()["id"]
        for job_id in jobs.values():
            assert wait_for_job(client, job_id, 240)["status"] == "completed"
        data = client.get("/api/leaderboard", params={"task": "lift_box"}).json()
        empty = client.get("/api/leaderboard", params={"task": "pick_place"}).json()
        default = client.get("/api/leaderboard").json()
        assert default == data  # the most used task
    server.stop()
    return data, empty, jobs, hold_dataset


def test_an_agent_with_other_settings_is_another_entry(board):
    data, _, jobs, hold = board
    by_name = {a["agent"]: a for a in data["agents"]}
    assert set(by_name) == {"expert · horizon 200", "expert · horizon 3", f"replay:{hold}"}
    good = by_name["expert · horizon 200"]
    assert sorted(good["jobs"]) == sorted([jobs["good"], jobs["good_again"]])
    assert good["pooled"]["n"] == 7 and good["pooled"]["successes"] == 7
    # Its best job: 4 of 4 has the higher interval bound than 3 of 3.
    assert good["best"]["job_id"] == jobs["good"] and good["best"]["n"] == 4
    assert good["best"]["ci95"][0] > by_name["expert · horizon 3"]["best"]["ci95"][1]


def test_entries_are_ranked_by_bradley_terry_from_their_paired_episodes(board):
    data, _, _, hold = board
    ranked = [a["agent"] for a in data["agents"]]
    assert ranked[0] == "expert · horizon 200" and data["agents"][0]["bt"]["rank"] == 1
    # Seed 1 is shared by three jobs of four episodes: three pairings of four pairs each.
    assert data["n_pairs"] == 12
    wins = {(c["a"], c["b"]): (c["wins_a"], c["wins_b"]) for c in data["comparisons"]}
    assert wins[("expert · horizon 200", "expert · horizon 3")] == (4, 0)
    assert wins[("expert · horizon 200", f"replay:{hold}")] == (4, 0)
    assert wins[("expert · horizon 3", f"replay:{hold}")] == (0, 0)
    top, second, third = (a["bt"] for a in data["agents"])
    assert top["score"] > 0 > second["score"]
    assert second["score"] == pytest.approx(third["score"], abs=1e-9)  # both lost all four
    assert top["ci95"][0] > third["ci95"][0]


def test_a_task_without_jobs_has_no_agents(board):
    _, empty, _, _ = board
    assert empty == {"task": "pick_place", "tasks": ["lift_box"], "agents": [], "n_pairs": 0,
                     "comparisons": [], "n_preferences": 0}  # fmt: skip
