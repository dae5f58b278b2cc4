"""The episode loop (`dexdash.rollout.episode`) and `run_plan`: one row is a batch of one,
and the end rule is the loop's parameter."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.policy.agents.expert import ExpertAgent
from dexdash.policy.base import bind_policy
from dexdash.rollout.episode import BatchEpisode, EpisodeEnd, Loop, run_rows
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import run_plan
from dexdash.sim import BimanualEnv


def _plan(n: int) -> RunPlan:
    return RunPlan(
        agent="expert", algo_name="expert", env_args={"env_name": "lift_box", "env_kwargs": {}},
        horizon=60, seed=2, n_rollouts=n,
    )  # fmt: skip


def test_one_row_and_two_rows_run_the_same_expert_episodes():
    plan = _plan(3)
    one = [BimanualEnv("lift_box")]
    two = [BimanualEnv("lift_box") for _ in range(2)]
    alone = {
        o.result.stats.index: o
        for o in run_plan(one, bind_policy(ExpertAgent(), one[0]), plan, range(3))
    }
    batched = {
        o.result.stats.index: o
        for o in run_plan(two, bind_policy(ExpertAgent(), two), plan, range(3))
    }
    assert sorted(alone) == sorted(batched) == [0, 1, 2]
    for i in range(3):
        a, b = alone[i].result, batched[i].result
        assert (a.stats.seed, a.stats.success, len(a.trajectory)) == (
            b.stats.seed, b.stats.success, len(b.trajectory),
        )  # fmt: skip
        np.testing.assert_array_equal(a.trajectory.actions, b.trajectory.actions)
        np.testing.assert_array_equal(a.trajectory.states, b.trajectory.states)
    for env in one + two:
        env.close()


def test_holding_after_success_takes_that_many_more_steps():
    env = BimanualEnv("lift_box")
    policy = bind_policy(ExpertAgent(), env)
    episode = [BatchEpisode(0, 7)]
    (ends,) = run_rows([env], policy, episode, Loop(horizon=200))
    (holds,) = run_rows(
        [env], policy, episode, Loop(horizon=200, end=EpisodeEnd(hold_steps=4, on_done=False))
    )
    assert ends.stats.success and holds.stats.success
    assert len(holds.trajectory) == len(ends.trajectory) + 4
    np.testing.assert_array_equal(
        holds.trajectory.actions[: len(ends.trajectory)], ends.trajectory.actions
    )
    env.close()


def test_a_bad_end_rule_says_what_is_allowed():
    with pytest.raises(ValueError, match="hold_steps must be an int >= 0"):
        EpisodeEnd(hold_steps=-1)
    with pytest.raises(ValueError, match="horizon must be an int >= 1"):
        Loop(horizon=0)
