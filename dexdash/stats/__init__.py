"""The statistics of runs: success rates and their intervals (`rates`), tests of whether
two rates differ (`significance`), which episodes of two runs pair (`pairing`), several
runs compared (`compare`), agents ranked (`ranking`, `leaderboard`, `sweep`), early
stopping with an always-valid error rate (`early_stop`), and why episodes failed (`tags`).

Pure functions on counts and verdicts: nothing here reads the store, runs an episode or
knows HTTP."""

from dexdash.stats.compare import Comparison, PairTest, compare_jobs
from dexdash.stats.early_stop import DEFAULT_LEVEL, Decision, EarlyStop, RunMonitor, decide
from dexdash.stats.leaderboard import Entry, Leaderboard, PairCount, leaderboard
from dexdash.stats.pairing import Run, discordant_pairs, paired_stream, runs_pair
from dexdash.stats.ranking import Strength, bradley_terry
from dexdash.stats.rates import Rate, wilson_interval
from dexdash.stats.significance import (
    ALPHA,
    fisher_exact_p_value,
    mcnemar_exact_p_value,
    two_proportion_p_value,
)
from dexdash.stats.sweep import Standing, Verdict, judge
from dexdash.stats.tags import TagBreakdown, tag_breakdown

__all__ = [
    "ALPHA",
    "DEFAULT_LEVEL",
    "Comparison",
    "Decision",
    "EarlyStop",
    "Entry",
    "Leaderboard",
    "PairCount",
    "PairTest",
    "Rate",
    "Run",
    "RunMonitor",
    "Standing",
    "Strength",
    "TagBreakdown",
    "Verdict",
    "bradley_terry",
    "compare_jobs",
    "decide",
    "discordant_pairs",
    "fisher_exact_p_value",
    "judge",
    "leaderboard",
    "mcnemar_exact_p_value",
    "paired_stream",
    "runs_pair",
    "tag_breakdown",
    "two_proportion_p_value",
    "wilson_interval",
]
