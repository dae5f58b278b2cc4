"""Whether two success rates differ: two-sided p-values of the pooled z-test (rough),
Fisher's exact test (unpaired runs) and the exact McNemar test (runs on the same seeds,
episode by episode)."""

from __future__ import annotations

import math

from dexdash.stats.rates import check_counts

__all__ = [
    "ALPHA",
    "fisher_exact_p_value",
    "mcnemar_exact_p_value",
    "two_proportion_p_value",
]

# The error rate a test is judged at (a family of tests shares it: Bonferroni).
ALPHA = 0.05


def two_proportion_p_value(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of the pooled two-proportion z-test of k1/n1 against k2/n2.

    When the pooled rate is 0 or 1 (both runs all failures, or all successes) the rates are
    equal and the p-value is 1.0; so it is when either run has no episodes (no evidence).
    The normal approximation is rough below about 5 successes and 5 failures per run.
    """
    check_counts(k1, n1, "1")
    check_counts(k2, n2, "2")
    if n1 == 0 or n2 == 0:
        return 1.0
    pooled = (k1 + k2) / (n1 + n2)
    se = math.sqrt(pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2))
    if se == 0.0:
        return 1.0
    z = (k1 / n1 - k2 / n2) / se
    return float(min(1.0, math.erfc(abs(z) / math.sqrt(2.0))))


def mcnemar_exact_p_value(only_a: int, only_b: int) -> float:
    """Two-sided p-value of the exact McNemar test of paired episodes.

    `only_a` pairs succeeded in run A only, `only_b` in run B only (the discordant pairs;
    pairs that agree say nothing about which is better). Under equal rates each discordant
    pair is A's with probability 1/2: the p-value is twice the binomial tail of the rarer
    count, capped at 1 (1.0 with no discordant pair).
    """
    check_counts(only_a, only_a + only_b, "_a")
    check_counts(only_b, only_a + only_b, "_b")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return float(min(1.0, 2 * tail / 2**n))


def fisher_exact_p_value(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of Fisher's exact test of k1/n1 against k2/n2 (unpaired runs).

    Given the margins, the number of A's successes is hypergeometric under equal rates; the
    p-value sums the probabilities of every table no more likely than the observed one
    (with a 1e-7 relative tolerance for ties, as R and SciPy do). 1.0 when either run has
    no episodes.
    """
    check_counts(k1, n1, "1")
    check_counts(k2, n2, "2")
    if n1 == 0 or n2 == 0:
        return 1.0
    total, successes = n1 + n2, k1 + k2
    denominator = math.comb(total, n1)

    def weight(x: int) -> int:  # comb(successes, x) * comb(failures, n1 - x)
        return math.comb(successes, x) * math.comb(total - successes, n1 - x)

    observed = weight(k1)
    lo, hi = max(0, successes - n2), min(successes, n1)
    tail = sum(w for x in range(lo, hi + 1) if (w := weight(x)) <= observed * (1 + 1e-7))
    return float(min(1.0, tail / denominator))
