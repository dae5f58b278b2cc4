"""A duel's tally on constructed pairs: preferences back to agents by each pair's order,
simulation's rule, the sign test, McNemar on the successes, progress."""

from __future__ import annotations

import math

import pytest

from dexdash.stats.duel import (
    DuelEpisode,
    DuelPair,
    preference_from_success,
    preference_of,
    tally,
)

WIN, LOSS = DuelEpisode(True, steps=50, progress=100), DuelEpisode(False, steps=200, progress=20)


def test_an_answer_names_the_policy_of_the_pair_order():
    assert preference_of("1", "ab") == "a" and preference_of("2", "ab") == "b"
    assert preference_of("1", "ba") == "b" and preference_of("2", "ba") == "a"
    assert preference_of("tie", "ba") == "tie"
    with pytest.raises(ValueError, match="1, 2, tie"):
        preference_of("A", "ab")


def test_simulation_prefers_success_then_fewer_steps():
    assert preference_from_success(WIN, LOSS) == "a"
    assert preference_from_success(LOSS, WIN) == "b"
    assert preference_from_success(WIN, DuelEpisode(True, steps=60)) == "a"
    assert preference_from_success(DuelEpisode(True, steps=60), DuelEpisode(True, 60)) == "tie"
    assert preference_from_success(LOSS, DuelEpisode(False, steps=10)) == "tie"


def test_the_tally_of_constructed_answers():
    # 9 pairs for A, 1 for B, 2 ties, one pair still unanswered (left out).
    pairs = [DuelPair(i, "ab", WIN, LOSS, "a") for i in range(9)]
    pairs += [DuelPair(9, "ba", LOSS, WIN, "b")]
    pairs += [DuelPair(10, "ab", WIN, WIN, "tie"), DuelPair(11, "ba", LOSS, LOSS, "tie")]
    pairs += [DuelPair(12, "ab", WIN, LOSS, None)]
    t = tally(pairs)
    assert (t.n_pairs, t.wins_a, t.wins_b, t.ties) == (12, 9, 1, 2)
    # Sign test: 2 * P(X <= 1), X ~ Bin(10, 1/2) = 2 * 11 / 1024.
    assert math.isclose(t.sign_test_p, 22 / 1024)
    assert (t.success_a.successes, t.success_a.n) == (10, 12)
    assert (t.success_b.successes, t.success_b.n) == (2, 12)
    assert (t.only_a, t.only_b) == (9, 1) and math.isclose(t.mcnemar_p, 22 / 1024)
    assert math.isclose(t.progress_a, (10 * 100 + 2 * 20) / 12)
    no_progress = tally([DuelPair(0, "ab", DuelEpisode(True), DuelEpisode(True), "tie")])
    assert no_progress.progress_a is None and no_progress.sign_test_p == 1.0
