"""Averaged rollout statistics (robomimic's keys and more), confidence intervals, p-values:
the pooled z-test (rough), Fisher's exact test (unpaired runs) and the exact McNemar test
(runs on the same seeds, episode by episode)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Any

import numpy as np

from dexdash.rollout.runner import EpisodeStats

ROBOMIMIC_KEYS = ("Return", "Horizon", "Success_Rate", "Exception_Rate", "time")


def _check_counts(successes: int, n: int, what: str = "") -> None:
    for name, value in ((f"successes{what}", successes), (f"n{what}", n)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"{name} must be an int >= 0; got {value!r}")
    if successes > n:
        raise ValueError(f"successes{what}={successes} exceeds n{what}={n}")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate; (0.0, 1.0) when `n == 0`."""
    _check_counts(successes, n)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1); got {confidence!r}")
    if n == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / n
    z2_n = z * z / n
    center = (p + z2_n / 2.0) / (1.0 + z2_n)
    half = z * math.sqrt(p * (1.0 - p) / n + z2_n / (4.0 * n)) / (1.0 + z2_n)
    lo = 0.0 if successes == 0 else max(0.0, center - half)
    hi = 1.0 if successes == n else min(1.0, center + half)
    return float(lo), float(hi)


def two_proportion_p_value(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of the pooled two-proportion z-test of k1/n1 against k2/n2.

    When the pooled rate is 0 or 1 (both runs all failures, or all successes) the rates are
    equal and the p-value is 1.0; so it is when either run has no episodes (no evidence).
    The normal approximation is rough below about 5 successes and 5 failures per run.
    """
    _check_counts(k1, n1, "1")
    _check_counts(k2, n2, "2")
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
    _check_counts(only_a, only_a + only_b, "_a")
    _check_counts(only_b, only_a + only_b, "_b")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return float(min(1.0, 2 * tail / 2**n))


def discordant_pairs(
    a: Mapping[int, tuple[int, bool]], b: Mapping[int, tuple[int, bool]]
) -> tuple[int, int, int]:
    """Two runs' episodes paired by index: `a` and `b` map an episode index to its (seed,
    success); the pairs are the indices both ran with the same seed. Returns (pairs,
    successes of `a` only, successes of `b` only): what `mcnemar_exact_p_value` weighs."""
    common = [i for i in a if i in b and a[i][0] == b[i][0]]
    only_a = sum(1 for i in common if a[i][1] and not b[i][1])
    only_b = sum(1 for i in common if b[i][1] and not a[i][1])
    return len(common), only_a, only_b


def fisher_exact_p_value(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p-value of Fisher's exact test of k1/n1 against k2/n2 (unpaired runs).

    Given the margins, the number of A's successes is hypergeometric under equal rates; the
    p-value sums the probabilities of every table no more likely than the observed one
    (with a 1e-7 relative tolerance for ties, as R and SciPy do). 1.0 when either run has
    no episodes.
    """
    _check_counts(k1, n1, "1")
    _check_counts(k2, n2, "2")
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


def aggregate(stats: Sequence[EpisodeStats]) -> dict[str, Any]:
    """robomimic's averaged rollout stats over `stats`, plus dexdash's figures.

    robomimic's keys: `Return`, `Horizon`, `Success_Rate`, `Exception_Rate`, `time`
    (averaged over episodes), `Num_Success`, `Time_Episode` (total minutes), `Num_Episode`.
    Added: `Success_Rate_CI95` ([lo, hi], Wilson), `Policy_Latency_Mean_s` and
    `Policy_Latency_P95_s` over every policy call of every episode (from the episodes'
    `policy_latencies_s`; 0.0 when there are none), `Policy_Server_Time_Mean_s` and
    `Policy_Server_Time_P95_s` (a policy server's own time per reply, when it reports one;
    absent otherwise), `Control_Rate_Hz` (all steps over all loop time), and `episodes`, the
    per-episode rows in index order. Plain JSON values only.
    """
    episodes = sorted(stats, key=lambda s: s.index)
    if not episodes:
        raise ValueError("aggregate needs at least one episode's stats; got none")
    indices = [s.index for s in episodes]
    duplicates = sorted({i for i in indices if indices.count(i) > 1})
    if duplicates:
        raise ValueError(f"episode indices appear more than once: {duplicates}")

    n = len(episodes)
    per_episode = [s.robomimic() for s in episodes]
    out: dict[str, Any] = {
        key: float(np.mean([row[key] for row in per_episode])) for key in ROBOMIMIC_KEYS
    }
    n_success = sum(bool(s.success) for s in episodes)
    out["Num_Success"] = int(n_success)
    out["Time_Episode"] = float(sum(s.time_s for s in episodes) / 60.0)
    out["Num_Episode"] = n
    out["Success_Rate_CI95"] = list(wilson_interval(n_success, n))

    latencies = np.concatenate(
        [np.asarray(s.policy_latencies_s, dtype=np.float64) for s in episodes]
    )
    out["Policy_Latency_Mean_s"] = float(latencies.mean()) if latencies.size else 0.0
    out["Policy_Latency_P95_s"] = float(np.percentile(latencies, 95)) if latencies.size else 0.0
    server = np.asarray([t for s in episodes for t in s.policy_server_s], dtype=np.float64)
    if server.size:
        out["Policy_Server_Time_Mean_s"] = float(server.mean())
        out["Policy_Server_Time_P95_s"] = float(np.percentile(server, 95))

    timed = [s for s in episodes if s.horizon > 0 and s.control_rate_hz > 0]
    loop_s = sum(s.horizon / s.control_rate_hz for s in timed)
    out["Control_Rate_Hz"] = float(sum(s.horizon for s in timed) / loop_s) if loop_s else 0.0
    out["episodes"] = [s.row() for s in episodes]
    return out
