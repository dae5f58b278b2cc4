"""One evaluation episode: `run_episode(env, policy, *, horizon, seed) -> EpisodeResult`.

The semantics are robomimic's `run_trained_agent.py` rollout (FORMATS.md): seed and reset
the env, then act until the horizon, until the env says done, or until it reports success.
A rollout exception (a type in `env.rollout_exceptions`) ends the episode and is counted;
any other exception propagates. Real-robot episodes (`env.real`) go through an `Operator`:
it confirms the episode, may stop it early, and labels its success. `EpisodeHook`s are told
of the episode as it runs (a cancel check, the live viewer), and the runner times the
policy and the env itself: nothing wraps the env. The steps are the episode loop's
(`dexdash.rollout.episode`), with one row.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from dexdash.rollout.episode import BatchEpisode, Loop, run_rows
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.operator import Operator, OperatorAbort, SigintStop
from dexdash.rollout.results import (
    LABEL_AUTO,
    LABEL_NONE,
    LABEL_OPERATOR,
    EpisodeResult,
    EpisodeStats,
    FrameSink,
    Trajectory,
)

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy
    from dexdash.transforms import Transform

__all__ = [
    "LABEL_AUTO",
    "LABEL_NONE",
    "LABEL_OPERATOR",
    "EpisodeResult",
    "EpisodeStats",
    "FrameSink",
    "Trajectory",
    "run_episode",
]


def _check_args(
    horizon: int, seed: int, index: int, video_skip: int, rate_hz: float | None
) -> None:
    for name, value, low in (
        ("horizon", horizon, 1),
        ("seed", seed, 0),
        ("index", index, 0),
        ("video_skip", video_skip, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an int >= {low}; got {value!r}")
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be steps per second > 0, or None; got {rate_hz!r}")


def run_episode(
    env: Env,
    policy: Policy,
    *,
    horizon: int,
    seed: int,
    index: int = 0,
    operator: Operator | None = None,
    sinks: Sequence[FrameSink] = (),
    video_skip: int = 5,
    record_obs: bool = False,
    rate_hz: float | None = None,
    hooks: Sequence[EpisodeHook] = (),
    transforms: Sequence[Transform] = (),
) -> EpisodeResult:
    """Run episode `index` with `seed` for at most `horizon` steps.

    `policy` must already be bound to `env` (`dexdash.policy.bind_policy`); its episode is
    started here with `seeds=[seed]`. Sinks get `on_frame(env, step)` at step 0 and after
    every `video_skip` steps. `rate_hz` paces the loop to that many steps per second of
    wall time (a real robot's control rate); the achieved rate is measured either way.
    `hooks` are told of the reset, of every step before and after it, and of the end.

    Real-robot episodes (`env.real`) need `operator`: it confirms the episode first (a
    refusal raises `OperatorAbort`), `should_stop()` is polled before every step, and its
    label is the success. Ctrl-C during the episode stops it before the next step and the
    label is still asked; a second Ctrl-C ends the run (KeyboardInterrupt). An operator that
    gives no label (None: the run was cancelled while it asked) leaves the episode
    unlabelled (`label_source="unlabelled"`), its trajectory kept. `operator` is not used in
    simulated episodes, whose success the env judges.

    Args:
        env: The env to run in (`dexdash.env.make_env`, or `env_from_checkpoint`).
        policy: The policy, bound to `env`.
        horizon: The most steps the episode may take.
        seed: The seed of the env's reset and of the policy's noise.
        index: The episode's index (the operator's prompts name it).
        operator: Confirms, stops and labels a real-robot episode.
        sinks: Receive the env at frame times (a video writer, say).
        video_skip: Steps between two frames given to `sinks`.
        record_obs: Keep the observations in the trajectory.
        rate_hz: Pace the loop to this many steps per second; None: as fast as it goes.
        hooks: `EpisodeHook`s told of the reset, of each step and of the end.
        transforms: Observation / action transforms and env perturbations
            (`dexdash.transforms`), applied in this order.

    Returns:
        The episode's stats (`EpisodeStats`: success, return, steps, latency, the error of a
        failed step) and its trajectory. A rollout exception (a type in
        `env.rollout_exceptions`) ends the episode, counted, with its traceback in
        `stats.error`; any other exception propagates.

    Raises:
        ValueError: A bad argument (`horizon` < 1, ...) or a real-robot env without an
            `operator`.
        OperatorAbort: The operator declined to start the episode.

    Example:
        ```python
        from dexdash import env_from_checkpoint, policy_from_checkpoint, run_episode
        from dexdash.policy import bind_policy

        policy, info = policy_from_checkpoint("model.pth", device="cpu")
        env, _ = env_from_checkpoint(ckpt_path="model.pth")
        episode = run_episode(env, bind_policy(policy, env), horizon=200, seed=0)
        print(episode.stats.success, len(episode.trajectory))
        ```
    """
    _check_args(horizon, seed, index, video_skip, rate_hz)
    loop = Loop(
        horizon=horizon,
        video_skip=video_skip,
        record_obs=record_obs,
        period_s=None if rate_hz is None else 1.0 / rate_hz,
        transforms=tuple(transforms),
    )
    episode = BatchEpisode(index, seed, hooks=lambda env: hooks, sinks=lambda env: sinks)
    if not env.real:
        return _one(env, policy, episode, loop)
    if operator is None:
        raise ValueError(
            f"{env!r} is a real-robot env: its episodes need an operator to confirm "
            "each start, stop early and label its success (pass operator=StdinOperator(), "
            "a ScriptedOperator, or run it through the server)"
        )
    if not operator.confirm_ready(index):
        raise OperatorAbort(f"the operator declined to start episode {index}")
    with SigintStop() as ctrl_c:

        def should_stop() -> bool:
            return ctrl_c.pressed or bool(operator.should_stop())

        result = _one(env, policy, episode, dataclasses.replace(loop, should_stop=should_stop))
    label = operator.label_success(index)
    source = LABEL_NONE if label is None else LABEL_OPERATOR
    stats = dataclasses.replace(result.stats, success=bool(label), label_source=source)
    return dataclasses.replace(result, stats=stats)


def _one(env: Env, policy: Policy, episode: BatchEpisode, loop: Loop) -> EpisodeResult:
    (result,) = run_rows([env], policy, [episode], loop)
    return result
