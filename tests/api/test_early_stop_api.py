"""Early-stopped jobs on a real server: against a target, against another job, bad rules."""

from __future__ import annotations

from tests.helpers.server import wait_for_job

BASE = {"agent": "expert", "env": "lift_box", "n_rollouts": 30}


def _done(client, body: dict) -> dict:
    reply = client.post("/api/jobs", json=body)
    assert reply.status_code == 201, reply.text
    assert wait_for_job(client, reply.json()["id"], 240)["status"] == "completed"
    return client.get(f"/api/jobs/{reply.json()['id']}").json()


def test_a_job_stops_once_its_rate_is_decided_against_the_target(client):
    job = _done(client, {**BASE, "seed": 5, "horizon": 200, "early_stop": {"target": 0.5}})
    assert job["spec"]["early_stop"] == {"target": 0.5, "versus": None, "level": 0.05}
    decision = job["decision"]
    assert decision["decided"] == "above" and decision["decided_at"] == 8
    progress = job["progress"]
    assert progress["completed"] + progress["cancelled"] == 30 and progress["cancelled"] > 0
    assert decision["episodes_saved"] == progress["cancelled"]
    early = job["early_stop"]
    assert early["stopped_early"] and early["rule"] == "target"
    assert len(early["history"]) == early["n"] == progress["completed"]
    assert job["stats"]["Early_Stop"]["decided"] == "above"
    assert job["stats"]["Num_Episode"] == progress["completed"]  # what ran is all kept
    episodes = client.get(f"/api/jobs/{job['id']}/episodes").json()["data"]
    skipped = [e for e in episodes if e["status"] == "cancelled"]
    assert skipped and "early-stopping rule decided it (above after 8" in skipped[0]["error"]


def test_a_job_stops_once_decided_worse_than_another_on_the_same_seeds(client):
    good = _done(client, {**BASE, "seed": 9, "horizon": 200})
    # horizon 3: the expert never lifts the box; seed left out: it takes the good job's.
    bad = _done(client, {**BASE, "horizon": 3, "early_stop": {"versus": good["id"]}})
    assert bad["spec"]["seed"] == 9
    assert bad["decision"]["decided"] == "worse" and bad["decision"]["decided_at"] == 8
    assert bad["early_stop"]["rule"] == "versus" and bad["early_stop"]["successes"] == 0
    assert bad["progress"]["cancelled"] == bad["decision"]["episodes_saved"] > 0


def test_bad_rules_are_422s_that_say_what_is_allowed(client):
    cases = [
        ({"target": 2}, "target must be a success rate strictly between 0 and 1"),
        ({"target": 0.5, "versus": "x"}, "exactly one of target and versus"),
        ({"versus": "nosuchjob"}, "early_stop.versus: unknown job 'nosuchjob'"),
    ]
    for rule, message in cases:
        reply = client.post("/api/jobs", json={**BASE, "early_stop": rule})
        assert reply.status_code == 422, reply.text
        assert message in reply.text
    other = client.post("/api/jobs", json={**BASE, "n_rollouts": 1, "seed": 1}).json()["id"]
    reply = client.post("/api/jobs", json={**BASE, "seed": 2, "early_stop": {"versus": other}})
    assert reply.status_code == 422
    assert "both need the same task and seed" in reply.text


def test_a_timed_job_is_stopped_against_and_compared_with_a_plain_one(client):
    # The expert answers one action per call: at 400 ms a call it holds its last command
    # for 8 steps of every 9 and never lifts the box (at 0 ms it always does).
    plain = _done(client, {**BASE, "seed": 9, "horizon": 200})
    timed = _done(
        client,
        {
            **BASE,
            "horizon": 200,
            "timing": {"latency_ms": 400},
            "early_stop": {"versus": plain["id"]},
        },
    )
    assert timed["spec"]["timing"]["latency_ms"] == 400 and timed["spec"]["seed"] == 9
    assert timed["decision"]["decided"] == "worse" and timed["decision"]["decided_at"] == 8
    assert timed["stats"]["Latency_Model"] == "latency 400 ms"
    assert timed["stats"]["Stalled_Steps"] > 0 and "Latency_Model" not in plain["stats"]
    data = client.get("/api/compare", params={"job": [plain["id"], timed["id"]]}).json()
    (pair,) = data["pairs"]
    n = timed["progress"]["completed"]
    assert pair["test"] == "mcnemar_exact" and pair["n_pairs"] == n
    assert pair["discordant"] == [n, 0] and pair["significant"] is True
