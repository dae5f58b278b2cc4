"""`RealBimanualEnv` against `dexdash robot-agent --driver sim` running as a subprocess."""

from __future__ import annotations

import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from dexdash.env import make_env_from_args
from dexdash.robot import estop, release, status
from dexdash.robot.errors import RobotBusyError, RobotConnectionError, RobotEStopped
from dexdash.robot.protocol import PROTOCOL_VERSION, decode, encode
from dexdash.robot.real_env import RealBimanualEnv
from dexdash.robot.safety import SafetyLimits
from dexdash.rollout.operator import ScriptedOperator
from dexdash.rollout.runner import run_episode
from dexdash.sim import BimanualEnv
from tests.helpers.waiting import wait_for


@pytest.fixture
def env(agent):
    real = RealBimanualEnv(agent.address, "lift_box")
    yield real
    real.close()


def test_the_real_env_keeps_the_sim_contract(env):
    sim = BimanualEnv("lift_box")
    assert env.real is True and sim.real is False
    assert (
        RobotConnectionError in env.rollout_exceptions and RobotEStopped in env.rollout_exceptions
    )
    sim.seed(11)
    sim_obs = sim.reset()
    # Everything slow before the real env's reset: an action whose observation is older
    # than the agent's deadline (a few control periods) on arrival is dropped.
    sim_state, sim_xml, sim_hold = sim.get_state(), sim.model_xml, sim.hold_action()
    env.seed(11)
    obs = env.reset()
    state, hold = env.get_state(), env.hold_action()  # no round trip: the last observation's
    obs_after, reward, done, info = env.step(hold)
    assert sorted(obs) == sorted(sim_obs)
    for key, value in sim_obs.items():  # the stand-in is the simulator: same scene, same obs
        np.testing.assert_allclose(obs[key], value, atol=1e-12, err_msg=key)
    assert state["states"].shape == sim_state["states"].shape
    assert state["model"] == sim_xml
    np.testing.assert_allclose(hold, sim_hold, atol=1e-12)
    assert sorted(obs_after) == sorted(sim_obs)
    assert (reward, done, info["success"], info["dropped"]) == (0.0, False, False, False)
    assert env.is_success() == {"task": False}
    assert env.episode_timing().steps == 1
    assert env.task.default_horizon == sim.task.default_horizon


def test_serialize_rebuilds_the_real_env(env, agent):
    args = env.serialize()
    assert args["env_kwargs"]["robot"] == agent.address and args["env_kwargs"]["real"] is True
    env.close()  # one controller at a time
    again = make_env_from_args(args)
    try:
        assert isinstance(again, RealBimanualEnv) and again.serialize() == args
    finally:
        again.close()


def test_a_command_outside_the_workspace_is_clamped_and_reported(env):
    env.reset()
    far = env.hold_action()
    far[0] = 5.0  # right palm 4.5 m forward of the table
    far[5] = 0.1  # left palm below the table top
    hi_x = SafetyLimits().arms["right"].workspace_hi_m[0]
    for _ in range(3):
        obs, _, _, info = env.step(far)
        assert info["clamped_workspace"] == 2
        assert info["clamped_speed"] == 2  # and both palms slowed to the speed limit
        assert obs["robot0_eef_pos"][0] < hi_x
    timing = env.episode_timing()
    assert (timing.clamped_workspace, timing.clamped_speed) == (6, 6)


def test_the_estop_holds_and_refuses_steps_until_released(env, agent):
    env.reset()
    env.step(env.hold_action())
    before = env.get_observation()
    stopped = estop(agent.address, reason="operator pressed the button")
    assert stopped.estopped and stopped.estop_reason == "operator pressed the button"
    move = env.hold_action()
    move[0] += 0.02
    with pytest.raises(RobotEStopped, match=r"e-stop latched \(operator pressed the button\)"):
        env.step(move)
    time.sleep(0.2)
    held = env.get_observation()
    for key in before:
        np.testing.assert_array_equal(held[key], before[key], err_msg=key)
    assert env.episode_timing().estopped
    assert status(agent.address).estopped
    assert not release(agent.address).estopped
    env.step(move)
    assert env.episode_timing().steps == 2


