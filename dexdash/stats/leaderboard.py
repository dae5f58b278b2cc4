"""The leaderboard of a task: every entry (an agent with its settings, one or more runs)
with its best run and its pooled rate, ranked by Bradley-Terry on paired episodes.

An entry's best run is the one with the highest lower bound of the Wilson 95% interval;
its pooled rate is over every verdict of its runs. Two entries meet wherever a run of each
pairs with a run of the other (`runs_pair`); the discordant pairs are wins, and
`bradley_terry` ranks the largest group of entries linked by them. Entries are ordered by
rank, then (those outside the ranked group) by pooled rate; an entry without a verdict yet
is left out. Duels add a second ranking: `preferences` ((a, b) -> how often a's episode was
preferred to b's in a duel pair) are ranked by `bradley_terry` too, apart from the
successes (an entry's `preference` strength).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

from dexdash.stats.pairing import Run, discordant_pairs, runs_pair
from dexdash.stats.ranking import Strength, bradley_terry
from dexdash.stats.rates import Rate

__all__ = ["Entry", "Leaderboard", "PairCount", "leaderboard"]


@dataclass(frozen=True)
class Entry:
    """One entry: its runs' ids, its best run (`best_job`, `best`), every verdict of its
    runs pooled, and its Bradley-Terry strength (None outside the ranked group)."""

    label: str
    jobs: tuple[str, ...]
    best_job: str
    best: Rate
    pooled: Rate
    strength: Strength | None
    preference: Strength | None = None  # Bradley-Terry on duel preferences, not successes


@dataclass(frozen=True)
class PairCount:
    """The discordant pairs of two entries: how often each won."""

    a: str
    b: str
    wins_a: int
    wins_b: int


@dataclass(frozen=True)
class Leaderboard:
    """The ranked entries, the number of paired episodes between entries, and the wins of
    every two entries that met."""

    entries: tuple[Entry, ...]
    n_pairs: int
    comparisons: tuple[PairCount, ...]
    n_preferences: int = 0  # duel pairs with a preference (ties included) ranked apart


def leaderboard(
    entries: Mapping[str, Sequence[Run]],
    *,
    preferences: Mapping[tuple[str, str], int] | None = None,
    n_preferences: int = 0,
) -> Leaderboard:
    """Rank `entries` (label -> its runs, all on one task), and by `preferences` (of
    `n_preferences` duel pairs) apart."""
    wins: dict[tuple[str, str], int] = {}
    total_pairs = 0
    comparisons = []
    for a, b in combinations(entries, 2):
        wins_a = wins_b = pairs_ab = 0
        for run_a in entries[a]:
            for run_b in entries[b]:
                if not runs_pair(run_a, run_b):
                    continue
                pairs, only_a, only_b = discordant_pairs(run_a.verdicts, run_b.verdicts)
                pairs_ab, wins_a, wins_b = pairs_ab + pairs, wins_a + only_a, wins_b + only_b
        total_pairs += pairs_ab
        if pairs_ab:
            wins[(a, b)], wins[(b, a)] = wins_a, wins_b
            comparisons.append(PairCount(a=a, b=b, wins_a=wins_a, wins_b=wins_b))
    strengths = bradley_terry(list(entries), wins)
    preferred = bradley_terry(list(entries), preferences or {})
    ranked = []
    for label, runs in entries.items():
        rated = [(run.rate, run.id) for run in runs if run.verdicts]
        if not rated:
            continue  # no completed episode yet
        best, best_job = max(rated, key=lambda r: r[0].ci95[0])
        pooled = Rate.of(won for run in runs for _, won in run.verdicts.values())
        ranked.append(
            Entry(
                label=label,
                jobs=tuple(run.id for run in runs),
                best_job=best_job,
                best=best,
                pooled=pooled,
                strength=strengths.get(label),
                preference=preferred.get(label),
            )
        )
    ranked.sort(
        key=lambda e: (e.strength is None, e.strength.rank if e.strength else 0,
                       -e.pooled.success_rate)
    )  # fmt: skip
    return Leaderboard(
        entries=tuple(ranked),
        n_pairs=total_pairs,
        comparisons=tuple(comparisons),
        n_preferences=n_preferences,
    )
