"""The early-stopping rule: its error rate under continuous monitoring, by simulation, and
its parts (the interval, the index-order streams, the rule's parsing)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dexdash.errors import SpecError
from dexdash.stats.early_stop import (
    EarlyStop,
    confidence_interval,
    decide,
    log_mixture_ratio,
    verdict_prefix,
)
from dexdash.stats.pairing import paired_stream
from dexdash.stats.rates import wilson_interval

STREAMS = 2000
MAX_N = 200


def _monte_carlo_bound(level: float, streams: int = STREAMS) -> float:
    """The level plus three standard errors of a rate estimated from `streams` runs."""
    return level + 3.0 * math.sqrt(level * (1.0 - level) / streams)


def _streams(p: float, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((STREAMS, MAX_N)) < p


@pytest.mark.parametrize("target", [0.5, 0.8, 0.95])
def test_at_the_boundary_every_decision_is_false_and_they_stay_within_the_level(target: float):
    rule = EarlyStop(target=target, level=0.05)
    decisions = [decide(rule, stream).decided for stream in _streams(target, seed=1)]
    false_rate = sum(d is not None for d in decisions) / STREAMS
    assert false_rate <= _monte_carlo_bound(rule.level), false_rate


def test_below_the_target_the_rule_rarely_says_above():
    rule = EarlyStop(target=0.8, level=0.1)
    decisions = [decide(rule, s).decided for s in _streams(0.78, seed=2)]
    assert sum(d == "above" for d in decisions) / STREAMS <= _monte_carlo_bound(rule.level)


def test_peeking_at_a_fixed_n_interval_breaks_its_level_where_the_rule_keeps_it():
    """The check above can fail: the naive rule (stop once the Wilson 95% interval excludes
    the target, looked at after every episode) errs far more often than 5% on the same
    streams."""
    target = 0.5
    streams = _streams(target, seed=3)
    naive_errors = 0
    for stream in streams:
        k = np.cumsum(stream)
        for n in range(1, MAX_N + 1):
            lo, hi = wilson_interval(int(k[n - 1]), n)
            if lo > target or hi < target:
                naive_errors += 1
                break
    assert naive_errors / STREAMS > 2 * _monte_carlo_bound(0.05)
    rule_errors = sum(decide(EarlyStop(target=target), s).decided is not None for s in streams)
    assert rule_errors / STREAMS <= _monte_carlo_bound(0.05)


def test_a_clear_difference_is_decided_early_and_in_the_right_direction():
    rule = EarlyStop(target=0.5)
    for p, expected in ((0.95, "above"), (0.05, "below")):
        runs = [decide(rule, s) for s in _streams(p, seed=4)[:200]]
        assert all(r.decided == expected for r in runs)
        assert np.median([r.decided_at for r in runs]) < 30


def test_versus_streams_of_fair_discordant_pairs_keep_the_level():
    """Two equally good policies: each discordant pair is a fair coin."""
    rule = EarlyStop(versus="other", level=0.05)
    decided = [decide(rule, s[:60]).decided for s in _streams(0.5, seed=5)]
    assert sum(d is not None for d in decided) / STREAMS <= _monte_carlo_bound(rule.level)
    better = [decide(rule, s[:60]).decided for s in _streams(0.9, seed=6)[:100]]
    assert better.count("better") >= 95


def test_the_interval_holds_exactly_the_rates_the_ratio_does_not_rule_out():
    bound = math.log(1 / 0.05)
    for k, n in ((0, 5), (3, 10), (10, 10), (37, 50), (120, 200)):
        lo, hi = confidence_interval(k, n, level=0.05)
        assert lo <= k / n <= hi
        for p in np.linspace(0.001, 0.999, 199):
            inside = log_mixture_ratio(k, n, float(p)) < bound
            if lo + 1e-9 < p < hi - 1e-9:
                assert inside, (k, n, p)
            elif p < lo - 1e-9 or p > hi + 1e-9:
                assert not inside, (k, n, p)
    assert confidence_interval(0, 0) == (0.0, 1.0)
    # Wider than the fixed-n interval: the price of looking after every episode.
    lo, hi = confidence_interval(30, 50)
    w_lo, w_hi = wilson_interval(30, 50)
    assert lo < w_lo and hi > w_hi


def test_the_run_interval_narrows_and_the_first_decision_stands():
    rule = EarlyStop(target=0.5)
    outcomes = [True] * 12 + [True, False, True] * 10
    d = decide(rule, outcomes)
    assert d.decided == "above"
    assert d.decided_at == 8  # 8 successes in a row: M_8(1/2) = 2^8 / 9 >= 20
    assert log_mixture_ratio(7, 7, 0.5) < math.log(20) <= log_mixture_ratio(8, 8, 0.5)
    widths = [hi - lo for _, lo, hi in d.history]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(widths))
    assert [n for n, _, _ in d.history] == list(range(1, 43))
    assert d.n == 42 and d.successes == 32
    assert d.as_json()["decided"] == "above" and d.as_json()["rule"] == "target"
    # Data that contradict the early ones (probability <= level) leave no common rate:
    # the intervals are intersected afresh from the newest, and the decision made stands.
    swing = decide(rule, [True] * 12 + [False] * 40)
    lo, hi = confidence_interval(12, 52)
    assert swing.decided == "above" and lo <= swing.interval[0] < swing.interval[1] <= hi


def test_outcomes_are_taken_in_index_order_up_to_the_first_pending_episode():
    verdicts = {0: True, 1: None, 2: False, 3: True, 5: True}
    assert verdict_prefix(verdicts, pending=[4, 6]) == [True, False, True]
    assert verdict_prefix(verdicts, pending=[]) == [True, False, True, True]
    assert verdict_prefix(verdicts, pending=[0]) == []
    mine = {0: (10, True), 1: (11, True), 2: (12, False), 3: (13, True), 4: (99, True)}
    theirs = {0: (10, False), 1: (11, True), 2: (12, True), 3: (13, None), 4: (14, False)}
    assert paired_stream(mine, theirs, pending=[]) == [True, False]  # 4: other seeds
    assert paired_stream(mine, theirs, pending=[2]) == [True]


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ({"target": 0.8}, EarlyStop(target=0.8)),
        ('{"target": 0.7, "level": 0.1}', EarlyStop(target=0.7, level=0.1)),
        ("0.9", EarlyStop(target=0.9)),
        ({"versus": " abc "}, EarlyStop(versus="abc")),
    ],
)
def test_rules_parse_from_json_and_a_bare_rate(value: object, expected: EarlyStop):
    assert EarlyStop.parse(value) == expected


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({"target": 1.0}, "strictly between 0 and 1"),
        ({"target": 0.5, "versus": "j"}, "exactly one of target and versus"),
        ({}, "exactly one of target and versus"),
        ({"target": 0.5, "level": 0.7}, "level must be a number in (0, 0.5]"),
        ({"target": 0.5, "alpha": 0.1}, "unknown key(s) 'alpha'"),
        ({"versus": 3}, "versus must be a job id"),
        ("high", 'takes {"target": RATE}'),
        ([0.5], 'takes {"target": RATE}'),
    ],
)
def test_bad_rules_say_what_is_allowed(value: object, message: str):
    with pytest.raises(SpecError) as info:
        EarlyStop.parse(value)
    assert message in str(info.value)
