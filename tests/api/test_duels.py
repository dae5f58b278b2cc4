"""`/api/duels` in simulation: two agents' jobs on the same seeds, one episode each per
pair, each pair's order drawn and recorded, and the tally once the duel has ended."""

from __future__ import annotations

from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for


def wait_duel(client, duel_id: str, timeout_s: float = 240.0) -> dict:
    def ended() -> dict | None:
        duel = client.get(f"/api/duels/{duel_id}").json()
        return None if duel["status"] in ("queued", "running") else duel

    return wait_for(ended, timeout_s, f"duel {duel_id} to end")


def test_a_sim_duel_pairs_both_agents_on_each_seed_and_tallies_them(client):
    body = {"agents": ["expert", "demo"], "env": "lift_box", "n_pairs": 3, "horizon": 80,
            "seed": 21}  # fmt: skip
    reply = client.post("/api/duels", json=body)
    assert reply.status_code == 201, reply.text
    created = reply.json()
    assert created["agents"] == ["expert", "demo"] and not created["blind"]
    duel = wait_duel(client, created["id"])
    assert duel["status"] == "completed" and duel["seed"] == 21 and duel["n_pairs"] == 3

    episodes = {
        agent: client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        for agent, job_id in zip(duel["agents"], duel["job_ids"], strict=True)
    }
    wins = {"expert": 0, "demo": 0}
    for pair in duel["pairs"]:
        assert [s["policy"] for s in pair["sides"]] == [1, 2]
        assert {s["agent"] for s in pair["sides"]} == {"expert", "demo"}
        sides = {s["agent"]: s for s in pair["sides"]}
        for agent, side in sides.items():
            episode = episodes[agent][pair["index"]]
            assert episode["seed"] == pair["seed"] and side["success"] is episode["verdict"]
        a, b = (episodes[n][pair["index"]] for n in ("expert", "demo"))
        if a["verdict"] != b["verdict"]:
            wins["expert" if a["verdict"] else "demo"] += 1
        elif a["verdict"] and a["stats"]["steps"] != b["stats"]["steps"]:
            wins["expert" if a["stats"]["steps"] < b["stats"]["steps"] else "demo"] += 1
    result = duel["result"]
    assert result["agents"] == ["expert", "demo"] and result["n_pairs"] == 3
    assert result["preference_rule"] == "success, then fewer steps"
    assert result["wins"] == [wins["expert"], wins["demo"]]
    assert result["ties"] == 3 - sum(wins.values())
    assert [r["successes"] for r in result["success"]] == [
        sum(e["verdict"] for e in episodes[n]) for n in ("expert", "demo")
    ]
    assert 0 < result["sign_test_p"] <= 1 and 0 < result["mcnemar_p"] <= 1
    assert result["progress"] == [None, None]  # nobody scored progress
    listed = client.get("/api/duels").json()
    assert listed["count"] >= 1 and listed["data"][0]["id"] == duel["id"]

    # The preferences feed the task's leaderboard, ranked apart from the successes.
    board = client.get("/api/leaderboard", params={"task": "lift_box"}).json()
    assert board["n_preferences"] >= 3
    dueled = [a for a in board["agents"] if set(a["jobs"]) & set(duel["job_ids"])]
    assert len(dueled) == 2
    decided = sum(result["wins"]) > 0
    assert all((a["bt_preference"] is not None) is decided for a in dueled)


def test_each_pair_order_is_drawn_and_recorded(client):
    body = {"agents": ["expert", "demo"], "env": "lift_box", "n_pairs": 40, "horizon": 1,
            "seed": 2}  # fmt: skip
    duel = client.post("/api/duels", json=body).json()
    firsts = [pair["sides"][0]["agent"] for pair in duel["pairs"]]
    assert set(firsts) == {"expert", "demo"}  # all one way: 2 ** -39
    again = client.get(f"/api/duels/{duel['id']}").json()
    assert [p["sides"][0]["agent"] for p in again["pairs"]] == firsts  # recorded, not redrawn
    for job_id in duel["job_ids"]:
        wait_for_job(client, job_id)


def test_bad_duels_are_refused_and_nothing_is_stored(client):
    before = client.get("/api/duels").json()["count"]
    base = {"env": "lift_box", "horizon": 5}
    for bad in (
        {**base, "agents": ["expert"]},
        {**base, "agents": ["expert", "demo", "expert"]},
        {**base, "agents": ["expert", "demo"], "n_rollouts": 3},
        {**base, "agents": ["expert", "demo"], "n_pairs": 0},
        {**base, "agents": ["expert", "/no/such.pth"]},
    ):
        # (a path outside the server's checkpoint folders is refused as such: 403)
        assert client.post("/api/duels", json=bad).status_code in (403, 422), bad
    assert client.get("/api/duels").json()["count"] == before
    assert client.get("/api/duels/nosuchduel").status_code == 404
