"""Helpers of the viewer tests: real envs driven by the scripted expert and published by an
`EpisodeFeed`, episode files written as a worker writes them, pose comparisons."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dexdash.env import make_env
from dexdash.io.hdf5 import DatasetWriter
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout.runner import run_episode
from dexdash.sim.tasks import make_expert
from dexdash.viz import EpisodeFeed

# float32 on the wire: positions within a few micrometres of the float64 simulator's.
POS_ATOL_M = 1e-5


class Driven:
    """An env of `task`, its steps chosen by the scripted expert, published as `worker`.

    Uncapped by default (`max_hz=inf`): the viewer's newest frame is then the env's present
    state, which a test can compare with what a client shows."""

    def __init__(
        self, task: str, address: tuple[str, int], worker: str, *, max_hz: float = float("inf")
    ):
        self.env = make_env(task)
        self.feed = EpisodeFeed(address, worker=worker, max_hz=max_hz)
        self._expert = make_expert(self.env)
        self._obs = None
        self._hook = None
        self._steps = 0

    @contextlib.contextmanager
    def episode(self, job_id: str, index: int, *, seed: int = 0) -> Iterator[Driven]:
        """An episode published as `run_episode` publishes one: the feed's hook is told of
        the reset, of every step and of the end."""
        with self.feed.episode(self.env, job_id=job_id, episode_index=index) as hook:
            self._hook = hook
            self.env.seed(seed)
            self._obs = self.env.reset()
            self._steps = 0
            hook.after_reset(self.env)
            self._expert.start_episode()
            yield self
        self._hook = None

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._obs, reward, _, info = self.env.step(self._expert(self._obs))
            if self._hook is not None:
                self._hook.after_step(self.env, self._steps, reward, info)
            self._steps += 1

    def body_pos(self, body: str) -> np.ndarray:
        return self.env.data.xpos[self.env.model.body(body).id].copy()

    def close(self) -> None:
        self.feed.close()
        self.env.close()


def write_episode_file(runs_dir: Path, job_id: str, index: int, *, horizon: int = 60) -> Path:
    """An expert episode of lift_box, stored where and as a worker stores it:
    runs/<job_id>/episodes/episode_NNNN.hdf5 holding demo_<index>."""
    env = make_env("lift_box")
    result = run_episode(env, bind_policy(ExpertAgent(), env), horizon=horizon, seed=index)
    assert len(result.trajectory) > 3
    path = runs_dir / job_id / "episodes" / f"episode_{index:04d}.hdf5"
    path.parent.mkdir(parents=True, exist_ok=True)
    with DatasetWriter(path, env_args=env.serialize()) as writer:
        writer.write_episode(index, result.trajectory.to_episode_data(result.stats.hdf5_attrs()))
    env.close()
    return path


def poses_of_states(task: str, states: np.ndarray) -> np.ndarray:
    """Body positions (N, n_body, 3) of each stored state, from a fresh env."""
    env = make_env(task)
    out = np.empty((len(states), env.model.nbody, 3))
    for t, state in enumerate(states):
        env.reset_to({"states": state})
        out[t] = env.data.xpos
    env.close()
    return out


def matches_bodies(node_positions: np.ndarray, body_pos: np.ndarray) -> bool:
    """Every instance of a handle sits at the position of some body of `body_pos`."""
    dist = np.linalg.norm(node_positions[:, None, :] - body_pos[None, :, :], axis=-1)
    return bool((dist.min(axis=1) <= POS_ATOL_M).all())
