"""The episodes of a `RunPlan` in one process: its env and policy, and episode `i` of it.

`load_plan(plan)` builds the plan's env and its agent's policy (bound to the env, checked
against its observations), as a worker does; `bind_to_env(plan, info, policy)` does the env
half for a process that has loaded the policy already (`dexdash eval`).
`run_planned_episode(env, policy, plan, index)` runs episode `index` with seed
`plan.episode_seed(index)`, whichever process runs it and in whatever order: the one code
path of an episode in `dexdash eval`, its worker processes and the server's workers.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dexdash.env import make_env_from_args, timing_of
from dexdash.io.video import VideoSink, VideoWriter, episode_video_path
from dexdash.policy.base import CheckpointInfo, IndexedPolicy, Policy, bind_policy
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.runner import EpisodeResult, run_episode

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.robot.episode_timing import EpisodeTiming

__all__ = [
    "EPISODE_TORCH_THREADS",
    "EpisodeOutcome",
    "bind_to_env",
    "load_plan",
    "run_planned_episode",
    "torch_threads",
]

# torch intra-op threads of every process that runs episodes. The same count everywhere
# makes an episode's float results identical whichever process runs it (a different count
# changes the reduction order), and one per process never oversubscribes the cores: the
# parallelism is the workers'. At batch 1 a second thread gains little even on idle cores
# and costs a lot on busy ones (BENCHMARKS.md, "Policy inference").
EPISODE_TORCH_THREADS = 1


@dataclass(frozen=True, eq=False)
class EpisodeOutcome:
    """One finished episode: its result, the frames (if kept), its video file, a robot
    agent's timing figures (None in the simulator) and the process that ran it."""

    result: EpisodeResult
    frames: tuple[np.ndarray, ...] = ()
    episode_video: str | None = None
    timing: EpisodeTiming | None = None
    worker_pid: int = field(default_factory=os.getpid)

    @property
    def sim_s(self) -> float:
        """Seconds inside `env.step` (physics, IK and observations)."""
        return self.result.sim_s

    @property
    def policy_s(self) -> float:
        """Seconds inside the policy's calls."""
        return float(sum(self.result.stats.policy_latencies_s))


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with `n` torch intra-op threads (if torch is loaded), then restore."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def bind_to_env(plan: RunPlan, info: CheckpointInfo, policy: Policy) -> tuple[Env, Policy]:
    """The plan's env, and `policy` bound to it; a CheckpointError (the env is closed) when
    the env lacks an observation the policy reads."""
    from dexdash.policy.base import validate_for_env

    env = make_env_from_args(plan.env_args)
    try:
        if info.obs_keys:  # the expert and replay read none
            validate_for_env(info, env.get_observation())
        return env, bind_policy(policy, env)
    except BaseException:
        env.close()
        raise


def load_plan(plan: RunPlan, *, progress: bool = False) -> tuple[Env, Policy]:
    """Load the plan's agent and build its env, as a worker process does (torch, when the
    agent needs it, runs on `EPISODE_TORCH_THREADS` threads from here on)."""
    from dexdash.policy.loader import open_agent

    opened = open_agent(plan.agent, trust_checkpoint=plan.trust_checkpoint, progress=progress)
    policy = opened.policy(dp_eval_steps=plan.dp_eval_steps)
    torch = sys.modules.get("torch")
    if torch is not None:  # oversubscribed cores make torch many times slower
        torch.set_num_threads(EPISODE_TORCH_THREADS)
    return bind_to_env(plan, opened.info, policy)


def run_planned_episode(
    env: Env,
    policy: Policy,
    plan: RunPlan,
    index: int,
    *,
    operator: Operator | None = None,
    hooks: Sequence[EpisodeHook] = (),
    writers: Sequence[VideoWriter] = (),
    video_dir: str | os.PathLike[str] | None = None,
    keep_frames: bool = False,
) -> EpisodeOutcome:
    """Run episode `index` of `plan` (seed `plan.episode_seed(index)`).

    With a video in the plan, frames go to `writers` (the caller's open files), to this
    episode's own file in `video_dir` when given, and are kept in the outcome with
    `keep_frames` (for a combined video another process writes).
    """
    if isinstance(policy, IndexedPolicy):
        policy.seek_episode(index)  # a replay plays demo `index` in episode `index`
    video = plan.video
    sink = None
    episode_writer = None
    episode_video = None
    if video is not None:
        all_writers = list(writers)
        if video_dir is not None:
            episode_video = str(episode_video_path(video_dir, index))
            episode_writer = VideoWriter(episode_video, fps=video.fps)
            all_writers.append(episode_writer)
        sink = VideoSink(
            all_writers,
            camera_names=video.camera_names,
            height=video.height,
            width=video.width,
            keep_frames=keep_frames,
        )
    try:
        result = run_episode(
            env,
            policy,
            horizon=plan.horizon,
            seed=plan.episode_seed(index),
            index=index,
            operator=operator,
            sinks=() if sink is None else (sink,),
            video_skip=plan.video_skip,
            record_obs=plan.record_obs,
            hooks=hooks,
        )
    finally:
        if episode_writer is not None:
            episode_writer.close()
    return EpisodeOutcome(
        result=result,
        frames=tuple(sink.frames) if sink is not None else (),
        episode_video=episode_video,
        timing=timing_of(env),
    )
