"""EpisodeFeed on the real env through `run_episode`: what a worker publishes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import dexdash
from dexdash.env import make_env
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout.runner import run_episode
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.viz import EpisodeFeed, PoseReceiver
from dexdash.viz.channel import model_id


class HoldPolicy:
    """Holds the robot where it is."""

    def __init__(self, env) -> None:
        self.env = env

    def start_episode(self, n: int = 1, *, seeds=None) -> None:
        pass

    def __call__(self, obs):
        return self.env.hold_action()


def _drain(receiver: PoseReceiver) -> list:
    frames = []
    while (frame := receiver.recv(0.3)) is not None:
        frames.append(frame)
    return frames


def test_feed_publishes_an_episode_from_reset_to_its_end():
    env = make_env("lift_box")
    with PoseReceiver() as receiver, EpisodeFeed(receiver.address, worker="w3") as feed:
        policy = bind_policy(ExpertAgent(), env)
        hook = feed.episode(env, job_id="jobF", episode_index=5)
        result = run_episode(env, policy, horizon=200, seed=1, hooks=[hook])
        frames = _drain(receiver)

    steps = len(result.trajectory)
    assert result.stats.success
    first, last = frames[0], frames[-1]
    assert first.step == 0 and not first.ended
    assert last.ended and last.step == steps
    assert last.success and last.return_ == result.stats.return_
    assert [f.seq for f in frames] == sorted(f.seq for f in frames)
    assert len({f.step for f in frames}) > 2  # frames while it ran, not only start and end
    # The rate cap: at most one frame per step (the expert runs faster than 30 Hz here).
    assert feed.publisher.sent <= steps + 2
    assert feed.publisher.sent + feed.publisher.skipped == steps + 2  # reset + steps + end
    meta = last.meta
    assert (meta.job_id, meta.episode_index, meta.worker) == ("jobF", 5, "w3")
    assert meta.model_id == model_id(env.model_xml)
    assert meta.env_args == env.serialize()
    # The last frame holds the poses the env ended in.
    np.testing.assert_allclose(last.body_pos_world_m, env.data.xpos, atol=1e-5)
    np.testing.assert_allclose(last.body_quat_world_wxyz, env.data.xquat, atol=1e-6)
    env.close()


def test_feed_is_quiet_outside_an_episode_and_never_wraps_the_env():
    env = make_env("lift_box")
    with PoseReceiver() as receiver, EpisodeFeed(receiver.address, worker="w0") as feed:
        step = env.step
        hook = feed.episode(env, job_id="j", episode_index=0)
        assert env.step == step  # the env is the same object, its methods unchanged
        env.reset()
        env.step(env.hold_action())
        assert receiver.recv(0.2) is None
        with hook:
            env.reset()
            hook.after_reset(env)
        frames = _drain(receiver)
    assert [(f.step, f.ended) for f in frames] == [(0, False), (0, True)]
    env.close()


class ListInfoEnv(BimanualEnv):
    """An env whose step info is a list, which the feed does not expect (a feed bug)."""

    def step(self, action):
        obs, reward, done, info = super().step(action)
        return obs, reward, done, [info]


def test_a_failing_feed_never_stops_the_episode(capsys):
    env = ListInfoEnv("lift_box")
    with PoseReceiver() as receiver, EpisodeFeed(receiver.address, worker="w0") as feed:
        hook = feed.episode(env, job_id="j", episode_index=0)
        result = run_episode(env, HoldPolicy(env), horizon=3, seed=0, hooks=[hook])
        frames = _drain(receiver)
    assert len(result.trajectory) == 3  # the steps ran
    assert "viewer feed stopped publishing" in capsys.readouterr().err
    assert [f.step for f in frames] == [0]  # the reset frame; then the feed went quiet
    env.close()


def test_the_worker_side_does_not_load_viser():
    # A spawned worker imports the feed for every job; viser and mjviser cost about a second.
    code = "import sys, dexdash.viz; dexdash.viz.EpisodeFeed; print('viser' in sys.modules)"
    root = Path(dexdash.__file__).resolve().parents[1]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
    }
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip() == "False"
