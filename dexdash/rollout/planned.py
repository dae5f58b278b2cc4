"""The episodes of a `RunPlan` in one process: its env and policy, and episode `i` of it.

`load_plan(plan)` builds the plan's env and its agent's policy (bound to the env, checked
against its observations), as a worker does; `bind_to_env(plan, info, policy)` does the env
half for a process that has loaded the policy already (`dexdash eval`).
`run_plan(envs, policy, plan, indices)` runs episodes `indices` in lockstep over the envs,
episode `i` with seed `plan.episode_seed(i)` whichever process or row runs it and in
whatever order: the one entry of `dexdash eval`, its worker processes and the server's
workers (local and Ray).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dexdash.env import make_env_from_args, timing_of
from dexdash.io.video import VideoSink, VideoWriter, episode_video_path
from dexdash.policy.base import CheckpointInfo, IndexedPolicy, Policy, bind_policy
from dexdash.rollout.episode import BatchEpisode, Loop, run_rows
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.lanes import lanes_for
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.results import EpisodeResult, FrameSink
from dexdash.rollout.runner import run_episode
from dexdash.rollout.stepping import step_threads

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.robot.episode_timing import EpisodeTiming

__all__ = [
    "EPISODE_TORCH_THREADS",
    "EpisodeOutcome",
    "bind_to_env",
    "bind_to_envs",
    "load_plan",
    "load_plan_rows",
    "plan_lanes",
    "run_plan",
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
    envs, bound = bind_to_envs(plan, info, policy, rows=1)
    return envs[0], bound


def bind_to_envs(
    plan: RunPlan, info: CheckpointInfo, policy: Policy, *, rows: int
) -> tuple[list[Env], Policy]:
    """`rows` envs of the plan (one per batch row), and `policy` bound to them (to the one
    env itself when `rows` is 1); a CheckpointError (the envs closed) when the env lacks an
    observation the policy reads."""
    from dexdash.policy.base import validate_for_env

    envs: list[Env] = []
    try:
        envs.append(make_env_from_args(plan.env_args))
        if info.obs_keys:  # the expert and replay read none
            validate_for_env(info, envs[0].get_observation())
        envs += [make_env_from_args(plan.env_args) for _ in range(rows - 1)]
        return envs, bind_policy(policy, envs[0] if rows == 1 else envs)
    except BaseException:
        for env in envs:
            env.close()
        raise


def load_plan(plan: RunPlan, *, progress: bool = False) -> tuple[Env, Policy]:
    """Load the plan's agent and build its env, as a worker process does (torch, when the
    agent needs it, runs on `EPISODE_TORCH_THREADS` threads from here on)."""
    envs, policy, _ = load_plan_rows(plan, rows=1, progress=progress)
    return envs[0], policy


def load_plan_rows(
    plan: RunPlan, *, rows: int, progress: bool = False, sim_threads: int = 1
) -> tuple[list[Env], Policy, int]:
    """`load_plan` with `rows` envs (one per batch row of `run_plan`) times the lanes its
    policy runs in (`plan_lanes`, with `sim_threads` for the batch's env steps), and that
    lane count."""
    from dexdash.policy.agents.loader import open_agent
    from dexdash.policy.agents.remote import RemoteOptions

    opened = open_agent(
        plan.agent,
        trust_checkpoint=plan.trust_checkpoint,
        progress=progress,
        remote=RemoteOptions.of(plan),
    )
    policy = opened.policy(device=plan.device, dp_eval_steps=plan.dp_eval_steps)
    torch = sys.modules.get("torch")
    if torch is not None:  # oversubscribed cores make torch many times slower
        torch.set_num_threads(EPISODE_TORCH_THREADS)
    lanes = plan_lanes(plan, policy, rows=rows, episodes=plan.n_rollouts, sim_threads=sim_threads)
    envs, bound = bind_to_envs(plan, opened.info, policy, rows=rows * lanes)
    return envs, bound, lanes


def plan_lanes(plan: RunPlan, policy: Policy, *, rows: int, episodes: int, sim_threads: int) -> int:
    """The lanes a process runs `episodes` of the plan in, `rows` rows a lane
    (`dexdash.rollout.lanes.lanes_for`): one for a real robot's and in the cases
    `lanes_for` names."""
    if plan.real:
        return 1
    return lanes_for(
        policy, rows=rows, episodes=episodes, sim_threads=sim_threads, timing=plan.timing,
        video=plan.video is not None,
    )  # fmt: skip


@dataclass(eq=False)
class _EpisodeVideo:
    """Where an episode's frames go: the sink that renders them, its own file's writer."""

    sink: VideoSink | None = None
    writer: VideoWriter | None = None
    path: str | None = None

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    @property
    def frames(self) -> tuple[np.ndarray, ...]:
        return () if self.sink is None else tuple(self.sink.frames)


def _episode_video(
    plan: RunPlan,
    index: int,
    writers: Sequence[VideoWriter],
    video_dir: str | os.PathLike[str] | None,
    keep_frames: bool,
) -> _EpisodeVideo:
    video = plan.video
    if video is None:
        return _EpisodeVideo()
    all_writers = list(writers)
    out = _EpisodeVideo()
    if video_dir is not None:
        out.path = str(episode_video_path(video_dir, index))
        out.writer = VideoWriter(out.path, fps=video.fps)
        all_writers.append(out.writer)
    out.sink = VideoSink(
        all_writers,
        camera_names=video.camera_names,
        height=video.height,
        width=video.width,
        keep_frames=keep_frames,
    )
    return out


def _no_hooks(env: Env, index: int, row: int | None) -> Sequence[EpisodeHook]:
    return ()


def run_plan(
    envs: Sequence[Env],
    policy: Policy,
    plan: RunPlan,
    indices: Iterable[int],
    *,
    operator: Operator | None = None,
    hooks: Callable[[Env, int, int | None], Sequence[EpisodeHook]] = _no_hooks,
    writers: Sequence[VideoWriter] = (),
    video_dir: str | os.PathLike[str] | None = None,
    keep_frames: bool = False,
    sim_threads: int = 1,
    lanes: int = 1,
) -> Iterator[EpisodeOutcome]:
    """Episodes `indices` of `plan` (read lazily), each with seed `plan.episode_seed(index)`,
    over the rows of `envs` in lockstep (`dexdash.rollout.episode`; a row takes the next
    index the moment it is free); outcomes as they end. The one entry every executor calls.

    One env runs its episodes in order: a real robot's, one at a time with `operator`
    (`run_episode`), and its video frames go to `writers` (the caller's open files) as they
    are rendered. `hooks(env, index, row)` watch an episode (`row` is None with one env);
    with a video in the plan, each episode's file goes to `video_dir` when given and its
    frames are kept in the outcome with `keep_frames`. With several envs their env steps run
    on `sim_threads` threads, in `lanes` groups (`dexdash.rollout.lanes`; the envs are
    `lanes` times the batch's rows).
    """
    if len(envs) == 1 and envs[0].real:
        for index in indices:
            yield _operated_episode(
                envs[0], policy, plan, index, operator=operator, hooks=hooks(envs[0], index, None),
                writers=writers, video_dir=video_dir, keep_frames=keep_frames,
            )  # fmt: skip
        return
    videos: dict[int, _EpisodeVideo] = {}
    row_of = {id(env): row for row, env in enumerate(envs)} if len(envs) > 1 else {}
    shared = tuple(writers) if len(envs) == 1 else ()  # in index order: one row only

    def episode(index: int) -> BatchEpisode:
        def sinks(env: Env) -> Sequence[FrameSink]:
            video = videos[index] = _episode_video(plan, index, shared, video_dir, keep_frames)
            return () if video.sink is None else (video.sink,)

        return BatchEpisode(
            index=index,
            seed=plan.episode_seed(index),
            hooks=lambda env: hooks(env, index, row_of.get(id(env))),
            sinks=sinks,
            done=lambda: videos[index].close() if index in videos else None,
        )

    loop = Loop(
        horizon=plan.horizon,
        video_skip=plan.video_skip,
        record_obs=plan.record_obs,
        transforms=plan.transforms,
        timing=plan.timing,
    )
    with step_threads(envs, sim_threads) as threads:
        episodes = (episode(i) for i in indices)
        for result in run_rows(envs, policy, episodes, loop, threads=threads, lanes=lanes):
            video = videos.pop(result.stats.index, _EpisodeVideo())
            yield EpisodeOutcome(
                result=result,
                frames=video.frames,
                episode_video=video.path,
                timing=timing_of(envs[0]) if len(envs) == 1 else None,  # its last episode's
            )


def _operated_episode(
    env: Env,
    policy: Policy,
    plan: RunPlan,
    index: int,
    *,
    operator: Operator | None,
    hooks: Sequence[EpisodeHook],
    writers: Sequence[VideoWriter],
    video_dir: str | os.PathLike[str] | None,
    keep_frames: bool,
) -> EpisodeOutcome:
    """Real-robot episode `index`: the operator confirms, may stop and labels it."""
    if isinstance(policy, IndexedPolicy):
        policy.seek_episode(index)
    video = _episode_video(plan, index, writers, video_dir, keep_frames)
    try:
        result = run_episode(
            env,
            policy,
            horizon=plan.horizon,
            seed=plan.episode_seed(index),
            index=index,
            operator=operator,
            sinks=() if video.sink is None else (video.sink,),
            video_skip=plan.video_skip,
            record_obs=plan.record_obs,
            hooks=hooks,
            transforms=plan.transforms,
        )
    finally:
        video.close()
    return EpisodeOutcome(
        result=result, frames=video.frames, episode_video=video.path, timing=timing_of(env)
    )
