"""Several runs' success rates side by side, and whether each two of them differ.

Every pair of runs gets a two-sided exact test:

- the exact McNemar test when the two runs pair up (`runs_pair`: the same task from the
  same base seed), on their discordant pairs (far more power than comparing two rates
  when the same seeds are easy or hard for both);
- Fisher's exact test otherwise (the runs are independent samples).

With more than two runs the pairs are many tests: `alpha_bonferroni` is the per-pair
threshold that keeps the family-wise error at `alpha`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

from dexdash.stats.pairing import Run, discordant_pairs, runs_pair
from dexdash.stats.significance import ALPHA, fisher_exact_p_value, mcnemar_exact_p_value

__all__ = ["Comparison", "PairTest", "compare_jobs"]


@dataclass(frozen=True)
class PairTest:
    """Runs `a` and `b` tested against each other; `significant`: p below the
    Bonferroni-corrected threshold, with evidence (pairs, or episodes in both).

    `test`: "mcnemar_exact" (the same task and base seed: episodes paired by index; `n_pairs`
    of them, `discordant` = (successes of a only, of b only)) or "fisher_exact" (unpaired).
    """

    a: str
    b: str
    test: str
    p_value: float
    significant: bool
    n_pairs: int | None = None
    discordant: tuple[int, int] | None = None


@dataclass(frozen=True)
class Comparison:
    """Every pair of the runs compared, in the order of `combinations(runs, 2)`."""

    pairs: tuple[PairTest, ...]
    alpha: float
    alpha_bonferroni: float


def compare_jobs(runs: Sequence[Run], *, alpha: float = ALPHA) -> Comparison:
    """Test every pair of `runs` (two or more), paired where they pair up."""
    if len(runs) < 2:
        raise ValueError(f"a comparison needs two or more runs; got {len(runs)}")
    per_pair = alpha / (len(runs) * (len(runs) - 1) // 2)
    return Comparison(
        pairs=tuple(_test(a, b, per_pair) for a, b in combinations(runs, 2)),
        alpha=alpha,
        alpha_bonferroni=per_pair,
    )


def _test(a: Run, b: Run, alpha: float) -> PairTest:
    if runs_pair(a, b):
        n_pairs, only_a, only_b = discordant_pairs(a.verdicts, b.verdicts)
        p = mcnemar_exact_p_value(only_a, only_b)
        return PairTest(
            a=a.id, b=b.id, test="mcnemar_exact", p_value=p,
            significant=bool(n_pairs and p < alpha), n_pairs=n_pairs,
            discordant=(only_a, only_b),
        )  # fmt: skip
    rate_a, rate_b = a.rate, b.rate
    p = fisher_exact_p_value(rate_a.successes, rate_a.n, rate_b.successes, rate_b.n)
    return PairTest(
        a=a.id, b=b.id, test="fisher_exact", p_value=p,
        significant=bool(rate_a.n and rate_b.n and p < alpha),
    )  # fmt: skip
