"""The Bradley-Terry ranking: closed forms, recovery of known strengths, coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dexdash.stats.ranking import bradley_terry, connected_group


def test_two_agents_differ_by_the_log_odds_of_their_wins():
    strengths = bradley_terry(["a", "b"], {("a", "b"): 30, ("b", "a"): 10}, prior_var=1e12)
    a, b = strengths["a"], strengths["b"]
    assert a.score - b.score == pytest.approx(math.log(3.0), rel=1e-6)
    assert a.score == pytest.approx(-b.score) and (a.rank, b.rank) == (1, 2)
    # The Laplace standard error of the log odds: sqrt(1/30 + 1/10); each centred score
    # is half the difference.
    half_width = (a.ci95[1] - a.ci95[0]) / 2
    assert half_width == pytest.approx(1.959964 * math.sqrt(1 / 30 + 1 / 10) / 2, rel=1e-4)


def _simulate(theta: np.ndarray, games: int, rng: np.random.Generator) -> dict:
    names = [f"p{i}" for i in range(len(theta))]
    wins = {}
    for i in range(len(theta)):
        for j in range(i + 1, len(theta)):
            p = 1.0 / (1.0 + math.exp(theta[j] - theta[i]))
            won = int(rng.binomial(games, p))
            wins[(names[i], names[j])] = won
            wins[(names[j], names[i])] = games - won
    return wins


def test_known_strengths_are_recovered_and_their_intervals_cover_them():
    theta = np.array([1.0, 0.0, -1.0, 0.5])
    truth = theta - theta.mean()
    names = [f"p{i}" for i in range(4)]
    rng = np.random.default_rng(0)
    covered = 0
    reps = 300
    for _ in range(reps):
        fit = bradley_terry(names, _simulate(theta, 60, rng))
        for name, true in zip(names, truth, strict=True):
            lo, hi = fit[name].ci95
            covered += lo <= true <= hi
    coverage = covered / (reps * 4)
    assert 0.92 <= coverage <= 0.98, coverage
    big = bradley_terry(names, _simulate(theta, 5000, rng))
    assert [big[n].rank for n in names] == [1, 3, 4, 2]
    np.testing.assert_allclose([big[n].score for n in names], truth, atol=0.08)


def test_an_agent_that_won_every_pair_ranks_first_with_a_finite_score():
    wins = {("a", "b"): 8, ("b", "a"): 0, ("b", "c"): 5, ("c", "b"): 5}
    fit = bradley_terry(["a", "b", "c"], wins)
    assert fit["a"].rank == 1 and math.isfinite(fit["a"].score)
    # b and c split their games: equal but for the prior's slight pull on b's eight losses.
    assert fit["b"].score == pytest.approx(fit["c"].score, abs=0.1)
    assert fit["a"].ci95[0] < fit["a"].score < fit["a"].ci95[1]


def test_only_the_largest_group_linked_by_wins_is_ranked():
    wins = {("a", "b"): 2, ("b", "c"): 1, ("d", "e"): 3, ("f", "g"): 0, ("g", "f"): 0}
    names = ["a", "b", "c", "d", "e", "f", "g"]
    assert connected_group(names, wins) == ["a", "b", "c"]
    assert set(bradley_terry(names, wins)) == {"a", "b", "c"}
    assert bradley_terry(["f", "g"], wins) == {}
