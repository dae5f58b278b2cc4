"""Plan transforms (`dexdash.transforms`): declared in the `RunPlan`, carried by its JSON,
applied by the episode loop to what the policy sees, drawn from the episode's seed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dexdash.contract import OBS_EEF_POS, OBS_OBJECT_QUAT
from dexdash.errors import SpecError
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.policy.base import bind_policy
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import run_plan
from dexdash.rollout.runner import run_episode
from dexdash.sim import BimanualEnv
from dexdash.transforms import (
    ObservationNoise,
    Transform,
    transform_from_json,
    transform_to_json,
)


class _Seen:
    """A policy that holds still and keeps every observation it is given."""

    def __init__(self, env: BimanualEnv) -> None:
        self.env = env
        self.seen: list[dict[str, np.ndarray]] = []

    def start_episode(self, n=1, *, seeds=None) -> None:
        self.seen.clear()

    def __call__(self, obs):
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list):
        self.seen.append({k: np.array(v) for k, v in obs_list[0].items()})
        return np.stack([self.env.hold_action()])


def test_noise_reaches_the_policy_and_the_recording_keeps_the_env_observation():
    env = BimanualEnv("lift_box")
    policy = _Seen(env)
    noise = ObservationNoise(std=0.01)
    result = run_episode(env, policy, horizon=3, seed=5, record_obs=True, transforms=[noise])
    recorded = result.trajectory.obs
    assert recorded is not None
    seen = np.stack([o[OBS_EEF_POS] for o in policy.seen])
    assert not np.allclose(seen, recorded[OBS_EEF_POS])
    np.testing.assert_allclose(seen, recorded[OBS_EEF_POS], atol=0.1)
    # Quaternions are not among the noisy keys.
    np.testing.assert_array_equal(
        np.stack([o[OBS_OBJECT_QUAT] for o in policy.seen]), recorded[OBS_OBJECT_QUAT]
    )
    first = [o[OBS_EEF_POS] for o in policy.seen]
    run_episode(env, policy, horizon=3, seed=5, transforms=[noise])
    np.testing.assert_array_equal(first, [o[OBS_EEF_POS] for o in policy.seen])
    env.close()


def test_a_plan_carries_its_transforms_through_json_and_the_loop_applies_them():
    plan = RunPlan(
        agent="expert", algo_name="expert", env_args={"env_name": "lift_box", "env_kwargs": {}},
        horizon=2, seed=1, n_rollouts=1, transforms=(ObservationNoise(std=0.5),),
    )  # fmt: skip
    again = RunPlan.from_json(plan.to_json())
    assert again.transforms == plan.transforms
    assert RunPlan.from_json(dataclasses.replace(plan, transforms=()).to_json()).transforms == ()
    env = BimanualEnv("lift_box")
    policy = bind_policy(ExpertAgent(), env)
    (noisy,) = run_plan([env], policy, plan, [0])
    (plain,) = run_plan([env], policy, dataclasses.replace(plan, transforms=()), [0])
    assert not np.array_equal(noisy.result.trajectory.actions, plain.result.trajectory.actions)
    env.close()


def test_entries_round_trip_and_bad_ones_are_named():
    noise = ObservationNoise(std=0.2, keys=(OBS_EEF_POS,))
    assert transform_to_json(noise) == {"kind": "obs_noise", "std": 0.2, "keys": [OBS_EEF_POS]}
    assert transform_from_json(transform_to_json(noise)) == noise
    known = "action_delay, action_noise, obs_noise"
    with pytest.raises(SpecError, match=f"unknown transform kind 'blur'; known: {known}"):
        transform_from_json({"kind": "blur"})
    with pytest.raises(SpecError, match="no field"):
        transform_from_json({"kind": "obs_noise", "std": 0.1, "sigma": 1})
    with pytest.raises(SpecError, match="std must be a number >= 0"):
        ObservationNoise(std=-1.0)


def test_the_base_entry_changes_nothing():
    obs = {OBS_EEF_POS: np.zeros(6)}
    rng = np.random.default_rng(0)
    assert Transform().observation(obs, rng) is obs
    action = np.ones(46)
    assert Transform().action(action, rng) is action
