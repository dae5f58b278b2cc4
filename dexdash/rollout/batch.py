"""Episodes in lockstep: B envs, one policy call per control step for all of them.

`run_batch(envs, policy, episodes, horizon=...)` steps one env per batch row. Each control
step asks the policy once, `policy.act_batch` over every row (a diffusion policy denoises
only the rows whose action queue is empty, in one forward), then steps each row's env. The
moment a row's episode ends (success, the horizon, done, a rollout exception) its result is
yielded and the row takes the next episode from `episodes` (`policy.restart_row`); a row
with none left is fed its last observation and its actions are dropped.

A policy that acts from a queue of predicted actions (a `ChunkedPolicy`: a diffusion
policy runs its network every `action_horizon` steps) starts a freed row's next episode on
the next step where the other rows run the network, so that every row stays in one phase
and each forward serves the whole batch (a row started in between would make the batch run
a small forward on most steps). The row waits at most `action_horizon - 1` steps; other
policies start it at once.

With `sim_threads` > 1 the rows' env steps of a control step run on that many threads (a
MuJoCo step releases the GIL, and every row has its own model and data; not for envs whose
step renders observations, whose GL context is this thread's), then each row's
step is recorded, hooked and rendered in row order on the calling thread, as with one. A
worker that has the machine's cores to itself (one worker, a GPU policy) so spreads the
physics of its rows over them; the results are the same bit for bit, whatever the count.

What holds against running the same episodes one at a time (`run_episode`): episode `i`
gets its seed for the env and for the policy's noise whichever row it runs in, so its env
seed, initial state and first observation are identical, and a deterministic policy (the
expert, a replay) acts identically; a network's actions agree to float tolerance (a batched
matmul is not bitwise the batch-1 one), and from there the trajectories may drift apart as
any two float-different runs do. Per-row timing is lockstep timing: an episode's policy
latency is the batched call it waited for, its time and control rate include the other
rows' steps. Simulated episodes only: a real robot runs one episode at a time.
"""

from __future__ import annotations

import contextlib
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import PolicyError, SpecError
from dexdash.policy.base import ChunkedPolicy, RowRestartPolicy
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.runner import (
    LABEL_AUTO,
    EpisodeRecorder,
    EpisodeResult,
    FrameSink,
    episode_result,
    server_times,
)

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy

__all__ = ["SIM_THREADS_ENV", "BatchEpisode", "run_batch", "sim_threads_for"]


SIM_THREADS_ENV = "DEXDASH_SIM_THREADS"


