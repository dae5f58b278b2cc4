"""The episode loop: B >= 1 envs in lockstep, one policy call per control step for all.

`run_rows(envs, policy, episodes, loop)` is the one place that steps an env for an
episode; `run_episode` (one episode, a real robot's operator around it), `run_batch`,
`dexdash collect` and every executor of a plan (`dexdash.rollout.planned.run_plan`) run
through it. A single env is a batch of one.

Each control step asks the policy once, `policy.act_batch` over every row (a diffusion
policy denoises only the rows whose action queue is empty, in one forward), then steps each
row's env. A row's episode ends as `Loop.end` says (success or done by default; `dexdash
collect` holds a few steps after the first success), at the horizon, at a rollout exception
(a type in `env.rollout_exceptions`, or the policy's `PolicyError`), or when
`Loop.should_stop` says so (a real robot's operator, Ctrl-C). Its result is yielded the
moment it ends and the row takes the next episode from `episodes` (`policy.restart_row`);
a row with none left is fed its last observation and its actions are dropped.

A policy that acts from a queue of predicted actions (a `ChunkedPolicy`) starts a freed
row's next episode on the next step where the other rows run the network, so that every
row stays in one phase and each forward serves the whole batch; the row waits at most
`action_horizon - 1` steps; other policies start it at once.

The plan's transforms (`dexdash.transforms`) are applied here and only here: after each
reset, to the observation the policy is given and to the action the env is given.

With `Loop.timing` (`dexdash.rollout.timing`) the policy's thinking costs simulated time:
a row whose answer is on its way runs the rest of its chunk, then holds its last command;
each row asks on its own (`act_rows`). Latency 0 is a plain step, bit for bit.

With `threads` (`dexdash.rollout.stepping`), the rows' env steps of a control step run on
threads, then each row's step is recorded, hooked and rendered in row order on the calling
thread: the results are the same bit for bit, whatever the count.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import PolicyError, SpecError
from dexdash.policy.base import ChunkedPolicy, IndexedPolicy, RowRestartPolicy, RowSubsetPolicy
from dexdash.rollout.results import (
    LABEL_AUTO,
    EpisodeRecorder,
    EpisodeResult,
    FrameSink,
    episode_result,
    server_times,
)
from dexdash.rollout.stepping import Stepped, StepThreads, step_env
from dexdash.rollout.timing import RowClock, timed_actions

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy
    from dexdash.rollout.hooks import EpisodeHook
    from dexdash.rollout.timing import TimingModel
    from dexdash.transforms import Transform

__all__ = ["BatchEpisode", "EpisodeEnd", "Loop", "run_rows"]


@dataclass(frozen=True)
class EpisodeEnd:
    """When an episode ends besides the horizon: `hold_steps` steps after the first step
    the env reports success (0: at that step), and at `done` when `on_done`. The episode's
    success is whether the env reported it at any step."""

    hold_steps: int = 0
    on_done: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.hold_steps, bool) or not isinstance(self.hold_steps, int):
            raise ValueError(f"hold_steps must be an int >= 0; got {self.hold_steps!r}")
        if self.hold_steps < 0:
            raise ValueError(f"hold_steps must be an int >= 0; got {self.hold_steps!r}")


@dataclass(frozen=True, kw_only=True)
class Loop:
    """How the loop runs every episode: the horizon, frames and observations kept, the end
    rule, the plan's transforms, a stop polled before every step and the pacing of a real
    robot (`period_s` of wall time per step; the achieved rate is measured either way)."""

    horizon: int
    video_skip: int = 5
    record_obs: bool = False
    end: EpisodeEnd = field(default_factory=EpisodeEnd)
    transforms: tuple[Transform, ...] = ()
    should_stop: Callable[[], bool] | None = None
    period_s: float | None = None
    # What the policy's thinking costs in simulated time (None: the world waits for it).
    timing: TimingModel | None = None

    def __post_init__(self) -> None:
        for name, value in (("horizon", self.horizon), ("video_skip", self.video_skip)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an int >= 1; got {value!r}")


def _no_hooks(env: Env) -> Sequence[EpisodeHook]:
    return ()


def _no_sinks(env: Env) -> Sequence[FrameSink]:
    return ()


def _nothing() -> None:
    return None


@dataclass(frozen=True)
class BatchEpisode:
    """An episode to run: its index and seed, and what watches it (made for the row's env
    when the episode starts there)."""

    index: int
    seed: int
    hooks: Callable[[Env], Sequence[EpisodeHook]] = _no_hooks
    sinks: Callable[[Env], Sequence[FrameSink]] = _no_sinks
    # Told once the episode has ended, whatever the reason (its video file is closed here).
    done: Callable[[], None] = _nothing


@dataclass(eq=False)
class _Row:
    env: Env
    episode: BatchEpisode | None = None
    obs: Any = None
    recorder: EpisodeRecorder | None = None
    hooks: Sequence[EpisodeHook] = ()
    sinks: Sequence[FrameSink] = ()
    step: int = 0
    success_step: int | None = None
    t_loop: float = 0.0
    t_last: float = 0.0
    deadline: float = 0.0
    state: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # The plan's transforms draw from it; seeded by each episode's seed when it starts.
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    clock: RowClock | None = None  # its timeline under the plan's timing model
    transforms: tuple[Transform, ...] = ()  # the episode's own (`Transform.for_episode`)


def run_rows(
    envs: Sequence[Env],
    policy: Policy,
    episodes: Iterable[BatchEpisode],
    loop: Loop,
    *,
    threads: StepThreads | None = None,
) -> Iterator[EpisodeResult]:
    """Run `episodes` (read lazily) over the rows of `envs` in lockstep; yield each result as
    its episode ends. `policy` is bound to `envs`; with more than one row it must be a
    `RowRestartPolicy`. An exception that is not a rollout exception (a cancel) ends the
    whole batch: every running episode's `after_episode` hooks and `done` are told first."""
    queue = iter(episodes)
    first = [e for _, e in zip(envs, queue, strict=False)]
    if not first:
        return
    rows = [_Row(env) for env in envs[: len(first)]]
    if loop.timing is not None and len(rows) > 1 and not isinstance(policy, RowSubsetPolicy):
        raise SpecError(
            f"{type(policy).__name__} acts for every row at once (no act_rows); under a "
            "timing model each row asks on its own: run it with --batch_size 1"
        )
    if len(rows) == 1 and isinstance(policy, IndexedPolicy):
        policy.seek_episode(first[0].index)  # a replay plays demo `index` in episode `index`
    policy.start_episode(len(rows), seeds=[e.seed for e in first])
    act = policy.act_batch if len(rows) > 1 else _one_row(policy)
    try:
        for i, episode in enumerate(first):
            _start(rows[i], i, episode, policy, loop, restart=False)
        waiting: dict[int, BatchEpisode] = {}  # freed rows and the episode each starts next
        while True:
            if waiting and _in_phase(rows, policy, loop.timing):
                for i, episode in waiting.items():
                    _start(rows[i], i, episode, policy, loop, restart=True)
                waiting.clear()
            if not any(r.episode is not None for r in rows):  # asked once per step
                if not waiting:
                    break
                continue
            for i, result in _lockstep(rows, policy, act, loop, threads):
                yield result
                following = next(queue, None)
                if following is not None:
                    waiting[i] = following
    finally:
        for row in rows:
            if row.episode is not None:  # the batch was cut short
                _end_watchers(row)


