"""Rollouts: one episode (`run_episode`), its statistics, operators, and the action rate."""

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
from dexdash.rollout.stats import aggregate, two_proportion_p_value, wilson_interval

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
