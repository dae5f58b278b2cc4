"""A blind A/B duel's tally: pairs of episodes of two agents from the same start, and which
of each pair was preferred.

Each pair runs agent A and agent B from the same initial state (the same seed in
simulation; on a robot, the recorded start the operator resets to), in an order drawn per
pair: the one run first is "policy 1" of that pair, the other "policy 2", which is all the
operator is told until the duel ends. The operator's preference (`1`, `2` or `tie`) is
turned back into A or B by the pair's order (`preference_of`). In simulation, where nobody
watches, `preference_from_success` decides: a success beats a failure; of two successes
the one that reached it in fewer steps is preferred (it was faster); anything else (two
failures, two successes in as many steps) is a tie.

`tally` counts the wins and ties, tests the preferences with the two-sided sign test (ties
left out: under no preference each decided pair is A's with probability 1/2, the exact
binomial test that McNemar's test also is), compares the successes pair by pair with the
exact McNemar test, and averages the progress scores the labels gave.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

from dexdash.stats.rates import Rate
from dexdash.stats.significance import mcnemar_exact_p_value

__all__ = [
    "ORDERS",
    "POLICY_ANSWERS",
    "DuelEpisode",
    "DuelPair",
    "DuelTally",
    "Preference",
    "preference_from_success",
    "preference_of",
    "preference_wins",
    "tally",
]

Preference = Literal["a", "b", "tie"]
POLICY_ANSWERS = ("1", "2", "tie")  # what the operator answers: policy 1, policy 2, a tie
# A pair's order: which agent runs first (is "policy 1"): "ab" (A first) or "ba".
ORDERS = ("ab", "ba")


@dataclass(frozen=True)
class DuelEpisode:
    """One side of a pair: its verdict, its length in steps and its progress (0-100, from
    the label; None when none was given)."""

    success: bool
    steps: int | None = None
    progress: int | None = None


@dataclass(frozen=True)
class DuelPair:
    """Pair `index`: agent A's and agent B's episodes, run in `order`, and the preference
    (None while it is not known)."""

    index: int
    order: str
    a: DuelEpisode
    b: DuelEpisode
    preference: Preference | None


def preference_of(answer: str, order: str) -> Preference:
    """The agent an operator's answer (`1`, `2` or `tie`) prefers, given the pair's order."""
    if answer not in POLICY_ANSWERS:
        raise ValueError(f"a preference is one of {', '.join(POLICY_ANSWERS)}; got {answer!r}")
    if order not in ORDERS:
        raise ValueError(f"a pair's order is one of {', '.join(ORDERS)}; got {order!r}")
    if answer == "tie":
        return "tie"
    first: Preference = "a" if order == "ab" else "b"
    second: Preference = "b" if first == "a" else "a"
    return first if answer == "1" else second


def preference_from_success(a: DuelEpisode, b: DuelEpisode) -> Preference:
    """Simulation's rule: success beats failure, then fewer steps; else a tie."""
    if a.success != b.success:
        return "a" if a.success else "b"
    if a.success and a.steps is not None and b.steps is not None and a.steps != b.steps:
        return "a" if a.steps < b.steps else "b"
    return "tie"


@dataclass(frozen=True)
class DuelTally:
    """What the finished pairs say: preferences (wins of A and B, ties, the sign test's
    two-sided p-value), successes (each agent's rate, the discordant pairs and McNemar's
    p-value) and each agent's mean progress (None when no label gave one)."""

    n_pairs: int
    wins_a: int
    wins_b: int
    ties: int
    sign_test_p: float
    success_a: Rate
    success_b: Rate
    only_a: int
    only_b: int
    mcnemar_p: float
    progress_a: float | None
    progress_b: float | None


def _mean(values: Sequence[int | None]) -> float | None:
    given = [v for v in values if v is not None]
    return sum(given) / len(given) if given else None


def tally(pairs: Sequence[DuelPair]) -> DuelTally:
    """The tally of the pairs whose preference is known (the others are left out)."""
    done = [p for p in pairs if p.preference is not None]
    wins_a = sum(p.preference == "a" for p in done)
    wins_b = sum(p.preference == "b" for p in done)
    only_a = sum(p.a.success and not p.b.success for p in done)
    only_b = sum(p.b.success and not p.a.success for p in done)
    return DuelTally(
        n_pairs=len(done),
        wins_a=wins_a,
        wins_b=wins_b,
        ties=len(done) - wins_a - wins_b,
        sign_test_p=mcnemar_exact_p_value(wins_a, wins_b),
        success_a=Rate.of(p.a.success for p in done),
        success_b=Rate.of(p.b.success for p in done),
        only_a=only_a,
        only_b=only_b,
        mcnemar_p=mcnemar_exact_p_value(only_a, only_b),
        progress_a=_mean([p.a.progress for p in done]),
        progress_b=_mean([p.b.progress for p in done]),
    )


def preference_wins(
    duels: Iterable[tuple[str, str, Sequence[DuelPair]]],
) -> tuple[dict[tuple[str, str], int], int]:
    """Wins by preference over several duels ((name of A, name of B, its pairs)): (a, b) ->
    how many pairs preferred a's episode to b's, what `bradley_terry` ranks; and how many
    pairs had a preference (ties included)."""
    wins: dict[tuple[str, str], int] = {}
    n = 0
    for name_a, name_b, pairs in duels:
        for pair in pairs:
            if pair.preference is None:
                continue
            n += 1
            if pair.preference != "tie":
                key = (name_a, name_b) if pair.preference == "a" else (name_b, name_a)
                wins[key] = wins.get(key, 0) + 1
    return wins, n