def _one_row(policy: Policy) -> Callable[[Sequence[Any]], Any]:
    """`act_batch` of a batch of one through `policy(obs)` (which a policy of one env may
    be all it has; every dexdash policy's is its `act_batch([obs])[0]`)."""

    def act(obs_list: Sequence[Any]) -> Any:
        return np.asarray(policy(obs_list[0]))[None]

    return act


def _in_phase(rows: list[_Row], policy: Any, timing: TimingModel | None) -> bool:
    """Whether a freed row may start now: the policy runs its network on this step for the
    running rows anyway (or it has no action queue, or no row runs)."""
    running = [i for i, r in enumerate(rows) if r.episode is not None]
    if not running or not isinstance(policy, ChunkedPolicy):
        return True
    if timing is not None and timing.waits:  # the rows ask each in their own time anyway
        return True
    return any(policy.queued_actions(i) == 0 for i in running)


def _start(
    row: _Row, i: int, episode: BatchEpisode, policy: Any, loop: Loop, *, restart: bool
) -> None:
    """Reset row `i`'s env for `episode` and start it in the policy's row `i`."""
    env = row.env
    t_start = time.perf_counter()
    env.seed(episode.seed)
    row.obs = env.reset()
    row.recorder = EpisodeRecorder(env.get_state(), record_obs=loop.record_obs, t_start=t_start)
    if isinstance(policy, RowRestartPolicy):
        policy.restart_row(i, index=episode.index, seed=episode.seed)
    elif restart:  # one row: the next episode starts the policy again
        policy.start_episode(1, seeds=[episode.seed])
    server_times(policy, i)  # a server's times before this episode are not its
    if loop.transforms:
        row.rng = np.random.default_rng(episode.seed)
        row.transforms = tuple(t.for_episode() for t in loop.transforms)
        for transform in row.transforms:
            transform.reset(env, row.rng)
    if loop.timing is not None:
        rng = np.random.default_rng([episode.seed, 33])  # apart from the transforms' draws
        row.clock = RowClock(loop.timing, env.control_dt_s, rng, env.hold_action)
    row.episode, row.step, row.success_step = episode, 0, None
    row.hooks, row.sinks = tuple(episode.hooks(env)), tuple(episode.sinks(env))
    for hook in row.hooks:
        hook.after_reset(env)
        hook.after_observation(env, 0, row.obs)
    for sink in row.sinks:
        sink.on_frame(env, 0)
    row.t_loop = row.t_last = row.deadline = time.perf_counter()


