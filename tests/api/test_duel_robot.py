"""A duel on the real-robot stand-in driven over HTTP as its operator drives it: per pair,
reset to the pair's start and start policy 1, stop, label, the same for policy 2, then a
preference. Nothing the operator gets names an agent, a checkpoint or a job until the duel
has ended; then the duel names the agents with the tally of the answers given."""

from __future__ import annotations

import csv
import io
import json
from typing import Any

import h5py
import httpx
import pytest

from dexdash.jobs import Store
from tests.helpers.jobs import LONG_HORIZON
from tests.helpers.waiting import wait_for

# (packaging: the other duel tests' lift_box leaderboard is left as they expect it)
AGENTS = ["expert", "demo_packaging"]
# What would tell the operator which agent runs: their names, a checkpoint's file.
TELLING = ("expert", "demo", ".pth", "checkpoint_path")


@pytest.fixture
def operator(server, client):
    """A client of the shared server that keeps every response body it gets (the `client`
    fixture, which holds the token, cancels what is left at the end)."""
    seen: list[tuple[str, str]] = []

    def keep(response: httpx.Response) -> None:
        response.read()
        seen.append((str(response.request.url), response.text))

    with server.client() as c:
        c.event_hooks["response"].append(keep)
        c.seen = seen  # type: ignore[attr-defined]
        yield c


def _asked(client: httpx.Client, duel_id: str, kind: str, pair: int | None, policy=None) -> dict:
    def now() -> dict[str, Any] | None:
        prompt = client.get(f"/api/duels/{duel_id}/prompt").json()
        if (prompt["kind"], prompt["pair"], prompt["policy"]) == (kind, pair, policy):
            return prompt
        return None

    return wait_for(now, 120, f"duel {duel_id} to ask {kind} of pair {pair}", poll_s=0.1)


def _answer(client: httpx.Client, duel_id: str, **body: Any) -> dict:
    reply = client.post(f"/api/duels/{duel_id}/operator", json={"by": "ana", **body})
    assert reply.status_code == 200, reply.text
    return reply.json()


def _label_is_kept(client: httpx.Client, server, episode: dict, latest: dict) -> None:
    """The label's tags, progress and note are in the job's CSV and the episode's HDF5."""
    job_id, index = episode["job_id"], episode["index"]
    rows = list(csv.DictReader(io.StringIO(client.get(f"/api/jobs/{job_id}/episodes.csv").text)))
    row = next(r for r in rows if int(r["index"]) == index)
    assert row["tags"] == "; ".join(latest["tags"]) and row["note"] == "slow start"
    assert int(row["progress"]) == latest["progress"]
    path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
    with h5py.File(path, "r") as f:
        attrs = f["data"][f"demo_{index}"].attrs
        assert json.loads(attrs["failure_tags"]) == latest["tags"]
        assert int(attrs["progress"]) == latest["progress"] and attrs["label_note"] == "slow start"


def _hidden_jobs_are_refused(client: httpx.Client, job_ids: list[str]) -> None:
    """While the duel runs, no job route shows its jobs (asked by someone who knows them)."""
    for job_id in job_ids:
        for path in ("", "/episodes", "/prompt", "/prompts", "/episodes.csv", "/artifacts"):
            reply = client.get(f"/api/jobs/{job_id}{path}")
            assert reply.status_code == 403, (path, reply.text)
            assert "runs blind" in reply.json()["detail"]
            assert not any(t in reply.text for t in TELLING)
    compared = client.get("/api/compare", params={"job": job_ids})
    assert compared.status_code == 403


