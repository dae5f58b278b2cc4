"""The twin of a robot agent's episode: `RealBimanualEnv` poses the agent's own model from
the state it sends, so the live viewer shows a real-robot episode like a simulated one."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.robot.real_env import RealBimanualEnv
from dexdash.sim import BimanualEnv
from dexdash.sim.bimanual_env import STATE_SPEC
from dexdash.viz import EpisodeFeed, Viewer
from tests.helpers.viser_client import ViserTestClient


@pytest.fixture
def env(agent):
    real = RealBimanualEnv(agent.address, "lift_box")
    yield real
    real.close()


def _posed(sim: BimanualEnv, states: np.ndarray | None = None) -> mujoco.MjData:
    """The kinematics of a state (default: the simulator's current one), on a fresh MjData."""
    data = mujoco.MjData(sim.model)
    states = sim.get_state()["states"] if states is None else states
    mujoco.mj_setState(sim.model, data, states, STATE_SPEC)
    mujoco.mj_kinematics(sim.model, data)
    return data


def test_the_twin_is_the_agents_scene_posed_from_its_state(env):
    sim = BimanualEnv("lift_box")
    sim.seed(4)
    sim.reset()
    env.seed(4)
    env.reset()
    assert env.model_xml == sim.model_xml and env.model.nbody == sim.model.nbody
    # The twin is built from the MJCF text, whose numbers are rounded: sub-micron agreement.
    np.testing.assert_allclose(env.data.xpos, _posed(sim).xpos, atol=1e-6)
    np.testing.assert_allclose(env.data.xquat, _posed(sim).xquat, atol=1e-6)
    start = env.data.xpos.copy()
    # Stepped on the agent, the twin follows the state the agent sends back.
    action = env.hold_action()
    action[0] += 0.03  # the right palm 3 cm along x (the agent limits its speed)
    for _ in range(10):
        env.step(action)
    agent_state = _posed(sim, env.get_state()["states"])
    np.testing.assert_allclose(env.data.xpos, agent_state.xpos, atol=1e-6)
    moved = np.linalg.norm(env.data.xpos - start, axis=1)
    assert moved.max() > 0.005  # the right arm and hand moved


def test_a_robot_episode_reaches_the_viewer(env, tmp_path):
    with Viewer(port=0, runs_dir=tmp_path) as viewer:
        feed = EpisodeFeed(viewer.channel_address, worker="robot-worker", max_hz=1000.0)
        client = ViserTestClient(viewer.port)
        try:
            with feed.episode(env, job_id="robotjob", episode_index=2) as hook:
                env.reset()
                hook.after_reset(env)
                for step in range(40):
                    _, reward, _, info = env.step(env.hold_action())
                    hook.after_step(env, step, reward, info)
                client.wait_for(lambda c: len(c.pose_updates) > 3, timeout_s=60)
            assert "robotjob" in client.overlay() and "episode 2" in client.overlay()
        finally:
            client.close()
            feed.close()
