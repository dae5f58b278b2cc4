"""The episode loop: B >= 1 envs in lockstep, one policy call per control step for all.

`run_rows(envs, policy, episodes, loop)` is the one place that steps an env for an
episode (each control step of its rows is `dexdash.rollout.control_step`'s); `run_episode`
(one episode, a real robot's operator around it), `run_batch`, `dexdash collect` and every
executor of a plan (`dexdash.rollout.planned.run_plan`) run through it. A single env is a
batch of one.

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

The plan's transforms (`dexdash.transforms`) are applied in that step and only there: after
each reset, to the observation the policy is given and to the action the env is given.

With `Loop.timing` (`dexdash.rollout.timing`) the policy's thinking costs simulated time:
a row whose answer is on its way runs the rest of its chunk, then holds its last command;
each row asks on its own (`act_rows`). Latency 0 is a plain step, bit for bit.

With `threads` (`dexdash.rollout.stepping`), the rows' env steps of a control step run on
threads, then each row's step is recorded, hooked and rendered in row order on the calling
thread: the results are the same bit for bit, whatever the count. With `lanes` 2
(`dexdash.rollout.lanes`) two groups of rows run as two batches, one group's forward beside
the other's steps, with the same episodes bit for bit.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import SpecError
from dexdash.policy.base import ChunkedPolicy, IndexedPolicy, RowSubsetPolicy
from dexdash.rollout.control_step import (
    Asked,
    Row,
    apply_step,
    asker,
    begin_step,
    end_watchers,
    finish_row,
    start_row,
)
from dexdash.rollout.results import EpisodeResult, FrameSink

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy
    from dexdash.rollout.hooks import EpisodeHook
    from dexdash.rollout.stepping import StepThreads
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


def run_rows(
    envs: Sequence[Env],
    policy: Policy,
    episodes: Iterable[BatchEpisode],
    loop: Loop,
    *,
    threads: StepThreads | None = None,
    lanes: int = 1,
) -> Iterator[EpisodeResult]:
    """Run `episodes` (read lazily) over the rows of `envs` in lockstep; yield each result as
    its episode ends. `policy` is bound to `envs`; with more than one row it must be a
    `RowRestartPolicy`. An exception that is not a rollout exception (a cancel) ends the
    whole batch: every running episode's `after_episode` hooks and `done` are told first.

    With `lanes` 2 (`dexdash.rollout.lanes`) the envs are two groups of half of them, each
    a lockstep batch of its own, and one group's policy forward runs beside the other's
    env steps; with fewer episodes than envs, one group runs them, as without lanes."""
    queue = iter(episodes)
    first = [e for _, e in zip(envs, queue, strict=False)]
    if not first:
        return
    per_lane = len(envs) // lanes
    if lanes > 1 and len(first) < len(envs):  # the lockstep batch of one lane, as lanes=1
        queue, first, lanes = itertools.chain(first[per_lane:], queue), first[:per_lane], 1
    rows = [Row(env) for env in envs[: len(first)]]
    if loop.timing is not None and len(rows) > 1 and not isinstance(policy, RowSubsetPolicy):
        raise SpecError(
            f"{type(policy).__name__} acts for every row at once (no act_rows); under a "
            "timing model each row asks on its own: run it with --batch_size 1"
        )
    if len(rows) == 1 and isinstance(policy, IndexedPolicy):
        policy.seek_episode(first[0].index)  # a replay plays demo `index` in episode `index`
    policy.start_episode(len(rows), seeds=[e.seed for e in first])
    try:
        for i, episode in enumerate(first):
            start_row(rows[i], i, episode, policy, loop, restart=False)
        if lanes == 1:
            act = policy.act_batch if len(rows) > 1 else _one_row(policy)
            group = Group(range(len(rows)), act)
            while (yield from _advance(rows, group, policy, loop, threads, queue)) is not None:
                pass
        else:
            from dexdash.rollout.lanes import run_lanes

            groups = [Group(range(k * per_lane, (k + 1) * per_lane), None) for k in range(lanes)]
            yield from run_lanes(rows, groups, policy, loop, threads, queue)
    finally:
        for row in rows:
            if row.episode is not None:  # the batch was cut short
                end_watchers(row)


@dataclass(eq=False)
class Group:
    """Rows `members` of a batch that step in lockstep: `act` asks the policy for all of them
    (None: `policy.act_rows(members, ...)`), and the freed rows and the episode each starts
    next; `pending` is the step whose policy call is on its way (`dexdash.rollout.lanes`)."""

    members: range
    act: Callable[[Sequence[Any]], Any] | None
    waiting: dict[int, BatchEpisode] = field(default_factory=dict)
    pending: Any = None


def _advance(
    rows: list[Row],
    group: Group,
    policy: Any,
    loop: Loop,
    threads: StepThreads | None,
    queue: Iterator[BatchEpisode],
    submit: Callable[[Callable[[], Asked]], Any] | None = None,
) -> Generator[EpisodeResult, None, bool | None]:
    """Step `group` until it ends (returns None) or, with `submit`, until a step whose
    policy call runs the network: that call goes to `submit` (which returns a future) and
    this returns True; the next call waits for it and goes on from that step."""
    if group.pending is not None:
        begun, future = group.pending
        group.pending = None
        done = apply_step(rows, group.members, policy, loop, threads, begun, future.result())
        yield from _refill(group, queue, done)
    while True:
        if group.waiting and _in_phase(rows, group.members, policy, loop.timing):
            for i, episode in group.waiting.items():
                start_row(rows[i], i, episode, policy, loop, restart=True)
            group.waiting.clear()
        if not any(rows[i].episode is not None for i in group.members):  # asked once per step
            if not group.waiting:
                return None
            continue
        begun = begin_step(rows, group.members, loop)
        if begun is None:  # stopped: every running row ends
            stopped = [i for i in group.members if rows[i].episode is not None]
            ends = ((i, finish_row(rows[i], error=None, stopped_early=True)) for i in stopped)
            yield from _refill(group, queue, ends)
            continue
        ask = asker(rows, group.members, group.act, policy, loop, begun)
        if submit is not None and _runs_network(policy, group.members):
            group.pending = (begun, submit(ask))
            return True
        done = apply_step(rows, group.members, policy, loop, threads, begun, ask())
        yield from _refill(group, queue, done)


def _refill(
    group: Group, queue: Iterator[BatchEpisode], ended: Iterator[tuple[int, EpisodeResult]]
) -> Iterator[EpisodeResult]:
    for i, result in ended:
        yield result
        following = next(queue, None)
        if following is not None:
            group.waiting[i] = following


def _runs_network(policy: Any, members: range) -> bool:
    """Whether asking the policy for `members` now runs its network (a chunked policy's
    queues are not all empty: it does when one is)."""
    if not isinstance(policy, ChunkedPolicy):
        return True
    return any(policy.queued_actions(i) == 0 for i in members)


def _one_row(policy: Policy) -> Callable[[Sequence[Any]], Any]:
    """`act_batch` of a batch of one through `policy(obs)` (which a policy of one env may
    be all it has; every dexdash policy's is its `act_batch([obs])[0]`)."""

    def act(obs_list: Sequence[Any]) -> Any:
        return np.asarray(policy(obs_list[0]))[None]

    return act


def _in_phase(rows: list[Row], members: range, policy: Any, timing: TimingModel | None) -> bool:
    """Whether a freed row may start now: the policy runs its network on this step for the
    running rows anyway (or it has no action queue, or no row runs)."""
    running = [i for i in members if rows[i].episode is not None]
    if not running or not isinstance(policy, ChunkedPolicy):
        return True
    if timing is not None and timing.waits:  # the rows ask each in their own time anyway
        return True
    return any(policy.queued_actions(i) == 0 for i in running)
