"""Rollouts: one episode (`run_episode`), a run's averaged statistics, operators, and the
action rate (`wilson_interval` and `two_proportion_p_value` are `dexdash.stats`')."""

from dexdash.rollout.averages import aggregate
from dexdash.rollout.hooks import BeforeStep, EpisodeHook
from dexdash.rollout.operator import (
    CONTINUE_PROMPT,
    READY_PROMPT,
    SUCCESS_PROMPT,
    Operator,
    OperatorAbort,
    OperatorError,
    ScriptedOperator,
    StdinOperator,
)
from dexdash.rollout.rate import RateResult, SlowPolicyWarning, measure_action_rate
from dexdash.rollout.runner import (
    EpisodeResult,
    EpisodeStats,
    FrameSink,
    Trajectory,
    run_episode,
)
from dexdash.stats.rates import wilson_interval
from dexdash.stats.significance import two_proportion_p_value

__all__ = [
    "CONTINUE_PROMPT",
    "READY_PROMPT",
    "SUCCESS_PROMPT",
    "BeforeStep",
    "EpisodeHook",
    "EpisodeResult",
    "EpisodeStats",
    "FrameSink",
    "Operator",
    "OperatorAbort",
    "OperatorError",
    "RateResult",
    "ScriptedOperator",
    "SlowPolicyWarning",
    "StdinOperator",
    "Trajectory",
    "aggregate",
    "measure_action_rate",
    "run_episode",
    "two_proportion_p_value",
    "wilson_interval",
]
