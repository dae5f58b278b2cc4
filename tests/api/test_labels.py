"""Labels that say more: failure tags, progress and a note with the verdict, from the
prompt of a real-robot stand-in job and as corrections; the episode, its HDF5 file and the
job's failure-tag breakdown keep them; bad ones are refused."""

from __future__ import annotations

import json

import h5py

from dexdash.sim.tasks.lift_box import LiftBox
from tests.helpers.prompts import act, real_job, wait_prompt
from tests.helpers.server import wait_for_job


def _demo_attrs(server, job_id: str, episode: dict) -> dict:
    path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
    with h5py.File(path, "r") as f:
        return dict(f["data"][f"demo_{episode['index']}"].attrs)


def _run_episode(client, job_id: str, k: int, **label) -> None:
    wait_prompt(client, job_id, "ready", k)
    assert act(client, job_id, action="ready").status_code == 200
    wait_prompt(client, job_id, "stop", k)
    assert act(client, job_id, action="stop").status_code == 200
    prompt = wait_prompt(client, job_id, "label", k)["prompt"]
    assert prompt["tags"] == list(LiftBox.failure_tags)  # the task's taxonomy is offered
    response = act(client, job_id, action="label", prompt_id=prompt["id"], **label)
    assert response.status_code == 200, response.text


def test_a_label_with_tags_progress_and_note_is_kept_everywhere(client, server):
    job_id = real_job(client)
    _run_episode(
        client, job_id, 0, success=False, by="ana", progress=40, note=" slipped ",
        tags=["missed grasp", "collision", "missed grasp", "left wrist hit the rack"],
    )  # fmt: skip
    _run_episode(client, job_id, 1, success=True, by="ana")  # y/n alone still suffices
    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "completed", job["error"]

    failed, won = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    entry = failed["label_history"][0]
    assert entry["by"] == "ana" and entry["label"] is False
    assert entry["tags"] == ["missed grasp", "collision", "left wrist hit the rack"]
    assert entry["progress"] == 40 and entry["note"] == "slipped"
    assert won["label_history"][0]["tags"] == [] and won["label_history"][0]["progress"] is None

    attrs = _demo_attrs(server, job_id, failed)
    assert json.loads(attrs["failure_tags"]) == entry["tags"]
    assert attrs["progress"] == 40 and attrs["label_note"] == "slipped"
    assert json.loads(attrs["label_history"])[0]["tags"] == entry["tags"]
    assert _demo_attrs(server, job_id, won)["progress"] == -1

    breakdown = job["stats"]["Failure_Tags"]
    assert breakdown["n_failures"] == 1 and breakdown["n_untagged"] == 0
    assert breakdown["counts"] == {"collision": 1, "left wrist hit the rack": 1, "missed grasp": 1}
    tasks = {t["name"]: t for t in client.get("/api/tasks").json()["tasks"]}
    assert tasks["lift_box"]["failure_tags"] == list(LiftBox.failure_tags)
    assert "failed handover" in tasks["handover"]["failure_tags"]


def test_a_relabel_with_details_keeps_the_history_and_rewrites_the_file(client, server):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 30, "seed": 4}
    job_id = client.post("/api/jobs", json=body).json()["id"]
    assert wait_for_job(client, job_id)["status"] == "completed"

    first = act(client, job_id, action="label", episode=0, success=False, by="bo",
                tags=["timeout"], progress=75, note="almost")  # fmt: skip
    assert first.status_code == 200, first.text
    second = act(client, job_id, action="label", episode=0, success=False, by="cy")
    episode = second.json()["episode"]
    history = episode["label_history"]
    assert [h["source"] for h in history] == ["auto", "operator", "operator"]
    assert history[1]["tags"] == ["timeout"] and history[1]["progress"] == 75
    assert history[2]["tags"] == [] and history[2]["note"] is None
    attrs = _demo_attrs(server, job_id, episode)  # the latest label's details: none
    assert json.loads(attrs["failure_tags"]) == [] and attrs["progress"] == -1
    assert attrs["labelled_by"] == "cy" and attrs["label_note"] == ""
    stats = client.get(f"/api/jobs/{job_id}").json()["stats"]
    assert "Failure_Tags" not in stats  # the label that counts named none


def test_bad_label_details_are_refused(client):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 5, "seed": 4}
    job_id = client.post("/api/jobs", json=body).json()["id"]
    wait_for_job(client, job_id)
    for bad in (
        {"action": "label", "episode": 0, "success": False, "progress": 101},
        {"action": "label", "episode": 0, "success": False, "tags": [""]},
        {"action": "label", "episode": 0, "success": False, "tags": "timeout"},
        {"action": "label", "episode": 0, "success": False, "note": "x" * 2001},
        {"action": "ready", "tags": ["timeout"]},
    ):
        response = act(client, job_id, **bad)
        assert response.status_code == 422, (bad, response.text)
