"""Episodes of one evaluation in parallel processes (`dexdash eval --workers N`).

`--workers N` runs N episodes at a time: in the calling process, which has its env and
policy loaded already, and in N-1 workers. Each worker is a `spawn`ed process (never
forked: MuJoCo's GL contexts and torch do not survive a fork) that builds its env and loads
its policy once; every process takes episode indices from one shared queue until it is
empty, and results come back as they finish, in any order.

A worker's start-up is seconds of CPU (an interpreter and, for a checkpoint, torch). The
workers start before the calling process loads its own agent, import what that agent needs
meanwhile (`EpisodePool(n, agent=...)`) and get their env and job once the caller knows
them (`start`), so a fresh `dexdash eval --workers 2` spends its start-up once, not twice
in a row. The calling process runs its share of the episodes from the first one, so no core
idles while a worker loads.
Episode `i` always runs with `derive_seed(base_seed, i)`, so the worker that runs it and
the order do not change its result. `run_indexed_episode` is the one code path that runs an
episode, in a worker or in the calling process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.errors import DexdashError
from dexdash.io.video import VideoSink, VideoWriter, episode_video_path
from dexdash.rollout.runner import EpisodeResult, run_episode
from dexdash.seeding import derive_seed

__all__ = [
    "EpisodeJob",
    "EpisodeOutcome",
    "EpisodePool",
    "LiveView",
    "VideoSettings",
    "WorkerError",
    "WorkerSetup",
    "run_indexed_episode",
    "torch_threads",
]

# torch intra-op threads of every process that runs episodes. The same count everywhere
# makes an episode's float results identical whichever process runs it (a different count
# changes the reduction order), and one per process never oversubscribes the cores: the
# parallelism is the workers'. At batch 1 a second thread gains little even on idle cores
# and costs a lot on busy ones (BENCHMARKS.md, "Policy inference").
EPISODE_TORCH_THREADS = 1

# How often the parent checks that its workers are alive while it waits for a result.
_POLL_S = 0.5
# How long a terminated worker gets before it is killed.
_KILL_AFTER_S = 5.0
# How long the calling process waits for a queued index before it leaves them to workers.
_TAKE_S = 1.0


class WorkerError(DexdashError, RuntimeError):
    """A worker process failed: its traceback is part of the message."""


@dataclass(frozen=True)
class VideoSettings:
    """What a frame is (cameras side by side, each `height` x `width`) and where it goes."""

    camera_names: tuple[str, ...]
    height: int
    width: int
    fps: float
    per_episode_dir: str | None  # episode videos are written where the episode runs
    keep_frames: bool  # frames travel back for the combined --video_path file


@dataclass(frozen=True)
class LiveView:
    """Where episodes publish their poses for the live viewer (`--render`), and the name
    they go by there (the viewer lists episode `i` of run `run_name`)."""

    address: tuple[str, int]
    run_name: str


@dataclass(frozen=True)
class EpisodeJob:
    """How to run every episode of a run: everything but the episode index."""

    base_seed: int
    horizon: int
    video_skip: int
    record_obs: bool
    video: VideoSettings | None = None
    rate_hz: float | None = None
    live: LiveView | None = None


_FEEDS: dict[tuple[str, int], Any] = {}  # this process's viewer feeds, one per address


def _shown(env: Any, index: int, live: LiveView | None) -> Any:
    """A context in which `env`'s poses go to the live viewer as episode `index`."""
    if live is None or not hasattr(env, "model"):
        return nullcontext()
    from dexdash.viz.feed import EpisodeFeed

    feed = _FEEDS.get(live.address)
    if feed is None:
        feed = _FEEDS[live.address] = EpisodeFeed(live.address, worker=f"pid {os.getpid()}")
    feed.watch(env)
    return feed.episode(env, job_id=live.run_name, episode_index=index)


@dataclass(frozen=True)
class WorkerSetup:
    """What a worker needs to build its own env and policy."""

    agent: str
    env_args: dict[str, Any]
    dp_eval_steps: int | None
    trust_checkpoint: bool
    torch_threads: int
    job: EpisodeJob


@dataclass(frozen=True, eq=False)
class EpisodeOutcome:
    """One finished episode: its result, the frames (if kept) and where time went."""

    result: EpisodeResult
    frames: tuple[np.ndarray, ...] = ()
    episode_video: str | None = None
    sim_s: float = 0.0  # inside env.step
    policy_s: float = 0.0  # inside policy(obs)
    worker_pid: int = field(default_factory=os.getpid)


class StepClock:
    """Times every `env.step` of one env (installed on the instance, so `env` is unchanged)."""

    def __init__(self, env: Any) -> None:
        self.total_s = 0.0
        step = env.step
        perf_counter = time.perf_counter

        def timed_step(action: Any) -> Any:
            t0 = perf_counter()
            try:
                return step(action)
            finally:
                self.total_s += perf_counter() - t0

        env.step = timed_step

    def lap(self) -> float:
        """Seconds inside env.step since the previous lap."""
        total, self.total_s = self.total_s, 0.0
        return total


