"""run_episode on the real env: stopping rules, stats, exceptions, replay, sinks, pacing."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from dexdash.contract import ACTION_DIM, OBS_EEF_HAND, OBS_EEF_POS, OBS_EEF_QUAT
from dexdash.env import make_env
from dexdash.errors import ActionError, SimulationError
from dexdash.io.hdf5 import DatasetReader, DatasetWriter
from dexdash.policy import bind_policy, load_agent
from dexdash.rollout import EpisodeResult, FrameSink, ScriptedOperator, run_episode
from dexdash.seeding import derive_seed
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.collect import collect_demos


class HoldPolicy:
    """Commands the observed palm poses and hand joints: the robot holds still."""

    def __init__(self) -> None:
        self.seeds: list[list[int] | None] = []
        self.calls = 0

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        self.seeds.append(None if seeds is None else list(seeds))
        self.calls = 0

    def __call__(self, obs) -> np.ndarray:
        self.calls += 1
        return np.concatenate([obs[OBS_EEF_POS], obs[OBS_EEF_QUAT], obs[OBS_EEF_HAND]])

    def act_batch(self, obs_list) -> np.ndarray:
        return np.stack([self(o) for o in obs_list])


class RaisingPolicy(HoldPolicy):
    """Holds, then raises `exc` on call number `at` (0-based)."""

    def __init__(self, exc: BaseException, at: int) -> None:
        super().__init__()
        self.exc = exc
        self.at = at

    def __call__(self, obs) -> np.ndarray:
        if self.calls == self.at:
            raise self.exc
        return super().__call__(obs)


class WrongShapePolicy(HoldPolicy):
    def __call__(self, obs) -> np.ndarray:
        return np.zeros(7)


class DoneAfter(BimanualEnv):
    """lift_box whose episodes the env ends (done) after `n_done` steps."""

    def __init__(self, n_done: int, **kwargs) -> None:
        self.n_done = n_done
        self.n_steps = 0
        super().__init__("lift_box", **kwargs)

    def reset(self):
        self.n_steps = 0
        return super().reset()

    def step(self, action):
        obs, reward, done, info = super().step(action)
        self.n_steps += 1
        return obs, reward, done or self.n_steps >= self.n_done, info


class StepRecorder:
    """A frame sink that notes each frame's step and the simulated time it saw."""

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.sim_time_s: list[float] = []
        self.shapes: list[tuple[int, ...]] = []

    def on_frame(self, env, step: int) -> None:
        self.steps.append(step)
        self.sim_time_s.append(float(env.data.time))
        self.shapes.append(env.render(height=16, width=24, camera_name="agentview").shape)


@pytest.fixture
def env():
    e = make_env("lift_box", seed=0)
    yield e
    e.close()


def test_hold_policy_runs_to_the_horizon(env):
    policy = HoldPolicy()
    result = run_episode(env, policy, horizon=6, seed=7, index=3)
    assert isinstance(result, EpisodeResult)
    s, traj = result.stats, result.trajectory
    assert policy.seeds == [[7]]
    assert (s.index, s.seed, s.horizon, s.return_) == (3, 7, 6, 0.0)
    assert not s.success and not s.exception and not s.stopped_early
    assert s.label_source == "auto" and s.error is None
    assert s.robomimic() == {
        "Return": 0.0,
        "Horizon": 6.0,
        "Success_Rate": 0.0,
        "Exception_Rate": 0.0,
        "time": s.time_s,
    }
    assert len(s.policy_latencies_s) == 6
    assert 0 < s.policy_latency_mean_s <= s.time_s
    assert s.policy_latency_p95_s >= min(s.policy_latencies_s)
    assert s.control_rate_hz > 0
    assert traj.actions.shape == (6, ACTION_DIM)
    assert traj.states.shape == (6, env.get_state()["states"].size)
    np.testing.assert_array_equal(traj.rewards, np.zeros(6))
    np.testing.assert_array_equal(traj.dones, [0, 0, 0, 0, 0, 1])
    assert traj.obs is None and traj.next_obs is None
    np.testing.assert_array_equal(traj.states[0], traj.initial_state["states"])


def test_same_seed_same_episode(env):
    a = run_episode(env, HoldPolicy(), horizon=4, seed=11)
    b = run_episode(env, HoldPolicy(), horizon=4, seed=11)
    c = run_episode(env, HoldPolicy(), horizon=4, seed=12)
    np.testing.assert_array_equal(a.trajectory.states, b.trajectory.states)
    assert not np.array_equal(
        a.trajectory.initial_state["states"], c.trajectory.initial_state["states"]
    )


def test_expert_succeeds_and_stops_on_success(env):
    agent, _ = load_agent("expert")
    policy = bind_policy(agent, env)
    result = run_episode(env, policy, horizon=env.task.default_horizon, seed=derive_seed(0, 0))
    s = result.stats
    assert s.success and s.label_source == "auto" and not s.exception
    assert s.horizon < env.task.default_horizon
    assert s.return_ == 1.0
    assert result.trajectory.rewards[-1] == 1.0
    assert result.trajectory.dones[-1] == 1
    assert s.robomimic()["Success_Rate"] == 1.0


def test_env_done_ends_the_episode():
    env = DoneAfter(3, seed=0)
    result = run_episode(env, HoldPolicy(), horizon=20, seed=1)
    assert result.stats.horizon == 3 and not result.stats.success
    np.testing.assert_array_equal(result.trajectory.dones, [0, 0, 1])


