"""One control step of a batch's rows: the row's state (`Row`), starting an episode in it,
asking the policy, stepping, recording and checking each row, and ending its episode.

`dexdash.rollout.episode` (the episode loop) drives these for a group of rows: `begin_step`
(the hooks' `before_step`, the state recorded), `asker` (the policy's call, made there or
on the policy's lane: `dexdash.rollout.lanes`), `apply_step` (the env steps, each row's
record, hooks, frames, pacing and end rule).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import PolicyError
from dexdash.policy.base import RowRestartPolicy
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
    from dexdash.rollout.episode import BatchEpisode, Loop
    from dexdash.rollout.hooks import EpisodeHook
    from dexdash.transforms import Transform

__all__ = [
    "Asked",
    "Begun",
    "Row",
    "apply_step",
    "asker",
    "begin_step",
    "end_watchers",
    "finish_row",
    "start_row",
]

Asked = tuple[Any, "dict[int, str] | None", "float | None"]  # actions, failed rows, latency


@dataclass(eq=False)
class Row:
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


def start_row(
    row: Row, i: int, episode: BatchEpisode, policy: Any, loop: Loop, *, restart: bool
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


def _policy_input(row: Row, loop: Loop) -> Any:
    obs = row.obs
    for transform in row.transforms:
        obs = transform.observation(obs, row.rng)
    return obs


def _env_action(row: Row, action: Any, loop: Loop) -> Any:
    for transform in row.transforms:
        action = transform.action(action, row.rng)
    return action


def ask_policy(
    rows: list[Row],
    members: range,
    policy: Any,
    act: Callable[[Sequence[Any]], Any],
    loop: Loop,
    active: list[int],
    failed: dict[int, str] | None,
    callers: Sequence[int] | None,
) -> tuple[Any, dict[int, str] | None]:
    """The policy's actions, one per row of `members` (None: a call of every row, as a plain
    step makes; else only `callers` ask, every other row's action is left zero), and the
    rows that end for the policy's fault (added to `failed`)."""
    every = callers is None or (len(callers) == len(active) and len(members) == len(active))
    asking = [rows[i] for i in members] if every else [rows[i] for i in callers or ()]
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


@dataclass(frozen=True)
class Begun:
    """A control step of a group's running rows, before the policy is asked: those rows, and
    those that already ended (a rollout exception in a hook or `get_state`)."""

    active: list[int]
    failed: dict[int, str] | None


def begin_step(rows: list[Row], members: range, loop: Loop) -> Begun | None:
    """Start a control step of the running rows of `members` (None: the loop's stop says
    stop)."""
    active = [i for i in members if rows[i].episode is not None]
    if loop.should_stop is not None and loop.should_stop():
        return None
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
    return Begun(active, failed)


def asker(
    rows: list[Row],
    members: range,
    act: Callable[[Sequence[Any]], Any] | None,
    policy: Any,
    loop: Loop,
    begun: Begun,
) -> Callable[[], Asked]:
    """The policy's call of a begun step, to make here or on the policy's lane: the actions
    by row of the group (indexed from its first member), the failed rows and the call's
    time (None: no row asked)."""
    active = begun.active
    call = act or (lambda obs: policy.act_rows(members, obs))

    def ask() -> Asked:
        if loop.timing is None:
            t0 = time.perf_counter()
            actions, failed = ask_policy(
                rows, members, policy, call, loop, active, begun.failed, None
            )
            return actions, failed, time.perf_counter() - t0
        clocks = [r.clock if r.episode is not None and i in active else None
                  for i, r in enumerate(rows)]  # fmt: skip
        executed, latency_s, failed = timed_actions(
            clocks,
            policy,
            lambda callers: ask_policy(
                rows, members, policy, call, loop, active, begun.failed, callers
            ),
        )
        return [executed.get(i) for i in range(len(rows))], failed, latency_s

    return ask


def apply_step(
    rows: list[Row],
    members: range,
    policy: Any,
    loop: Loop,
    threads: StepThreads | None,
    begun: Begun,
    asked: Asked,
) -> Iterator[tuple[int, EpisodeResult]]:
    """The rest of a begun control step, the policy's answer in hand: step, record and
    check every running row of `members`; the rows whose episode ended, with results."""
    perf_counter = time.perf_counter
    actions, failed, latency_s = asked
    active, base = begun.active, members.start
    if loop.transforms and actions is not None:
        actions = [_env_action(rows[base + k], a, loop) if rows[base + k].episode else a
                   for k, a in enumerate(actions)]  # fmt: skip
    stepped: dict[int, Stepped] | None = None  # else stepped one by one, just before recording
    if threads is not None:
        stepping = [i for i in active if failed is None or i not in failed]
        envs = [rows[i].env for i in stepping]
        stepped = dict(zip(stepping, threads.step(envs, [actions[i - base] for i in stepping]),
                           strict=True))  # fmt: skip
    for i in active:
        row = rows[i]
        if failed is not None and i in failed:
            yield i, finish_row(row, error=failed[i])
            continue
        env, recorder = row.env, row.recorder
        assert recorder is not None
        action = actions[i - base]
        result = stepped[i] if stepped is not None else step_env(env, action)
        error = result.error
        ended = False
        try:
            if result.returned is not None:
                next_obs, reward, done, info = result.returned
                recorder.record(
                    row.state, action, reward, row.obs, next_obs,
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
            yield i, finish_row(row, error=error)


def _pace(row: Row, period_s: float) -> None:
    """Sleep until the row's next step is due (`period_s` after the last one was)."""
    row.deadline += period_s
    delay_s = row.deadline - time.perf_counter()
    if delay_s > 0:
        time.sleep(delay_s)
    else:
        row.deadline = time.perf_counter()


def finish_row(row: Row, *, error: str | None, stopped_early: bool = False) -> EpisodeResult:
    episode, recorder = row.episode, row.recorder
    assert episode is not None and recorder is not None
    success = row.success_step is not None
    run = recorder.finish(
        row.obs, success=success, stopped_early=stopped_early, error=error,
        t_end=time.perf_counter(), loop_s=row.t_last - row.t_loop,
    )  # fmt: skip
    end_watchers(row)
    return episode_result(
        run, index=episode.index, seed=episode.seed, success=success, label_source=LABEL_AUTO,
        timing=None if row.clock is None else row.clock.stats(),
    )  # fmt: skip


def end_watchers(row: Row) -> None:
    episode = row.episode
    row.episode = None
    try:
        for hook in row.hooks:
            hook.after_episode(row.env)
    finally:
        if episode is not None:
            episode.done()
