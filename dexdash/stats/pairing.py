"""Which episodes of two runs pair up, and what their pairs say.

Episode i of a run starts from the state its seed `derive_seed(base_seed, i)` draws, so two
runs of the same task from the same base seed faced the same initial state at every index
both ran: those episodes are pairs. Where one run succeeded and the other failed (a
discordant pair) the pair says which did better; pairs that agree say nothing about it (the
exact McNemar test and the Bradley-Terry ranking weigh only the discordant pairs). An
episode is paired by its own seed too, so an index run with another seed never pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from dexdash.stats.rates import Rate

__all__ = ["Run", "Seeded", "discordant_pairs", "paired_stream", "runs_pair"]

# index -> (the episode's seed, its verdict)
Verdicts = Mapping[int, tuple[int, bool]]


@dataclass(frozen=True)
class Run:
    """A run's completed episodes as the statistics see them: `verdicts` (index -> (seed,
    success) of the episodes with a verdict), the `task` and base `seed` the run was given
    (None when unknown), and `completed`: the success rate over all its completed
    episodes where the store counts it (an episode may complete without a verdict)."""

    id: str
    task: str | None
    seed: int | None
    verdicts: Verdicts
    completed: Rate | None = None

    @property
    def rate(self) -> Rate:
        """`completed`, or else the rate of `verdicts`."""
        if self.completed is not None:
            return self.completed
        return Rate.of(won for _, won in self.verdicts.values())


class Seeded(Protocol):
    """What says whether two runs pair: the task and base seed a run was given (a `Run`,
    or a `RunPlan` before it runs)."""

    @property
    def task(self) -> str | None: ...

    @property
    def seed(self) -> int | None: ...


def runs_pair(a: Seeded, b: Seeded) -> bool:
    """Whether the episodes of `a` and `b` pair up: the same task from the same base seed."""
    return a.seed is not None and a.seed == b.seed and a.task is not None and a.task == b.task


def discordant_pairs(a: Verdicts, b: Verdicts) -> tuple[int, int, int]:
    """Two runs' episodes paired by index: `a` and `b` map an episode index to its (seed,
    success); the pairs are the indices both ran with the same seed. Returns (pairs,
    successes of `a` only, successes of `b` only): what `mcnemar_exact_p_value` weighs."""
    common = [i for i in a if i in b and a[i][0] == b[i][0]]
    only_a = sum(1 for i in common if a[i][1] and not b[i][1])
    only_b = sum(1 for i in common if b[i][1] and not a[i][1])
    return len(common), only_a, only_b


def paired_stream(
    mine: Mapping[int, tuple[int, bool | None]],
    theirs: Mapping[int, tuple[int, bool | None]],
    *,
    pending: Sequence[int],
) -> list[bool]:
    """The discordant pairs of two runs in index order ("mine won" for each): indices both
    finished with a verdict and the same seed, up to the first index `pending` in either."""
    stop = min(pending, default=None)
    out = []
    for index in sorted(mine):
        if stop is not None and index >= stop:
            break
        if index not in theirs:
            continue
        (seed_a, won_a), (seed_b, won_b) = mine[index], theirs[index]
        if seed_a != seed_b or won_a is None or won_b is None or won_a == won_b:
            continue
        out.append(bool(won_a))
    return out
