"""`run_episode`'s hooks on the real env: when each is told, a hook that stops the episode,
and the env never wrapped."""

from __future__ import annotations

import pytest

from dexdash.env import make_env, scene_of, timing_of
from dexdash.errors import SimulationError
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout import BeforeStep, EpisodeHook, run_episode


class Recorder(EpisodeHook):
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def after_reset(self, env) -> None:
        self.calls.append(("reset", env.get_state()["states"][0]))

    def before_step(self, env, step) -> None:
        self.calls.append(("before", step))

    def after_step(self, env, step, reward, info) -> None:
        self.calls.append(("after", step, reward, info["success"]))

    def after_episode(self, env) -> None:
        self.calls.append(("end",))


class Stop(Exception):
    pass


@pytest.fixture
def env():
    env = make_env("lift_box")
    yield env
    env.close()


def test_hooks_are_told_of_the_reset_every_step_and_the_end(env):
    recorders = [Recorder(), Recorder()]
    step = env.step
    result = run_episode(env, bind_policy(ExpertAgent(), env), horizon=200, seed=1, hooks=recorders)
    n = len(result.trajectory)
    assert result.stats.success and 0 < n < 200
    for recorder in recorders:
        calls = recorder.calls
        assert calls[0] == ("reset", 0.0)  # after the reset: time 0
        assert [c[0] for c in calls[1:-1]] == ["before", "after"] * n
        assert [c[1] for c in calls[1:-1:2]] == list(range(n))
        rewards = [c[2] for c in calls[2:-1:2]]
        assert sum(rewards) == result.stats.return_ and calls[-2][3] is True
        assert calls[-1] == ("end",)
    assert env.step == step  # the env was not wrapped
    assert result.sim_s > 0  # the runner timed env.step itself


def test_a_hook_that_raises_ends_the_episode_and_the_end_is_still_told(env):
    def stop_at_3() -> None:
        stop.count += 1
        if stop.count > 3:
            raise Stop("cancelled")

    stop = BeforeStep(stop_at_3)
    stop.count = 0
    recorder = Recorder()
    with pytest.raises(Stop):
        run_episode(env, bind_policy(ExpertAgent(), env), horizon=50, seed=0,
                    hooks=[stop, recorder])  # fmt: skip
    assert [c[0] for c in recorder.calls] == ["reset"] + ["before", "after"] * 3 + ["end"]


def test_a_rollout_exception_from_a_hook_is_counted(env):
    def diverge() -> None:
        raise SimulationError("diverged")

    result = run_episode(env, bind_policy(ExpertAgent(), env), horizon=5, seed=0,
                         hooks=[BeforeStep(diverge)])  # fmt: skip
    assert result.stats.exception and "diverged" in result.stats.error
    assert len(result.trajectory) == 0


def test_the_simulator_has_a_scene_and_no_robot_timing(env):
    assert scene_of(env) is env and timing_of(env) is None