def test_a_duel_at_the_robot_stand_in_is_blind_until_it_ends(operator, client, server, events):
    body = {"agents": AGENTS, "env": "packaging", "n_pairs": 2, "horizon": LONG_HORIZON,
            "seed": 7, "env_kwargs": {"real": True}}  # fmt: skip
    reply = operator.post("/api/duels", json=body)
    assert reply.status_code == 201, reply.text
    duel = reply.json()
    duel_id = duel["id"]
    assert duel["real"] and duel["blind"] and duel["agents"] is None and duel["job_ids"] is None
    assert all(
        s["agent"] is None and s["job_id"] is None for p in duel["pairs"] for s in p["sides"]
    )

    with Store(server.settings.runs_dir / "dexdash.sqlite") as store:
        job_ids = list(store.duels.get(duel_id).job_ids)  # what the operator is not told
    labels = {(0, 1): True, (0, 2): False, (1, 1): False, (1, 2): False}
    progress = {(0, 1): 100, (0, 2): 30, (1, 1): 60, (1, 2): 20}
    for pair in (0, 1):
        for policy in (1, 2):
            reset = _asked(operator, duel_id, "reset", pair, policy)
            assert f"seed {duel['pairs'][pair]['seed']}" in reset["message"]
            assert f"start policy {policy}" in reset["message"]
            assert reset["choices"] == [{"action": "reset", "pair": pair, "policy": policy}]
            _answer(operator, duel_id, **reset["choices"][0])
            stop = _asked(operator, duel_id, "stop", pair, policy)
            # Whatever else the operator's pages read while a policy runs.
            listed = operator.get("/api/jobs").json()["data"]
            assert not {j["id"] for j in listed} & set(job_ids)
            viewer = operator.get("/api/viewer").json()
            assert not any(e["job_id"] in job_ids for e in viewer.get("running") or [])
            operator.get("/api/leaderboard", params={"task": "packaging"})
            operator.get("/api/duels", params={"limit": 1})  # the newest: this one
            operator.get("/api/health")
            if pair == 0 and policy == 1:
                _hidden_jobs_are_refused(client, job_ids)
            _answer(operator, duel_id, **stop["choices"][0])
            label = _asked(operator, duel_id, "label", pair, policy)
            assert "missed grasp" in label["tags"]
            tags = [] if labels[pair, policy] else ["missed grasp"]
            _answer(operator, duel_id, action="label", pair=pair, policy=policy,
                    success=labels[pair, policy], tags=tags, progress=progress[pair, policy],
                    note="slow start")  # fmt: skip
        # The next pair waits for this one's preference; an answer to another question or
        # pair is refused, in the duel's words, and changes nothing.
        preference = _asked(operator, duel_id, "preference", pair)
        assert [c["preference"] for c in preference["choices"]] == ["1", "2", "tie"]
        late = operator.post(f"/api/duels/{duel_id}/operator",
                             json={"action": "reset", "pair": pair, "policy": 1})  # fmt: skip
        assert late.status_code == 409 and "preference" in late.json()["detail"]
        other = {"action": "preference", "pair": 1 - pair, "preference": "1"}
        wrong = operator.post(f"/api/duels/{duel_id}/operator", json=other)
        assert wrong.status_code == 409
        running = operator.get(f"/api/duels/{duel_id}").json()
        assert running["blind"] and running["status"] != "completed"
        # The events sent before the last answer ends the duel (those after may name jobs).
        sent_blind = list(events.events)
        _answer(operator, duel_id, action="preference", pair=pair, preference=["1", "tie"][pair])

    ended = _asked(operator, duel_id, "ended", None)
    assert ended["choices"] == []
    before_end = list(operator.seen) + [(f"event {k}", json.dumps(d)) for k, d in sent_blind]
    duel = operator.get(f"/api/duels/{duel_id}").json()
    assert duel["status"] == "completed" and not duel["blind"]
    assert duel["agents"] == AGENTS and duel["job_ids"] == job_ids
    assert client.get(f"/api/jobs/{job_ids[0]}").status_code == 200  # shown again

    # The event stream held the jobs' changes back; it sends their final state now.
    def completed(kind: str, **match: Any) -> list[dict]:
        return [e for e in events.of(kind, **match) if e["status"] == "completed"]

    for job_id in job_ids:
        wait_for(lambda j=job_id: completed("job", id=j), 30, f"{job_id}'s final job event")
        finals = wait_for(lambda j=job_id: completed("episode", job_id=j), 30, job_id)
        assert {e["index"] for e in finals} == {0, 1}

    # Nothing the operator got before the end named an agent, a checkpoint or a job.
    # (The server's lists and events also hold other tests' jobs, which may name the same
    # agents: there, this duel's jobs must not appear.)
    assert len(before_end) > 20
    for url, text in before_end:
        own = "/api/duels" in url  # this duel's routes, and the newest in the list: it
        for telling in (*(TELLING if own else ()), *duel["job_ids"]):
            assert telling not in text, (url, telling, text[:400])

    # Each pair's order was drawn and recorded; both sides ran from the pair's seed.
    for pair in duel["pairs"]:
        assert [s["policy"] for s in pair["sides"]] == [1, 2]
        assert {s["agent"] for s in pair["sides"]} == set(AGENTS)
        for side in pair["sides"]:
            episode = operator.get(f"/api/jobs/{side['job_id']}/episodes").json()["data"][
                pair["index"]
            ]
            assert episode["seed"] == pair["seed"] and episode["verdict"] is side["success"]
            assert side["success"] is labels[pair["index"], side["policy"]]
            assert side["progress"] == progress[pair["index"], side["policy"]]
            latest = episode["label_history"][-1]
            assert latest["by"] == "ana" and latest["note"] == "slow start"
            _label_is_kept(operator, server, episode, latest)
    assert [p["preference"] for p in duel["pairs"]] == ["1", "tie"]

    # The tally, in the agents' names: pair 0's policy 1 won; pair 1 was a tie.
    result = duel["result"]
    first = duel["pairs"][0]["sides"][0]["agent"]
    assert result["agents"] == AGENTS and result["preference_rule"] == "operator"
    assert result["wins"] == [int(first == a) for a in AGENTS] and result["ties"] == 1
    assert result["sign_test_p"] == 1.0
    assert [r["successes"] for r in result["success"]] == [int(first == a) for a in AGENTS]
    assert result["discordant"] == [int(first == a) for a in AGENTS]
    by_agent = {
        a: [s["progress"] for p in duel["pairs"] for s in p["sides"] if s["agent"] == a]
        for a in AGENTS
    }
    assert result["progress"] == [sum(by_agent[a]) / 2 for a in AGENTS]

    # The operator's preferences feed the task's leaderboard, by duel preference.
    board = client.get("/api/leaderboard", params={"task": "packaging"}).json()
    assert board["n_preferences"] >= 2
    dueled = [a for a in board["agents"] if set(a["jobs"]) & set(job_ids)]
    assert len(dueled) == 2 and all(a["bt_preference"] is not None for a in dueled)
