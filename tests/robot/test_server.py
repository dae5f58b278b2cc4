"""Real-robot jobs through the server against `dexdash robot-agent --driver sim` subprocesses:
driven over the operator endpoints, timing figures in the stats, the e-stop endpoint, the
agent killed mid-episode (with and without coming back)."""

from __future__ import annotations

from collections.abc import Iterator

import h5py
import pytest

from dexdash.api import Settings
from dexdash.robot import status
from tests.helpers.prompts import wait_prompt
from tests.helpers.server import start_server, wait_for_job
from tests.helpers.waiting import wait_for


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator:
    settings = Settings(
        runs_dir=tmp_path_factory.mktemp("robot-runs"),
        checkpoint_dirs=(tmp_path_factory.getbasetemp(),),
        robot_agents=("127.0.0.1:*",),
        workers=1,
        shutdown_grace_s=0.0,
        events_poll_s=0.05,
        viewer=False,
    )
    running = start_server(settings)
    yield running
    running.stop()


@pytest.fixture
def client(server) -> Iterator:
    with server.client(token=None) as c:
        yield c
        for s in ("queued", "running", "awaiting_operator"):
            for job in c.get("/api/jobs", params={"status": s}).json()["data"]:
                c.delete(f"/api/jobs/{job['id']}")


def _job(client, demos, address: str, **extra) -> str:
    body = {"agent": f"replay:{demos}", "robot": address, "seed": 0, **extra}
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["real"] is True
    assert job["spec"]["env_args"]["env_kwargs"]["robot"] == address
    return job["id"]


def _prompt(client, job_id: str, kind: str, episode: int) -> dict:
    return wait_prompt(client, job_id, kind, episode)["stop" if kind == "stop" else "prompt"]


def _answer(client, job_id: str, prompt: dict, **answer) -> None:
    body = {"action": prompt["kind"], "prompt_id": prompt["id"], **answer}
    response = client.post(f"/api/jobs/{job_id}/operator", json=body)
    assert response.status_code == 200, response.text


def test_a_robot_job_is_driven_over_http_with_labels_and_timing(client, server, start_agent, demos):
    # A deadline no loaded test machine misses: no action is dropped, and the count says so.
    agent = start_agent("--deadline_s", "30")
    job_id = _job(client, demos, agent.address, n_rollouts=2, horizon=6)
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=True)
    _answer(client, job_id, _prompt(client, job_id, "ready", 1))
    _answer(client, job_id, _prompt(client, job_id, "stop", 1))
    _answer(client, job_id, _prompt(client, job_id, "label", 1), success=False)
    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "completed", job["error"]
    stats = job["stats"]
    assert stats["Num_Success"] == 1 and stats["Num_Episode"] == 2
    assert stats["Robot_Late_Actions_Dropped"] == 0
    episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert [e["verdict"] for e in episodes] == [True, False]
    assert episodes[0]["stats"]["robot"]["steps"] == 6
    assert episodes[1]["stats"]["stopped_early"] and episodes[1]["stats"]["steps"] < 6
    for episode, success in zip(episodes, (True, False), strict=True):
        path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
        with h5py.File(path, "r") as f:
            attrs = f["data"][f"demo_{episode['index']}"].attrs
            assert bool(attrs["success"]) is success and attrs["label_source"] == "operator"
            assert attrs["robot_steps"] == episode["stats"]["robot"]["steps"]
            assert attrs["robot_late_actions_dropped"] == 0


def test_a_job_cancelled_while_a_label_is_asked_keeps_that_episode_unlabelled(
    client, server, start_agent, demos
):
    agent = start_agent("--deadline_s", "30")
    job_id = _job(client, demos, agent.address, n_rollouts=3, horizon=6)
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=True)
    _answer(client, job_id, _prompt(client, job_id, "ready", 1))
    _prompt(client, job_id, "label", 1)  # episode 1 has run; nobody labels it
    assert client.delete(f"/api/jobs/{job_id}").status_code == 200

    def recorded() -> list[dict] | None:
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        return None if episodes[1]["status"] == "running" else episodes

    labelled, kept, never_run = wait_for(recorded, 60, "episode 1 recorded")
    assert (labelled["status"], labelled["verdict"]) == ("completed", True)
    assert kept["status"] == "cancelled" and "kept, unlabelled" in kept["error"]
    assert kept["verdict"] is None and kept["label_source"] is None
    assert kept["stats"]["label_source"] == "unlabelled" and kept["stats"]["success"] is None
    assert kept["stats"]["steps"] == 6 and kept["stats"]["robot"]["steps"] == 6
    assert never_run["status"] == "cancelled" and not never_run["artifacts"]
    with h5py.File(server.settings.runs_dir / job_id / kept["artifacts"]["hdf5"], "r") as f:
        demo = f["data"]["demo_1"]
        assert demo["actions"].shape[0] == 6 and demo.attrs["num_samples"] == 6
        assert demo.attrs["label_source"] == "unlabelled" and "success" not in demo.attrs
    job = client.get(f"/api/jobs/{job_id}").json()
    assert job["status"] == "cancelled"
    assert job["stats"]["Num_Episode"] == 1 and job["stats"]["Num_Success"] == 1
    assert job["progress"]["completed"] == 1 and job["progress"]["successes"] == 1