class _EStopAtStep:
    """Holds still, and presses the e-stop while computing its third action."""

    def __init__(self, env, address):
        self.env, self.address, self.calls, self.armed = env, address, 0, True

    def start_episode(self, n=1, *, seeds=None):
        self.calls = 0

    def __call__(self, obs):
        self.calls += 1
        if self.armed and self.calls == 3:
            estop(self.address, reason="test")
        return self.env.hold_action()


def test_an_estop_ends_the_episode_as_an_exception_and_the_next_reset_releases_it(env, agent):
    policy = _EStopAtStep(env, agent.address)
    operator = ScriptedOperator(["", "n", "", "y"])
    first = run_episode(env, policy, horizon=10, seed=1, index=0, operator=operator)
    assert first.stats.exception and "e-stop latched (test)" in first.stats.error
    assert first.stats.horizon == 2 and not first.stats.success
    assert env.episode_timing().estopped
    policy.armed = False
    second = run_episode(env, policy, horizon=4, seed=2, index=1, operator=operator)
    assert not second.stats.exception and second.stats.horizon == 4 and second.stats.success
    assert not status(agent.address).estopped


def test_one_controller_at_a_time(env, agent):
    with pytest.raises(RobotBusyError, match=r"cannot reach robot agent .*driven by"):
        RealBimanualEnv(agent.address, connect_timeout_s=0.5)
    assert status(agent.address).controller is not None  # monitors still get in


def hello(**fields):
    base = {
        "type": "hello", "id": 0, "version": PROTOCOL_VERSION, "role": "control",
        "task": "lift_box", "hand_convention": "dexcap", "camera_names": [],
        "camera_height": 128, "camera_width": 128, "pointcloud": False,
        "pointcloud_camera": "agentview", "pointcloud_points": 1024,
    }  # fmt: skip
    return encode({**base, **fields})


def test_a_silent_controller_loses_the_robot(agent):
    with connect(f"ws://{agent.address}", proxy=None) as ws:
        ws.send(hello())
        assert decode(ws.recv(timeout=10))["type"] == "welcome"
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=30)  # no heartbeat from us: the agent gives up on us
    assert closed.value.rcvd.code == 4001 and "heartbeat lost" in closed.value.rcvd.reason
    real = RealBimanualEnv(agent.address, connect_timeout_s=10)  # the robot is free again
    real.close()
    wait_for(lambda: "heartbeat lost; holding position" in agent.log, 60, "the agent's log")


@pytest.mark.parametrize(
    ("fields", "code", "message"),
    [
        ({"version": 99}, "version", "speaks protocol version 1"),
        ({"task": "pick_place"}, "task_mismatch", "this agent runs task 'lift_box'"),
        ({"role": "boss"}, "bad_request", "unknown role 'boss'; valid: control, monitor"),
        ({"camera_names": ["nope"]}, "bad_request", "unknown camera 'nope'"),
    ],
)
def test_a_bad_hello_is_refused_with_the_reason(agent, fields, code, message):
    with connect(f"ws://{agent.address}", proxy=None) as ws:
        ws.send(hello(**fields))
        reply = decode(ws.recv(timeout=10))
    assert reply["type"] == "error" and reply["code"] == code and message in reply["message"]


def test_a_monitor_cannot_drive(agent):
    with connect(f"ws://{agent.address}", proxy=None) as ws:
        ws.send(encode({"type": "hello", "id": 0, "version": PROTOCOL_VERSION, "role": "monitor"}))
        assert decode(ws.recv(timeout=10))["type"] == "welcome"
        ws.send(encode({"type": "step", "id": 1}))
        reply = decode(ws.recv(timeout=10))
    assert reply["code"] == "not_allowed" and "role 'control'" in reply["message"]


def test_frames_render_on_the_agent_across_connections(agent):
    # Each connection is served by its own thread; the renderer lives on the driver's.
    for _ in range(2):
        real = RealBimanualEnv(agent.address)
        try:
            frame = real.render(height=48, width=64, camera_name="agentview")
        finally:
            real.close()
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.any()
