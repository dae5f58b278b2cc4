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


def test_duel_preferences_rank_entries_apart_from_their_successes():
    from dexdash.stats import Run, leaderboard
    from dexdash.stats.duel import preference_wins

    pairs = [DuelPair(i, "ab", LOSS, LOSS, "a") for i in range(5)]
    pairs += [DuelPair(5, "ba", LOSS, LOSS, "b"), DuelPair(6, "ab", LOSS, LOSS, "tie")]
    wins, n = preference_wins([("x", "y", pairs), ("y", "x", [*pairs[:1], pairs[6]])])
    assert wins == {("x", "y"): 5, ("y", "x"): 2} and n == 9
    runs = {name: [Run(id=name, task="t", seed=1, verdicts={0: (7, False)})] for name in ("x", "y")}
    board = leaderboard(runs, preferences=wins, n_preferences=n)
    by = {e.label: e for e in board.entries}
    assert by["x"].strength is None  # no success told them apart
    assert by["x"].preference.rank == 1 and by["y"].preference.rank == 2
    assert by["x"].preference.score > 0 > by["y"].preference.score
    assert board.n_preferences == 9