def _policy_input(row: _Row, loop: Loop) -> Any:
    obs = row.obs
    for transform in row.transforms:
        obs = transform.observation(obs, row.rng)
    return obs


def _env_action(row: _Row, action: Any, loop: Loop) -> Any:
    for transform in row.transforms:
        action = transform.action(action, row.rng)
    return action


def _ask(
    rows: list[_Row],
    policy: Any,
    act: Callable[[Sequence[Any]], Any],
    loop: Loop,
    active: list[int],
    failed: dict[int, str] | None,
    callers: Sequence[int] | None,
) -> tuple[Any, dict[int, str] | None]:
    """The policy's actions, one per row (None: a call of every row, as a plain step makes;
    else only `callers` ask, every other row's action is left zero), and the rows that end
    for the policy's fault (added to `failed`)."""
    every = callers is None or (len(callers) == len(active) and len(rows) == len(active))
    asking = rows if every else [rows[i] for i in callers or ()]
    obs = [_policy_input(r, loop) for r in asking] if loop.transforms else [r.obs for r in asking]
    actions: Any = None
    try:
        if every:
            actions = act(obs)
        else:
            actions = np.zeros((len(rows), rows[active[0]].env.action_dimension))
            actions[list(callers or ())] = policy.act_rows(callers, obs)
    except PolicyError as exc:  # a policy server's fault: the rows it names end, the rest go on
        failed = failed or {}
        if exc.row_errors is not None:
            failed.update(
                {i: f"dexdash.errors.PolicyError: {m}\n" for i, m in exc.row_errors.items()}
            )
            if every or exc.actions is None:
                actions = exc.actions
            else:
                actions[list(callers or ())] = exc.actions
        else:
            failed.update(dict.fromkeys(active, traceback.format_exc()))
    except tuple(rows[active[0]].env.rollout_exceptions):
        failed = dict.fromkeys(active, traceback.format_exc())
    return actions, failed


