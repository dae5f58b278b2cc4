"""p-values of the pooled z-test, Fisher's exact test and the exact McNemar test."""

from __future__ import annotations

import math

import pytest

from dexdash.stats import fisher_exact_p_value, mcnemar_exact_p_value, two_proportion_p_value


def test_two_proportion_p_value_against_a_hand_computation():
    # 15/20 vs 5/20: pooled p = 0.5, se = sqrt(0.25 * (1/20 + 1/20)) = sqrt(0.025),
    # z = 0.5 / sqrt(0.025) = sqrt(10), two-sided p = erfc(sqrt(10) / sqrt(2)) = erfc(sqrt(5)).
    assert two_proportion_p_value(15, 20, 5, 20) == pytest.approx(0.0015654022580025, rel=1e-12)
    assert two_proportion_p_value(15, 20, 5, 20) == pytest.approx(math.erfc(math.sqrt(5)))
    # 8/10 vs 3/10: pooled 0.55, se = sqrt(0.55 * 0.45 * 0.2), z = 0.5 / se = 2.2473.
    assert two_proportion_p_value(8, 10, 3, 10) == pytest.approx(0.024619, abs=1e-6)
    assert two_proportion_p_value(3, 10, 8, 10) == two_proportion_p_value(8, 10, 3, 10)
    assert two_proportion_p_value(4, 10, 4, 10) == 1.0


def test_two_proportion_p_value_at_zero_and_n():
    assert two_proportion_p_value(0, 10, 0, 12) == 1.0
    assert two_proportion_p_value(10, 10, 12, 12) == 1.0
    assert two_proportion_p_value(0, 0, 3, 10) == 1.0
    assert two_proportion_p_value(0, 20, 20, 20) < 1e-8
    with pytest.raises(ValueError, match="exceeds"):
        two_proportion_p_value(5, 4, 1, 2)


# Two-sided p-values of SciPy 1.17.1 (`scipy.stats.fisher_exact`, `binomtest(k, n, 0.5)`),
# computed once for these tables: an independent implementation to agree with.
FISHER_SCIPY = [
    ((3, 10, 8, 10), 0.06977851869492736),
    ((0, 5, 5, 5), 0.007936507936507938),
    ((7, 20, 12, 25), 0.5445633064415389),
    ((10, 10, 0, 10), 1.082508822446903e-05),
    ((2, 3, 1, 4), 0.48571428571428565),
    ((5, 50, 9, 50), 0.388062471578362),
]
MCNEMAR_SCIPY = [((0, 5), 0.0625), ((1, 6), 0.125), ((3, 3), 1.0), ((2, 9), 0.0654296875),
                 ((10, 25), 0.016673847800120715)]  # fmt: skip


@pytest.mark.parametrize(("counts", "expected"), FISHER_SCIPY)
def test_fishers_exact_test_agrees_with_scipy(counts, expected):
    assert fisher_exact_p_value(*counts) == pytest.approx(expected, rel=1e-12)
    k1, n1, k2, n2 = counts  # symmetric in the two runs
    assert fisher_exact_p_value(k2, n2, k1, n1) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(("counts", "expected"), MCNEMAR_SCIPY)
def test_the_exact_mcnemar_test_agrees_with_scipy(counts, expected):
    assert mcnemar_exact_p_value(*counts) == pytest.approx(expected, rel=1e-12)
    assert mcnemar_exact_p_value(*reversed(counts)) == pytest.approx(expected, rel=1e-12)


def test_exact_tests_without_evidence_are_one_and_bad_counts_are_refused():
    assert mcnemar_exact_p_value(0, 0) == 1.0
    assert fisher_exact_p_value(0, 0, 3, 5) == 1.0
    with pytest.raises(ValueError, match="exceeds"):
        fisher_exact_p_value(6, 5, 1, 5)
    with pytest.raises(ValueError, match="int >= 0"):
        mcnemar_exact_p_value(-1, 2)