def run_indexed_episode(
    env: Any,
    policy: Any,
    index: int,
    job: EpisodeJob,
    *,
    clock: StepClock,
    operator: Any = None,
    writers: tuple[VideoWriter, ...] = (),
) -> EpisodeOutcome:
    """Run episode `index` of `job` (seed `derive_seed(job.base_seed, index)`).

    Frames go to `writers` (the caller's open files), to this episode's own file when
    `job.video.per_episode_dir` is set, and are kept in the outcome when
    `job.video.keep_frames`.
    """
    _position_replay(policy, index)
    video = job.video
    sink = None
    episode_writer = None
    episode_video = None
    if video is not None:
        all_writers = list(writers)
        if video.per_episode_dir is not None:
            episode_video = str(episode_video_path(video.per_episode_dir, index))
            episode_writer = VideoWriter(episode_video, fps=video.fps)
            all_writers.append(episode_writer)
        sink = VideoSink(
            all_writers,
            camera_names=video.camera_names,
            height=video.height,
            width=video.width,
            keep_frames=video.keep_frames,
        )
    clock.lap()
    try:
        with _shown(env, index, job.live):
            result = run_episode(
                env,
                policy,
                horizon=job.horizon,
                seed=derive_seed(job.base_seed, index),
                index=index,
                operator=operator,
                sinks=() if sink is None else (sink,),
                video_skip=job.video_skip,
                record_obs=job.record_obs,
                rate_hz=job.rate_hz,
            )
    finally:
        if episode_writer is not None:
            episode_writer.close()
    return EpisodeOutcome(
        result=result,
        frames=tuple(sink.frames) if sink is not None else (),
        episode_video=episode_video,
        sim_s=clock.lap(),
        policy_s=float(sum(result.stats.policy_latencies_s)),
    )


def _position_replay(policy: Any, index: int) -> None:
    """A replay agent replays demo `index` in episode `index`, whoever runs it."""
    from dexdash.policy.replay import ReplayPolicy

    if isinstance(policy, ReplayPolicy):
        policy.next_episode = index


def _needs_loader(agent: str, dp_eval_steps: int | None) -> bool:
    """Whether loading `agent` goes through `dexdash.policy.loader` (which imports torch)."""
    from dexdash.policy.expert import EXPERT

    return not (agent == EXPERT and dp_eval_steps is None)


def load_agent_policy(
    agent: str, *, dp_eval_steps: int | None, trust_checkpoint: bool, progress: bool
) -> tuple[Any, Any]:
    """`dexdash.policy.load_agent`, except that the scripted expert is built directly.

    The loader module imports torch (seconds per process) and the expert needs none: a
    worker pool of the expert then starts in a fraction of the time.
    """
    if not _needs_loader(agent, dp_eval_steps):
        from dexdash.policy.expert import ExpertAgent

        expert = ExpertAgent()
        return expert, expert.info()
    from dexdash.policy.loader import load_agent

    return load_agent(
        agent, dp_eval_steps=dp_eval_steps, trust_checkpoint=trust_checkpoint, progress=progress
    )


def load_env_and_policy(setup: WorkerSetup) -> tuple[Any, Any]:
    """Build the env from `setup.env_args` and the agent's policy bound to it."""
    from dexdash.env import make_env_from_args
    from dexdash.policy.base import bind_policy

    env = make_env_from_args(setup.env_args)
    policy, _ = load_agent_policy(
        setup.agent,
        dp_eval_steps=setup.dp_eval_steps,
        trust_checkpoint=setup.trust_checkpoint,
        progress=False,
    )
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(setup.torch_threads)
    return env, bind_policy(policy, env)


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