def test_rollout_exception_is_caught_with_its_traceback(env):
    policy = RaisingPolicy(SimulationError("physics diverged in the test"), at=4)
    s, traj = (r := run_episode(env, policy, horizon=10, seed=0)).stats, r.trajectory
    assert s.exception and s.robomimic()["Exception_Rate"] == 1.0
    assert s.horizon == 4 and len(traj) == 4 and not s.success
    assert s.error is not None
    assert "Traceback" in s.error and "SimulationError: physics diverged in the test" in s.error
    np.testing.assert_array_equal(traj.dones, [0, 0, 0, 1])


def test_rollout_exception_before_the_first_step_gives_an_empty_trajectory(env):
    policy = RaisingPolicy(SimulationError("at once"), at=0)
    r = run_episode(env, policy, horizon=5, seed=0, record_obs=True)
    assert r.stats.exception and r.stats.horizon == 0
    assert r.stats.control_rate_hz == 0.0 and r.stats.policy_latency_mean_s == 0.0
    assert r.trajectory.actions.shape == (0, ACTION_DIM)
    assert r.trajectory.states.shape == (0, r.trajectory.initial_state["states"].size)
    assert r.trajectory.obs[OBS_EEF_POS].shape == (0, 6)
    assert len(r.trajectory.to_episode_data()) == 0


@pytest.mark.parametrize(
    ("policy", "error"),
    [
        (RaisingPolicy(RuntimeError("a bug, not a rollout failure"), at=2), RuntimeError),
        (WrongShapePolicy(), ActionError),
    ],
)
def test_other_exceptions_propagate(env, policy, error):
    with pytest.raises(error):
        run_episode(env, policy, horizon=5, seed=0)


def test_reset_to_and_actions_reproduce_the_states(env):
    agent, _ = load_agent("expert")
    result = run_episode(env, bind_policy(agent, env), horizon=40, seed=derive_seed(0, 1))
    traj = result.trajectory
    twin = make_env("lift_box", seed=123)
    twin.reset_to(traj.initial_state)
    for t, action in enumerate(traj.actions):
        np.testing.assert_array_equal(twin.get_state()["states"], traj.states[t])
        twin.step(action)
    twin.close()


def test_replaying_a_collected_demo_reproduces_it(env, tmp_path):
    path = tmp_path / "demos.hdf5"
    collect_demos(task="lift_box", n=1, seed=0, out=path, record_obs=False, progress=False)
    with DatasetReader(path) as reader:
        demo = reader.episode(0, obs_keys=[])
    agent, _ = load_agent(f"replay:{path}")
    r = run_episode(env, agent, horizon=len(demo), seed=derive_seed(0, 0))
    assert r.stats.success
    n = len(r.trajectory)
    np.testing.assert_array_equal(r.trajectory.states, demo.states[:n])
    np.testing.assert_array_equal(r.trajectory.actions, demo.actions[:n])


def test_record_obs_and_episode_data(env, tmp_path):
    agent, _ = load_agent("expert")
    r = run_episode(env, bind_policy(agent, env), horizon=8, seed=5, record_obs=True)
    traj = r.trajectory
    assert set(traj.obs) == set(env.get_observation())
    for key, value in traj.obs.items():
        assert value.shape[0] == 8
        np.testing.assert_array_equal(value[1:], traj.next_obs[key][:-1])
    data = traj.to_episode_data({"seed": 5, "success": r.stats.success})
    assert data.model_file == traj.initial_state["model"] == env.model_xml
    with DatasetWriter(tmp_path / "rollouts.hdf5", env_args=env.serialize()) as writer:
        writer.write_episode(0, data)
    with DatasetReader(tmp_path / "rollouts.hdf5") as reader:
        back = reader.episode(0)
    np.testing.assert_array_equal(back.states, traj.states)
    np.testing.assert_array_equal(back.actions, traj.actions)
    np.testing.assert_array_equal(back.obs[OBS_EEF_HAND], traj.obs[OBS_EEF_HAND])
    assert back.attrs == {"seed": 5, "success": False}


def test_sinks_get_frames_at_zero_and_every_video_skip_steps(env):
    sinks = [StepRecorder(), StepRecorder()]
    assert isinstance(sinks[0], FrameSink)
    run_episode(env, HoldPolicy(), horizon=12, seed=0, sinks=sinks, video_skip=5)
    for sink in sinks:
        assert sink.steps == [0, 5, 10]
        np.testing.assert_allclose(sink.sim_time_s, [0.0, 0.25, 0.5], atol=1e-9)
        assert sink.shapes == [(16, 24, 3)] * 3


def test_rate_hz_paces_the_loop(env):
    r = run_episode(env, HoldPolicy(), horizon=5, seed=0, rate_hz=40.0)
    assert r.stats.time_s >= 5 / 40.0
    assert 30.0 < r.stats.control_rate_hz <= 40.5


def test_unpaced_loop_runs_faster_than_real_time(env):
    r = run_episode(env, HoldPolicy(), horizon=10, seed=0)
    assert r.stats.control_rate_hz > 40.0


def test_sim_episodes_do_not_ask_an_operator(env):
    operator = ScriptedOperator([])
    r = run_episode(env, HoldPolicy(), horizon=2, seed=0, operator=operator)
    assert r.stats.horizon == 2 and r.stats.label_source == "auto"
    assert operator.asked == []


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"horizon": 0}, "horizon must be an int >= 1"),
        ({"horizon": 2.5}, "horizon must be an int >= 1"),
        ({"seed": -1}, "seed must be an int >= 0"),
        ({"video_skip": 0}, "video_skip must be an int >= 1"),
        ({"rate_hz": 0.0}, "rate_hz must be"),
        ({"rate_hz": float("inf")}, "rate_hz must be"),
    ],
)
def test_bad_arguments(env, kwargs, message):
    args = {"horizon": 3, "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=message):
        run_episode(env, HoldPolicy(), **args)
