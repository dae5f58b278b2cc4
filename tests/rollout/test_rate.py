"""measure_action_rate: times the policy on the reset observation, never steps the env."""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence

import numpy as np
import pytest

from dexdash.contract import OBS_EEF_HAND, OBS_EEF_POS, OBS_EEF_QUAT
from dexdash.env import make_env
from dexdash.policy import bind_policy, load_agent
from dexdash.rollout import RateResult, SlowPolicyWarning, measure_action_rate


class SleepyHold:
    """Holds the observed pose after sleeping `delay_s`; remembers the observations it saw."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.seen: list[np.ndarray] = []
        self.seeds: list[list[int] | None] = []

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        self.seeds.append(None if seeds is None else list(seeds))

    def __call__(self, obs) -> np.ndarray:
        if self.delay_s:
            time.sleep(self.delay_s)
        self.seen.append(obs[OBS_EEF_POS].copy())
        return np.concatenate([obs[OBS_EEF_POS], obs[OBS_EEF_QUAT], obs[OBS_EEF_HAND]])

    def act_batch(self, obs_list) -> np.ndarray:
        return np.stack([self(o) for o in obs_list])


@pytest.fixture
def env():
    e = make_env("lift_box", seed=0)
    yield e
    e.close()


def test_the_env_is_not_stepped(env):
    policy = SleepyHold()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = measure_action_rate(env, policy, n_steps=25, threshold_hz=1.0, seed=3)
    assert isinstance(result, RateResult)
    assert result.n_steps == 25 and len(policy.seen) == 25 and policy.seeds == [[3]]
    assert env.get_state()["states"][0] == 0.0  # simulated time: still at the reset
    for pos in policy.seen:
        np.testing.assert_array_equal(pos, policy.seen[0])
    assert not result.below_threshold and result.threshold_hz == 1.0
    assert result.rate_hz > 1.0 and result.latency_p95_s > 0


def test_a_slow_policy_warns(env):
    with pytest.warns(SlowPolicyWarning, match=r"below the 200 Hz threshold"):
        result = measure_action_rate(env, SleepyHold(0.01), n_steps=5, threshold_hz=200.0)
    assert result.below_threshold
    assert result.rate_hz < 100.0 and result.latency_mean_s >= 0.01
    assert result.as_dict()["below_threshold"] is True


def test_without_a_threshold_nothing_is_flagged(env):
    result = measure_action_rate(env, SleepyHold(0.002), n_steps=3)
    assert result.threshold_hz is None and not result.below_threshold
    assert result.rate_hz == pytest.approx(1.0 / result.latency_mean_s)


def test_the_expert(env):
    agent, _ = load_agent("expert")
    result = measure_action_rate(env, bind_policy(agent, env), n_steps=10, threshold_hz=5.0)
    assert result.rate_hz > 5.0 and not result.below_threshold


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_steps": 0}, "n_steps must be an int >= 1"),
        ({"n_steps": 3, "threshold_hz": 0.0}, "threshold_hz must be"),
        ({"n_steps": 3, "threshold_hz": -5.0}, "threshold_hz must be"),
    ],
)
def test_bad_arguments(env, kwargs, message):
    with pytest.raises(ValueError, match=message):
        measure_action_rate(env, SleepyHold(), **kwargs)