def _worker_main(
    agent: str, dp_eval_steps: int | None, setups: Any, jobs: Any, results: Any
) -> None:
    """A worker process: import what `agent` needs, wait for its `WorkerSetup` (None: the
    pool closed first), load once, then run episode indices from `jobs` until None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    # Mesa's CPU renderer (llvmpipe) renders with one thread per core by default; the
    # workers already use the cores, so each renders on one (before its first GL context).
    os.environ.setdefault("LP_NUM_THREADS", "1")
    pid = os.getpid()
    try:
        if _needs_loader(agent, dp_eval_steps):
            import dexdash.policy.loader  # noqa: F401  (torch: most of a start-up)
        setup = setups.get()
        if setup is None:
            return
        env, policy = load_env_and_policy(setup)
        clock = StepClock(env)
    except BaseException:
        results.put(("failed", None, pid, traceback.format_exc()))
        return
    results.put(("ready", None, pid, None))
    while True:
        index = jobs.get()
        if index is None:
            break
        try:
            outcome = run_indexed_episode(env, policy, index, setup.job, clock=clock)
        except BaseException:
            results.put(("failed", index, pid, traceback.format_exc()))
            return
        results.put(("done", index, pid, outcome))
    env.close()


class EpisodePool:
    """`n_workers` spawned processes running the episodes of one `WorkerSetup`.

    They start at once and import what `agent` (with `dp_eval_steps`) needs; `start(setup)`
    (or `setup=` here) tells them the env to build, the agent's options and the job. A pool
    closed before that stops its workers where they are.
    """

    def __init__(
        self,
        n_workers: int,
        *,
        agent: str,
        dp_eval_steps: int | None = None,
        setup: WorkerSetup | None = None,
    ) -> None:
        if n_workers < 1:
            raise ValueError(f"n_workers must be >= 1; got {n_workers}")
        self._ctx = mp.get_context("spawn")
        self._setups = self._ctx.Queue()
        self._jobs = self._ctx.Queue()
        self._results = self._ctx.Queue()
        self._agent = (agent, dp_eval_steps)
        self._processes = [
            self._ctx.Process(
                target=_worker_main,
                args=(agent, dp_eval_steps, self._setups, self._jobs, self._results),
                name=f"dexdash-eval-worker-{k}",
                daemon=True,
            )
            for k in range(n_workers)
        ]
        self._started = False
        self._closed = False
        for process in self._processes:
            process.start()
        if setup is not None:
            self.start(setup)

    def __enter__(self) -> EpisodePool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def n_workers(self) -> int:
        return len(self._processes)

    def start(self, setup: WorkerSetup) -> None:
        """Give every worker `setup`: they build its env and policy, then take episodes."""
        if self._started:
            raise RuntimeError("the pool's workers have their setup already")
        if (setup.agent, setup.dp_eval_steps) != self._agent:
            raise ValueError(
                f"the pool's workers were started for agent {self._agent[0]!r} "
                f"(dp_eval_steps {self._agent[1]}), not {setup.agent!r} "
                f"(dp_eval_steps {setup.dp_eval_steps})"
            )
        for _ in self._processes:
            self._setups.put(setup)
        self._started = True

    def run(
        self,
        indices: list[int],
        *,
        local: Callable[[int], EpisodeOutcome] | None = None,
    ) -> Iterator[EpisodeOutcome]:
        """Yield the outcome of every index as it finishes (any order).

        `local(index)` runs an episode in the calling process: the caller takes episodes
        from the same queue as the workers (collecting their results between its own
        episodes), from the start, while the workers are still loading. It leaves at least
        one episode per worker, so that a run the caller could finish alone before the
        workers are up still ends in parallel. A worker that raises or dies ends the run
        with a `WorkerError` holding its traceback.
        """
        if not self._started:
            raise RuntimeError("EpisodePool.run before start(setup): the workers wait for it")
        for index in indices:
            self._jobs.put(index)
        for _ in self._processes:
            self._jobs.put(None)
        pending = set(indices)
        helping = local is not None
        n_local = 0
        while pending:
            helping = helping and len(indices) - n_local > len(self._processes)
            message = self._next_message(block=not helping)
            if message is None:  # no worker result waiting: run one episode here
                index = self._take_job()
                if index is None:
                    helping = False
                    continue
                n_local += 1
                pending.discard(index)
                yield local(index)
                continue
            kind, index, pid, payload = message
            if kind == "failed":
                where = (
                    "while loading its env and policy" if index is None else (f"in episode {index}")
                )
                raise WorkerError(f"worker (pid {pid}) failed {where}:\n{payload}")
            elif kind == "done":
                pending.discard(index)
                yield payload

    def _take_job(self) -> int | None:
        """The next queued index for the calling process, or None when none is left."""
        try:
            index = self._jobs.get(timeout=_TAKE_S)
        except queue.Empty:
            return None
        if index is None:
            self._jobs.put(None)  # a worker's stop sentinel: give it back
        return index

    def _next_message(self, *, block: bool) -> tuple | None:
        """The next worker message; None at once when not blocking and there is none."""
        while True:
            try:
                return self._results.get(timeout=_POLL_S) if block else self._results.get_nowait()
            except queue.Empty:
                dead = [p for p in self._processes if p.exitcode not in (None, 0)]
                if dead or all(p.exitcode is not None for p in self._processes):
                    codes = ", ".join(f"{p.name} exit code {p.exitcode}" for p in self._processes)
                    raise WorkerError(
                        f"worker process(es) ended before the run did ({codes})"
                    ) from None
                if not block:
                    return None

    def close(self) -> None:
        """Stop the workers at once and free the queues.

        After a whole run the workers hold nothing of it (every result is in, episode videos
        are closed before their result is sent), so they are not left to shut their
        interpreters down: that would only add to the run's wall time.
        """
        if self._closed:
            return
        self._closed = True
        for process in self._processes:
            if process.is_alive():
                process.terminate()
        for process in self._processes:
            process.join(timeout=_KILL_AFTER_S)
            if process.is_alive():
                process.kill()
                process.join()
        for q in (self._setups, self._jobs, self._results):
            q.close()
            q.cancel_join_thread()
