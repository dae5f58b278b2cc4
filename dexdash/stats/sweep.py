"""The best of a sweep (several agents on the same seeds) against its runner-up.

The best is the highest success rate (ties: the higher lower bound of the Wilson interval,
then the earlier epoch); whether it is distinguishable from the runner-up is the exact
McNemar test on their paired episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from dexdash.stats.pairing import discordant_pairs
from dexdash.stats.rates import Rate
from dexdash.stats.significance import ALPHA, mcnemar_exact_p_value

__all__ = ["Standing", "Verdict", "judge"]


@dataclass(frozen=True)
class Standing:
    """How one agent of a sweep did: its completed episodes' verdicts, index -> (seed,
    success), which pair it with the other agents' episodes."""

    agent: str
    epoch: int | None
    verdicts: Mapping[int, tuple[int, bool]]

    @property
    def counts(self) -> Rate:
        return Rate.of(won for _, won in self.verdicts.values())

    @property
    def n(self) -> int:
        return len(self.verdicts)

    @property
    def successes(self) -> int:
        return self.counts.successes

    @property
    def rate(self) -> float:
        return self.counts.success_rate

    @property
    def ci95(self) -> tuple[float, float]:
        return self.counts.ci95

    def row(self) -> dict[str, Any]:
        return {"agent": self.agent, "epoch": self.epoch, **self.counts.as_row()}


@dataclass(frozen=True)
class Verdict:
    """The best of a sweep, its runner-up, and the exact McNemar test of the two on their
    paired episodes (None without a runner-up)."""

    best: Standing
    runner_up: Standing | None
    p_value: float | None
    discordant: tuple[int, int] | None  # (best only, runner-up only)
    n_pairs: int = 0

    @property
    def distinguishable(self) -> bool:
        return self.p_value is not None and self.p_value < ALPHA

    @property
    def tied(self) -> bool:
        """Whether the runner-up has the best's success rate (the best is then the
        tie-break's: the higher interval bound, then the earlier epoch)."""
        return self.runner_up is not None and self.runner_up.rate == self.best.rate

    def comparison(self) -> dict[str, Any] | None:
        if self.runner_up is None:
            return None
        return {
            "test": "mcnemar_exact",
            "p_value": self.p_value,
            "n_pairs": self.n_pairs,
            "discordant": list(self.discordant or (0, 0)),
            "alpha": ALPHA,
            "distinguishable": self.distinguishable,
            "tied": self.tied,
        }


def _rank_key(point: Standing) -> tuple[float, float, int]:
    epoch = point.epoch if point.epoch is not None else 0
    return (point.rate, point.ci95[0], -epoch)


def judge(standings: Sequence[Standing]) -> Verdict | None:
    """The best of the agents that have episodes (the highest success rate; ties: the
    higher lower bound of the Wilson interval, then the earlier epoch) against the
    runner-up, paired episode by episode; None when no agent has an episode."""
    ranked = sorted((s for s in standings if s.n), key=_rank_key, reverse=True)
    if not ranked:
        return None
    best = ranked[0]
    if len(ranked) == 1:
        return Verdict(best=best, runner_up=None, p_value=None, discordant=None)
    runner_up = ranked[1]
    pairs, only_best, only_runner = discordant_pairs(best.verdicts, runner_up.verdicts)
    return Verdict(
        best=best,
        runner_up=runner_up,
        p_value=mcnemar_exact_p_value(only_best, only_runner),
        discordant=(only_best, only_runner),
        n_pairs=pairs,
    )