def _lockstep(
    rows: list[_Row],
    policy: Any,
    act: Callable[[Sequence[Any]], Any],
    loop: Loop,
    threads: StepThreads | None,
) -> Iterator[tuple[int, EpisodeResult]]:
    """One control step of every running row; the rows whose episode ended, with results."""
    perf_counter = time.perf_counter
    active = [i for i, r in enumerate(rows) if r.episode is not None]
    if loop.should_stop is not None and loop.should_stop():
        for i in active:
            yield i, _finish(rows[i], error=None, stopped_early=True)
        return
    failed: dict[int, str] | None = None  # rows that end before their step
    for i in active:
        row = rows[i]
        try:
            for hook in row.hooks:
                hook.before_step(row.env, row.step)
            row.state = np.asarray(row.env.get_state()["states"], dtype=np.float64)
        except tuple(row.env.rollout_exceptions):
            failed = failed or {}
            failed[i] = traceback.format_exc()
    transforms = loop.transforms
    latency_s: float | None
    if loop.timing is None:
        t0 = perf_counter()
        actions, failed = _ask(rows, policy, act, loop, active, failed, None)
        latency_s = perf_counter() - t0
    else:
        clocks = [r.clock if r.episode is not None and i in active else None
                  for i, r in enumerate(rows)]  # fmt: skip
        executed, latency_s, failed = timed_actions(
            clocks, policy, lambda callers: _ask(rows, policy, act, loop, active, failed, callers)
        )
        actions = [executed.get(i) for i in range(len(rows))]
    if transforms and actions is not None:
        actions = [_env_action(rows[i], actions[i], loop) if rows[i].episode else a
                   for i, a in enumerate(actions)]  # fmt: skip
    stepped: dict[int, Stepped] | None = None  # else stepped one by one, just before recording
    if threads is not None:
        stepping = [i for i in active if failed is None or i not in failed]
        envs, row_actions = [rows[i].env for i in stepping], [actions[i] for i in stepping]
        stepped = dict(zip(stepping, threads.step(envs, row_actions), strict=True))
    for i in active:
        row = rows[i]
        if failed is not None and i in failed:
            yield i, _finish(row, error=failed[i])
            continue
        env, recorder = row.env, row.recorder
        assert recorder is not None
        result = stepped[i] if stepped is not None else step_env(env, actions[i])
        error = result.error
        ended = False
        try:
            if result.returned is not None:
                next_obs, reward, done, info = result.returned
                recorder.record(
                    row.state, actions[i], reward, row.obs, next_obs,
                    latency_s=latency_s if row.clock is None or row.clock.asked else None,
                    sim_s=result.sim_s, server_s=server_times(policy, i),
                )  # fmt: skip
                step = row.step
                row.step += 1
                for hook in row.hooks:
                    hook.after_step(env, step, float(reward), info)
                    hook.after_observation(env, row.step, next_obs)
                if row.sinks and row.step % loop.video_skip == 0:
                    for sink in row.sinks:
                        sink.on_frame(env, row.step)
                if loop.period_s is not None:
                    _pace(row, loop.period_s)
                row.t_last = perf_counter()
                if row.success_step is None and env.is_success()["task"]:
                    row.success_step = step
                end = loop.end
                ended = (end.on_done and bool(done)) or (
                    row.success_step is not None and step >= row.success_step + end.hold_steps
                )
                if not ended:
                    row.obs = next_obs
        except tuple(env.rollout_exceptions):
            error = traceback.format_exc()
        if error is not None or ended or row.step >= loop.horizon:
            yield i, _finish(row, error=error)


def _pace(row: _Row, period_s: float) -> None:
    """Sleep until the row's next step is due (`period_s` after the last one was)."""
    row.deadline += period_s
    delay_s = row.deadline - time.perf_counter()
    if delay_s > 0:
        time.sleep(delay_s)
    else:
        row.deadline = time.perf_counter()


def _finish(row: _Row, *, error: str | None, stopped_early: bool = False) -> EpisodeResult:
    episode, recorder = row.episode, row.recorder
    assert episode is not None and recorder is not None
    success = row.success_step is not None
    run = recorder.finish(
        row.obs, success=success, stopped_early=stopped_early, error=error,
        t_end=time.perf_counter(), loop_s=row.t_last - row.t_loop,
    )  # fmt: skip
    _end_watchers(row)
    return episode_result(
        run, index=episode.index, seed=episode.seed, success=success, label_source=LABEL_AUTO,
        timing=None if row.clock is None else row.clock.stats(),
    )  # fmt: skip


def _end_watchers(row: _Row) -> None:
    episode = row.episode
    row.episode = None
    try:
        for hook in row.hooks:
            hook.after_episode(row.env)
    finally:
        if episode is not None:
            episode.done()