def sim_threads_for(processes: int, *, cores: float | None = None) -> int:
    """Threads for the env steps of a batch in each of `processes` processes that share
    `cores` (default: this machine's usable cores; a Ray actor passes the CPUs it was
    given), at least one; `$DEXDASH_SIM_THREADS` sets the number (as `OMP_NUM_THREADS` does
    for OpenMP), e.g. 1 to leave cores to other work."""
    import os

    given = os.environ.get(SIM_THREADS_ENV, "").strip()
    if given:
        if not given.isdigit() or int(given) < 1:
            raise SpecError(f"${SIM_THREADS_ENV} must be an integer >= 1; got {given!r}")
        return int(given)
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
    return max(1, int(cores) // max(1, processes))


@dataclass(frozen=True)
class BatchEpisode:
    """An episode to run in a batch: its index and seed, and what watches it (made for the
    row's env when the episode starts there)."""

    index: int
    seed: int
    hooks: Callable[[Env], Sequence[EpisodeHook]] = lambda env: ()
    sinks: Callable[[Env], Sequence[FrameSink]] = lambda env: ()
    # Told once the episode has ended, whatever the reason (its video file is closed here).
    done: Callable[[], None] = lambda: None


@dataclass(eq=False)
class _Row:
    env: Env
    episode: BatchEpisode | None = None
    obs: Any = None
    recorder: EpisodeRecorder | None = None
    hooks: Sequence[EpisodeHook] = ()
    sinks: Sequence[FrameSink] = ()
    step: int = 0
    t_loop: float = 0.0
    t_last: float = 0.0
    state: np.ndarray = field(default_factory=lambda: np.zeros(0))


def run_batch(
    envs: Sequence[Env],
    policy: Policy,
    episodes: Iterable[BatchEpisode],
    *,
    horizon: int,
    video_skip: int = 5,
    record_obs: bool = False,
    sim_threads: int = 1,
) -> Iterator[EpisodeResult]:
    """Run `episodes` over the rows of `envs` in lockstep (see the module docstring); yield
    each result as its episode ends. `policy` is bound to `envs` (one row each) and must be
    a `RowRestartPolicy`; `sim_threads` step the rows' envs. An exception from a hook (a
    cancel, a stop) ends the whole batch: every running episode's `after_episode` hooks
    and `done` are told first."""
    if not isinstance(policy, RowRestartPolicy):
        raise SpecError(
            f"{type(policy).__name__} cannot start a new episode in one row of a batch "
            "(no restart_row): run it with --batch_size 1"
        )
    if any(env.real for env in envs):
        raise SpecError("a real robot runs one episode at a time: use --batch_size 1")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be an int >= 1; got {horizon!r}")
    if isinstance(video_skip, bool) or not isinstance(video_skip, int) or video_skip < 1:
        raise ValueError(f"video_skip must be an int >= 1; got {video_skip!r}")
    if isinstance(sim_threads, bool) or not isinstance(sim_threads, int) or sim_threads < 1:
        raise ValueError(f"sim_threads must be an int >= 1; got {sim_threads!r}")
    with contextlib.ExitStack() as stack:
        threads = None
        # An env whose step renders (images, a point cloud) is stepped on this thread: its
        # GL context is current here. Any other env says so by lacking `renders_in_step`.
        renders = any(getattr(env, "renders_in_step", True) for env in envs)
        if sim_threads > 1 and len(envs) > 1 and not renders:
            threads = stack.enter_context(
                ThreadPoolExecutor(min(sim_threads, len(envs)), thread_name_prefix="dexdash-sim")
            )
        yield from _run(envs, policy, episodes, horizon, video_skip, record_obs, threads)


def _run(
    envs: Sequence[Env],
    policy: Any,
    episodes: Iterable[BatchEpisode],
    horizon: int,
    video_skip: int,
    record_obs: bool,
    threads: ThreadPoolExecutor | None,
) -> Iterator[EpisodeResult]:
    queue = iter(episodes)
    first = [e for _, e in zip(envs, queue, strict=False)]
    if not first:
        return
    rows = [_Row(env) for env in envs[: len(first)]]
    policy.start_episode(len(rows), seeds=[e.seed for e in first])
    try:
        for i, episode in enumerate(first):
            _start(rows[i], i, episode, policy, record_obs)
        waiting: dict[int, BatchEpisode] = {}  # freed rows and the episode each starts next
        while waiting or any(r.episode is not None for r in rows):
            if waiting and _in_phase(rows, policy):
                for i, episode in waiting.items():
                    _start(rows[i], i, episode, policy, record_obs)
                waiting.clear()
            if not any(r.episode is not None for r in rows):
                continue
            for i, result in _lockstep(rows, policy, horizon, video_skip, threads):
                yield result
                following = next(queue, None)
                if following is not None:
                    waiting[i] = following
    finally:
        for row in rows:
            if row.episode is not None:  # the batch was cut short
                _end_watchers(row)


def _in_phase(rows: list[_Row], policy: Any) -> bool:
    """Whether a freed row may start now: the policy runs its network on this step for the
    running rows anyway (or it has no action queue, or no row runs)."""
    running = [i for i, r in enumerate(rows) if r.episode is not None]
    if not running or not isinstance(policy, ChunkedPolicy):
        return True
    return any(policy.queued_actions(i) == 0 for i in running)


def _start(row: _Row, i: int, episode: BatchEpisode, policy: Any, record_obs: bool) -> None:
    """Reset row `i`'s env for `episode` and start it in the policy's row `i`."""
    env = row.env
    t_start = time.perf_counter()
    env.seed(episode.seed)
    row.obs = env.reset()
    row.recorder = EpisodeRecorder(env.get_state(), record_obs=record_obs, t_start=t_start)
    policy.restart_row(i, index=episode.index, seed=episode.seed)
    row.episode, row.step = episode, 0
    row.hooks, row.sinks = tuple(episode.hooks(env)), tuple(episode.sinks(env))
    for hook in row.hooks:
        hook.after_reset(env)
        hook.after_observation(env, 0, row.obs)
    for sink in row.sinks:
        sink.on_frame(env, 0)
    row.t_loop = row.t_last = time.perf_counter()


@dataclass(frozen=True)
class _Stepped:
    """One row's env step: what it returned, or the traceback of a rollout exception."""

    returned: tuple[Any, float, bool, dict[str, Any]] | None
    sim_s: float
    error: str | None = None


def _step(env: Env, action: Any) -> _Stepped:
    t1 = time.perf_counter()
    try:
        returned = env.step(action)
    except tuple(env.rollout_exceptions):
        return _Stepped(None, time.perf_counter() - t1, traceback.format_exc())
    return _Stepped(returned, time.perf_counter() - t1)


def _lockstep(
    rows: list[_Row],
    policy: Any,
    horizon: int,
    video_skip: int,
    threads: ThreadPoolExecutor | None = None,
) -> Iterator[tuple[int, EpisodeResult]]:
    """One control step of every running row; the rows whose episode ended, with results."""
    perf_counter = time.perf_counter
    active = [i for i, r in enumerate(rows) if r.episode is not None]
    for i in active:
        row = rows[i]
        for hook in row.hooks:
            hook.before_step(row.env, row.step)
        row.state = np.asarray(row.env.get_state()["states"], dtype=np.float64)
    t0 = perf_counter()
    failed: dict[int, str] = {}
    actions: Any
    try:
        actions = policy.act_batch([r.obs for r in rows])
    except PolicyError as exc:  # a policy server's fault: the rows it names end, the rest go on
        errors = exc.row_errors if exc.row_errors is not None else dict.fromkeys(active, str(exc))
        failed = {i: f"dexdash.errors.PolicyError: {m}\n" for i, m in errors.items()}
        actions = exc.actions if exc.row_errors is not None else None
    latency_s = perf_counter() - t0
    stepping = [i for i in active if i not in failed]
    if threads is not None:
        stepped = dict(
            zip(
                stepping,
                threads.map(lambda i: _step(rows[i].env, actions[i]), stepping),
                strict=True,
            )
        )
    else:  # stepped one by one below, each just before it is recorded
        stepped = {}
    for i in active:
        row = rows[i]
        if i in failed:
            yield i, _finish(row, success=False, error=failed[i])
            continue
        env, recorder = row.env, row.recorder
        assert recorder is not None
        result = stepped[i] if i in stepped else _step(env, actions[i])
        error = result.error
        success = done = False
        try:
            if result.returned is not None:
                next_obs, reward, done, info = result.returned
                recorder.record(
                    row.state, actions[i], reward, row.obs, next_obs, latency_s=latency_s,
                    sim_s=result.sim_s, server_s=server_times(policy, i),
                )  # fmt: skip
                row.step += 1
                for hook in row.hooks:
                    hook.after_step(env, row.step - 1, float(reward), info)
                    hook.after_observation(env, row.step, next_obs)
                if row.sinks and row.step % video_skip == 0:
                    for sink in row.sinks:
                        sink.on_frame(env, row.step)
                row.t_last = perf_counter()
                success = bool(env.is_success()["task"])
                if not (done or success):
                    row.obs = next_obs
        except tuple(env.rollout_exceptions):
            error = traceback.format_exc()
        if error is not None or done or success or row.step >= horizon:
            yield i, _finish(row, success=success, error=error)


def _finish(row: _Row, *, success: bool, error: str | None) -> EpisodeResult:
    episode, recorder = row.episode, row.recorder
    assert episode is not None and recorder is not None
    run = recorder.finish(
        row.obs, success=success, stopped_early=False, error=error,
        t_end=time.perf_counter(), loop_s=row.t_last - row.t_loop,
    )  # fmt: skip
    _end_watchers(row)
    return episode_result(
        run, index=episode.index, seed=episode.seed, success=success, label_source=LABEL_AUTO
    )


def _end_watchers(row: _Row) -> None:
    episode = row.episode
    row.episode = None
    try:
        for hook in row.hooks:
            hook.after_episode(row.env)
    finally:
        if episode is not None:
            episode.done()
