"""`dexdash eval --robot HOST:PORT` end to end against `dexdash robot-agent` subprocesses."""

from __future__ import annotations

import json

import h5py
import pytest

from dexdash.robot import status
from dexdash.robot.errors import RobotConnectionError
from tests.helpers.robot import run_eval, start_eval
from tests.helpers.waiting import wait_for


def eval_args(demos, address, tmp_path, answers, *extra):
    answers_file = tmp_path / "answers.txt"
    answers_file.write_text("\n".join(answers) + "\n")
    return [
        "--agent", f"replay:{demos}", "--robot", address, "--seed", "0",
        "--operator_answers", str(answers_file),
        "--json_path", str(tmp_path / "stats.json"),
        "--dataset_path", str(tmp_path / "rollouts.hdf5"),
        *extra,
    ]  # fmt: skip


def demo_attrs(path, index):
    with h5py.File(path, "r") as f:
        group = f["data"][f"demo_{index}"]
        return dict(group.attrs), group["states"].shape, json.loads(f["data"].attrs["env_args"])


def test_a_real_robot_eval_records_the_operators_labels(agent, demos, tmp_path):
    answers = ["", "stop after 3", "y", "", "n"]
    args = eval_args(
        demos, agent.address, tmp_path, answers, "--n_rollouts", "2", "--horizon", "6",
        "--video_path", str(tmp_path / "rollouts.mp4"), "--camera_height", "64",
        "--camera_width", "64",
    )  # fmt: skip
    result = run_eval(*args)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["Success_Rate"] == 0.5
    stats = json.loads((tmp_path / "stats.json").read_text())
    rows = stats["episodes"]
    assert [(r["success"], r["label_source"], r["steps"], r["exception"]) for r in rows] == [
        (True, "operator", 3, False),
        (False, "operator", 6, False),
    ]
    assert [r["robot"]["steps"] for r in rows] == [3, 6]
    assert stats["Robot_Obs_To_Action_Latency_P95_s"] > 0
    for index, success in ((0, True), (1, False)):
        attrs, states_shape, env_args = demo_attrs(tmp_path / "rollouts.hdf5", index)
        assert bool(attrs["success"]) is success and attrs["label_source"] == "operator"
        assert states_shape == (rows[index]["steps"], 204)  # the stand-in's MuJoCo state
        assert "model_file" in attrs
    assert env_args["env_kwargs"]["robot"] == agent.address
    assert env_args["env_kwargs"]["real"] is True
    assert (tmp_path / "rollouts.mp4").stat().st_size > 0  # frames rendered by the agent


def test_injected_latency_makes_late_actions_dropped(start_agent, demos, tmp_path):
    # Every observation reaches the client 0.3 s after capture; the deadline is 50 ms.
    slow = start_agent("--latency_s", "0.3", "--deadline_s", "0.05")
    args = eval_args(
        demos, slow.address, tmp_path, ["", "n"],
        "--n_rollouts", "1", "--horizon", "4", "--dataset_obs",
    )  # fmt: skip
    result = run_eval(*args)
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "stats.json").read_text())
    row = stats["episodes"][0]["robot"]
    assert row["steps"] == 4 and row["late_actions_dropped"] == 4
    assert row["obs_to_action_latency_mean_s"] >= 0.3
    assert stats["Robot_Late_Actions_Dropped"] == 4 and stats["Robot_Late_Action_Rate"] == 1.0
    # Dropped actions are not executed: the right palm holds while the actions move it 8 mm.
    with h5py.File(tmp_path / "rollouts.hdf5", "r") as f:
        actions = f["data/demo_0/actions"][:]
        start_x = f["data/demo_0/obs/robot0_eef_pos"][0, 0]
        end_x = f["data/demo_0/next_obs/robot0_eef_pos"][-1, 0]
    assert actions[-1, 0] - start_x > 0.007
    assert abs(end_x - start_x) < 0.001


def test_a_killed_agent_ends_the_episode_and_a_restarted_one_takes_the_next(
    start_agent, demos, tmp_path
):
    first = start_agent()
    answers = ["", "n", "", "stop after 5", "y"]
    args = eval_args(
        demos, first.address, tmp_path, answers,
        "--n_rollouts", "2", "--horizon", "400",
        "--env_kwargs", '{"connect_timeout_s": 60}',
    )  # fmt: skip
    run = start_eval(*args)
    try:
        wait_for(lambda: _steps(first.address) >= 5, 60, "episode 0 to be under way")
        first.kill()  # mid-episode, without a word to the client
        second = start_agent(port=first.port)
        _, err = run.communicate(timeout=180)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, err
    rows = json.loads((tmp_path / "stats.json").read_text())["episodes"]
    assert rows[0]["exception"] and "lost the connection to robot agent" in rows[0]["error"]
    assert rows[0]["robot"]["connection_lost"] and not rows[0]["success"]
    assert 4 <= rows[0]["steps"] < 400  # the agent counted 5; the last reply may be lost
    assert (rows[1]["exception"], rows[1]["steps"], rows[1]["success"]) == (False, 5, True)
    assert not rows[1]["robot"]["connection_lost"]
    for index in (0, 1):
        attrs, states_shape, _ = demo_attrs(tmp_path / "rollouts.hdf5", index)
        assert states_shape[0] == rows[index]["steps"]
        assert bool(attrs["exception"]) is (index == 0)
    assert status(second.address).episodes == 1


def test_a_killed_agent_that_stays_away_fails_the_run_with_the_reason(start_agent, demos, tmp_path):
    gone = start_agent()
    args = eval_args(
        demos, gone.address, tmp_path, ["", "n", "", "y"],
        "--n_rollouts", "2", "--horizon", "400",
        "--env_kwargs", '{"connect_timeout_s": 1}',
        "--error_path", str(tmp_path / "error.txt"),
    )  # fmt: skip
    run = start_eval(*args)
    try:
        wait_for(lambda: _steps(gone.address) >= 3, 60, "episode 0 to be under way")
        gone.kill()
        _, err = run.communicate(timeout=180)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 2
    assert f"dexdash: error: cannot reach robot agent {gone.address} within 1 s" in err
    assert "RobotConnectionError" in (tmp_path / "error.txt").read_text()
    attrs, states_shape, _ = demo_attrs(tmp_path / "rollouts.hdf5", 0)  # episode 0 is kept
    assert bool(attrs["exception"]) and states_shape[0] >= 2  # the reply of the 3rd may be lost


def test_no_agent_at_the_address_fails_at_once(demos, tmp_path):
    args = eval_args(
        demos, "127.0.0.1:9", tmp_path, [""], "--env_kwargs", '{"connect_timeout_s": 0.5}'
    )
    result = run_eval(*args)
    assert result.returncode == 2
    assert "cannot reach robot agent 127.0.0.1:9 within 0.5 s" in result.stderr
    assert "dexdash robot-agent --port PORT" in result.stderr


@pytest.mark.parametrize(
    ("robot", "message"), [("nohost", "--robot: a robot address is HOST:PORT")]
)
def test_a_bad_robot_address_is_a_usage_error(demos, tmp_path, robot, message):
    result = run_eval("--agent", f"replay:{demos}", "--robot", robot)
    assert result.returncode == 2 and message in result.stderr


def _steps(address):
    try:
        return status(address, timeout_s=2.0).steps
    except RobotConnectionError:
        return 0
