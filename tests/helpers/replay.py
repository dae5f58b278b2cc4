"""Replay datasets (demo i is replayed in episode i) that make episodes of a known length."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dexdash.env import make_env
from dexdash.io.hdf5 import DatasetWriter
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout.runner import run_episode
from dexdash.seeding import derive_seed

REPLAY_SEED = 11  # the base seed of the jobs that replay `expert_then_hold`


class Hold:
    """Holds the robot where it is: a policy that never succeeds."""

    def __init__(self, env: Any) -> None:
        self.env = env

    def start_episode(self, n: int = 1, *, seeds: Any = None) -> None:
        pass

    def __call__(self, obs: Any) -> np.ndarray:
        return self.env.hold_action()


def write_replay(path: Path, *, expert_first: bool) -> Path:
    """Four demos: one-step demos that hold still (the replay keeps holding: the episode runs
    its whole horizon), and with `expert_first` demo_0 is the expert's successful episode 0 of
    a job seeded with REPLAY_SEED (it ends in a few dozen steps)."""
    env = make_env("lift_box")
    with DatasetWriter(path, env_args=env.serialize()) as writer:
        for i in range(4):
            if i == 0 and expert_first:
                expert = bind_policy(ExpertAgent(), env)
                seed = derive_seed(REPLAY_SEED, 0)
                result = run_episode(env, expert, horizon=200, seed=seed)
                assert result.stats.success
            else:
                result = run_episode(env, Hold(env), horizon=1, seed=i)
            writer.write_episode(i, result.trajectory.to_episode_data())
    env.close()
    return path
