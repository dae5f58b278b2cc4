"""A real-robot stand-in job driven over HTTP: ready, stop, label; first answer wins; label
corrections; the env-mismatch confirmation; bad operator input."""

from __future__ import annotations

import json

import h5py

from tests.helpers.prompts import LONG_HORIZON, act, real_job, wait_prompt
from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for


def test_a_real_robot_job_is_driven_entirely_over_http(client, server, events):
    job_id = real_job(client)

    state = wait_prompt(client, job_id, "ready", 0)
    assert state["status"] == "awaiting_operator"
    ready = state["prompt"]
    assert ready["message"] == "Ready for episode 0?"
    assert ready["choices"] == [{"action": "ready"}]
    assert client.get(f"/api/jobs/{job_id}").json()["status"] == "awaiting_operator"

    # Two browsers press Start on the same prompt: the first wins, the second is told.
    first = act(client, job_id, action="ready", prompt_id=ready["id"], by="alice")
    assert first.status_code == 200, first.text
    assert first.json()["prompt"]["answered_by"] == "alice"
    second = act(client, job_id, action="ready", prompt_id=ready["id"], by="bob")
    assert second.status_code == 409
    assert second.json()["prompt"]["answered_by"] == "alice"
    assert second.json()["prompt"]["answer"] == {"ready": True}
    assert "first answer wins" in second.json()["detail"]

    stop = wait_prompt(client, job_id, "stop", 0)["stop"]
    assert client.get(f"/api/jobs/{job_id}").json()["status"] == "running"
    response = act(client, job_id, action="stop", prompt_id=stop["id"], by="alice")
    assert response.status_code == 200, response.text

    label = wait_prompt(client, job_id, "label", 0)["prompt"]
    assert label["message"] == "Episode 0 has ended: success?"
    response = act(client, job_id, action="label", success=True, prompt_id=label["id"], by="alice")
    assert response.status_code == 200, response.text
    late = act(client, job_id, action="label", success=False, prompt_id=label["id"], by="bob")
    assert late.status_code == 409 and late.json()["prompt"]["answer"] == {"success": True}

    # Episode 1, answered without prompt ids (what `dexdash label` does).
    wait_prompt(client, job_id, "ready", 1)
    assert act(client, job_id, action="ready").status_code == 200
    wait_prompt(client, job_id, "stop", 1)
    assert act(client, job_id, action="stop").status_code == 200
    wait_prompt(client, job_id, "label", 1)
    assert act(client, job_id, action="label", success=False, by="carol").status_code == 200

    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "completed", job["error"]
    assert job["stats"]["Num_Success"] == 1 and job["stats"]["Num_Episode"] == 2
    episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert [e["verdict"] for e in episodes] == [True, False]
    assert [e["label_source"] for e in episodes] == ["operator", "operator"]
    assert [e["label_history"][0]["by"] for e in episodes] == ["alice", "carol"]
    for episode in episodes:
        assert episode["stats"]["stopped_early"] is True
        assert 0 < episode["stats"]["steps"] < LONG_HORIZON

    # The labels are in each episode's HDF5 file too.
    for episode, success, by in zip(episodes, (True, False), ("alice", "carol"), strict=True):
        path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
        with h5py.File(path, "r") as f:
            attrs = f["data"][f"demo_{episode['index']}"].attrs
            assert bool(attrs["success"]) is success
            assert attrs["label_source"] == "operator"
            assert attrs["labelled_by"] == by

    # Every question and answer went out as events.
    wait_for(lambda: events.of("job", id=job_id, status="completed"), 10, "the final job event")
    answered = events.of("prompt", job_id=job_id, status="answered")
    assert {(p["kind"], p["episode_index"]) for p in answered} == {
        (kind, k) for kind in ("ready", "stop", "label") for k in (0, 1)
    }
    pending = events.of("prompt", job_id=job_id, status="pending")
    assert {p["kind"] for p in pending} >= {"ready", "label"}
    history = client.get(f"/api/jobs/{job_id}/prompts").json()
    assert [p["kind"] for p in history] == ["ready", "stop", "label"] * 2
    assert all(not p["pending"] for p in history)