def test_injected_latency_makes_late_actions_dropped_in_the_job_stats(client, start_agent, demos):
    slow = start_agent("--latency_s", "0.3", "--deadline_s", "0.05")
    job_id = _job(client, demos, slow.address, n_rollouts=1, horizon=4)
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=False)
    job = wait_for_job(client, job_id, 60)
    assert job["stats"]["Robot_Late_Actions_Dropped"] == 4
    assert job["stats"]["Robot_Late_Action_Rate"] == 1.0
    row = client.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]["stats"]["robot"]
    assert row["late_actions_dropped"] == 4 and row["obs_to_action_latency_mean_s"] >= 0.3


def test_the_estop_endpoint_holds_the_robot_and_the_job_goes_on(client, start_agent, demos):
    robot = start_agent()
    job_id = _job(client, demos, robot.address, n_rollouts=2, horizon=400)
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    wait_for(lambda: status(robot.address).steps >= 3, 60, "episode 0 under way")
    stopped = client.post(f"/api/jobs/{job_id}/estop", json={"reason": "hand in the cell"})
    assert stopped.status_code == 200, stopped.text
    assert stopped.json()["estopped"] and stopped.json()["estop_reason"] == "hand in the cell"
    # The episode ends as a recorded exception; the operator still labels it.
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=False)
    assert client.get(f"/api/jobs/{job_id}/robot").json()["estopped"] is True
    # The next episode starts once the operator confirms it: that releases the latch.
    _answer(client, job_id, _prompt(client, job_id, "ready", 1))
    _answer(client, job_id, _prompt(client, job_id, "stop", 1))
    _answer(client, job_id, _prompt(client, job_id, "label", 1), success=True)
    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "completed", job["error"]
    first, second = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert first["stats"]["exception"] and first["stats"]["robot"]["estopped"]
    assert 3 <= first["stats"]["steps"] < 400
    assert not second["stats"]["exception"] and second["verdict"] is True
    assert client.get(f"/api/jobs/{job_id}/robot").json()["estopped"] is False


def test_an_agent_killed_mid_episode_records_the_exception_and_the_job_goes_on(
    client, start_agent, demos
):
    first = start_agent()
    job_id = _job(
        client, demos, first.address, n_rollouts=2, horizon=400,
        env_kwargs={"connect_timeout_s": 60},
    )  # fmt: skip
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    wait_for(lambda: status(first.address).steps >= 5, 60, "episode 0 under way")
    first.kill()
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=False)
    start_agent(port=first.port)  # the agent is back on its port
    _answer(client, job_id, _prompt(client, job_id, "ready", 1))
    _answer(client, job_id, _prompt(client, job_id, "stop", 1))
    _answer(client, job_id, _prompt(client, job_id, "label", 1), success=True)
    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "completed", job["error"]
    lost, resumed = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert lost["stats"]["exception"] and lost["stats"]["robot"]["connection_lost"]
    assert "lost the connection to robot agent" in lost["stats"]["error"]
    assert not resumed["stats"]["exception"] and resumed["verdict"] is True


def test_an_agent_that_stays_away_fails_the_job_with_the_reason(client, start_agent, demos):
    gone = start_agent()
    job_id = _job(
        client, demos, gone.address, n_rollouts=2, horizon=400,
        env_kwargs={"connect_timeout_s": 1},
    )  # fmt: skip
    _answer(client, job_id, _prompt(client, job_id, "ready", 0))
    wait_for(lambda: status(gone.address).steps >= 3, 60, "episode 0 under way")
    gone.kill()
    _answer(client, job_id, _prompt(client, job_id, "label", 0), success=False)
    _answer(client, job_id, _prompt(client, job_id, "ready", 1))
    job = wait_for_job(client, job_id, 60)
    assert job["status"] == "failed"
    assert f"cannot reach robot agent {gone.address}" in job["error"]
    episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert episodes[0]["status"] == "completed" and episodes[0]["stats"]["exception"]


def test_bad_robot_requests_are_refused(client, demos, start_agent):
    response = client.post(
        "/api/jobs",
        json={"agent": f"replay:{demos}", "robot": "127.0.0.1:1", "n_rollouts": 1, "seed": 0},
    )
    assert response.status_code == 422 and "--robot 127.0.0.1:1" in response.json()["detail"]
    response = client.post(
        "/api/jobs", json={"agent": f"replay:{demos}", "robot": "nohost", "n_rollouts": 1}
    )
    assert response.status_code == 422 and "--robot" in response.json()["detail"]
    stand_in = client.post(
        "/api/jobs",
        json={"agent": "expert", "env": "lift_box", "env_kwargs": {"real": True}, "n_rollouts": 1},
    ).json()["id"]
    response = client.post(f"/api/jobs/{stand_in}/estop")
    assert response.status_code == 409 and "runs on no robot agent" in response.json()["detail"]
    assert client.post("/api/jobs/nosuchjob/estop").status_code == 404