def test_a_past_label_is_corrected_keeping_who_and_when(client, server, events):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 30, "seed": 8}
    job_id = client.post("/api/jobs", json=body).json()["id"]
    job = wait_for_job(client, job_id)
    assert job["status"] == "completed", job["error"]
    auto = client.get(f"/api/jobs/{job_id}/episodes").json()["data"][1]
    assert auto["label_source"] == "auto"
    corrected = not auto["success"]

    response = act(client, job_id, action="label", episode=1, success=corrected, by="dana")
    assert response.status_code == 200, response.text
    episode = response.json()["episode"]
    assert episode["success"] is auto["success"]  # the env's own judgement is kept
    assert episode["label"] is corrected and episode["verdict"] is corrected
    assert episode["label_source"] == "operator"
    assert [c["source"] for c in episode["label_history"]] == ["auto", "operator"]
    assert episode["label_history"][1]["by"] == "dana"
    assert episode["label_history"][1]["at"] >= episode["finished_at"]

    stats = client.get(f"/api/jobs/{job_id}").json()["stats"]
    assert stats["Num_Success"] == job["stats"]["Num_Success"] + (1 if corrected else -1)
    path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
    with h5py.File(path, "r") as f:
        attrs = f["data/demo_1"].attrs
        assert bool(attrs["success"]) is corrected and attrs["labelled_by"] == "dana"
        history = json.loads(attrs["label_history"])
        assert [c["source"] for c in history] == ["auto", "operator"]
        assert history[1]["by"] == "dana" and history[1]["label"] is corrected
    wait_for(
        lambda: events.of("episode", job_id=job_id, index=1, label_source="operator"),
        10,
        "the relabel event",
    )


def test_cancelling_a_job_that_waits_for_the_operator_frees_its_worker(client):
    job_id = real_job(client)
    wait_prompt(client, job_id, "ready", 0)
    assert client.delete(f"/api/jobs/{job_id}").status_code == 200
    job = wait_for_job(client, job_id)
    assert job["status"] == "cancelled"
    assert all(not p["pending"] for p in client.get(f"/api/jobs/{job_id}/prompts").json())
    # The robot is free again: the next real-robot job is asked about its first episode.
    other = real_job(client, n_rollouts=1)
    wait_prompt(client, other, "ready", 0)
    client.delete(f"/api/jobs/{other}")


def test_a_checkpoint_for_another_env_is_confirmed_before_the_first_episode(client, hold_dataset):
    def mismatched_job() -> str:
        body = {
            "agent": f"replay:{hold_dataset}",
            "env": "pick_place",
            "n_rollouts": 1,
            "env_kwargs": {"real": True},
        }
        response = client.post("/api/jobs", json=body)
        assert response.status_code == 201, response.text
        return response.json()["id"]

    declined = mismatched_job()
    confirm = wait_prompt(client, declined, "confirm")["prompt"]
    assert confirm["message"] == (
        "The checkpoint was trained for env 'lift_box', not 'pick_place': continue?"
    )
    assert act(client, declined, action="confirm", proceed=False).status_code == 200
    job = wait_for_job(client, declined)
    assert job["status"] == "failed"
    assert "the operator stopped the job" in job["error"]

    accepted = mismatched_job()
    wait_prompt(client, accepted, "confirm")
    assert act(client, accepted, action="confirm", proceed=True).status_code == 200
    wait_prompt(client, accepted, "ready", 0)  # it goes on to the first episode
    client.delete(f"/api/jobs/{accepted}")


def test_bad_operator_input_is_refused_and_changes_nothing(client, server):
    job_id = real_job(client, n_rollouts=1)
    ready = wait_prompt(client, job_id, "ready", 0)["prompt"]
    cases = [
        ({"action": "label"}, 422, "needs success"),
        ({"action": "confirm"}, 422, "needs proceed"),
        ({"action": "ready", "success": True}, 422, "only for action 'label'"),
        ({"action": "jump"}, 422, "ready"),
        ({"action": "ready", "extra": 1}, 422, "extra"),
        ({"action": "stop"}, 409, "asks no 'stop' question now (it waits on: ready)"),
        ({"action": "label", "success": True}, 409, "to correct a finished episode's label"),
        ({"action": "label", "success": True, "prompt_id": ready["id"]}, 409, "does not take"),
        ({"action": "ready", "prompt_id": 10**9}, 404, "unknown prompt"),
        ({"action": "label", "success": True, "episode": 0}, 409, "only completed episodes"),
    ]
    for body, code, text in cases:
        response = act(client, job_id, **body)
        assert response.status_code == code, (body, response.text)
        assert text in response.text, (body, response.text)
    assert client.post("/api/jobs/nosuchjob/operator", json={"action": "ready"}).status_code == 404
    assert client.get("/api/jobs/nosuchjob/prompt").status_code == 404
    with server.client(token=None) as anonymous:
        response = anonymous.post(f"/api/jobs/{job_id}/operator", json={"action": "ready"})
        assert response.status_code == 401
    state = client.get(f"/api/jobs/{job_id}/prompt").json()
    assert state["prompt"]["id"] == ready["id"] and state["prompt"]["pending"]
    assert all(p["answered_at"] is None for p in client.get(f"/api/jobs/{job_id}/prompts").json())
    client.delete(f"/api/jobs/{job_id}")
