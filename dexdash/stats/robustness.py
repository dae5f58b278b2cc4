"""A robustness run's table: each factor level against the unperturbed control.

Every level ran on the control's seeds, so episode i of a level and of the control started
from the same scene (`dexdash.perturbation`): each level is tested against the control by
the exact McNemar test on their paired episodes, and the p-values of all the rows are
Holm-corrected together (the family of tests a robustness run is), so that a row called
different at `ALPHA` is so with a familywise error rate of at most `ALPHA`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from dexdash.stats.pairing import discordant_pairs
from dexdash.stats.rates import Rate
from dexdash.stats.significance import ALPHA, mcnemar_exact_p_value

__all__ = ["TEST", "LevelRow", "RobustnessTable", "holm", "robustness_table"]

# index -> (the episode's seed, its verdict)
Verdicts = Mapping[int, tuple[int, bool]]

TEST = {
    "name": "mcnemar_exact",
    "correction": "holm",
    "alpha": ALPHA,
    "about": "each level against the control on their paired episodes (the same seeds); "
    "p_value is Holm-corrected across the rows, p_value_unadjusted is the row's own",
}


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given: the k-th smallest of m is
    multiplied by m - k + 1 (k from 1), made non-decreasing in that order, capped at 1."""
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    adjusted = [1.0] * len(p_values)
    running = 0.0
    for rank, i in enumerate(order):
        p = p_values[i]
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p-values must be in [0, 1]; got {p!r}")
        running = max(running, min(1.0, (len(p_values) - rank) * p))
        adjusted[i] = running
    return adjusted


def _rate_json(rate: Rate) -> dict[str, Any]:
    row = rate.as_row()
    row["interval"] = row.pop("ci95")
    return row


@dataclass(frozen=True)
class LevelRow:
    """One factor level against the control: its rate, the difference of the two rates on
    their paired episodes (`delta`: level minus control, None without a pair), the exact
    McNemar p-value of those pairs and its Holm-corrected value."""

    factor: str
    level: Any
    rate: Rate
    n_pairs: int
    discordant: tuple[int, int]  # (control only, level only)
    delta: float | None
    p_value_unadjusted: float
    p_value: float

    @property
    def differs(self) -> bool:
        """Whether the level's rate differs from the control's at `ALPHA` (Holm)."""
        return self.p_value < ALPHA

    def to_json(self) -> dict[str, Any]:
        return {
            "factor": self.factor,
            "level": self.level,
            **_rate_json(self.rate),
            "n_pairs": self.n_pairs,
            "discordant": list(self.discordant),
            "delta": self.delta,
            "p_value": self.p_value,
            "p_value_unadjusted": self.p_value_unadjusted,
            "differs": self.differs,
        }


@dataclass(frozen=True)
class RobustnessTable:
    """The control's rate and a row per factor level, in the order given."""

    control: Rate
    rows: tuple[LevelRow, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "control": _rate_json(self.control),
            "rows": [row.to_json() for row in self.rows],
            "test": dict(TEST),
        }

    def text(self) -> str:
        """The table as text: the control, then a line per level."""
        lines = [
            f"{'factor':<20} {'level':>8} {'success':>10} {'95% interval':>13} "
            f"{'delta':>7} {'p (Holm)':>9}",
            f"{'control':<20} {'-':>8} {_counts(self.control):>10} "
            f"{_interval(self.control):>13} {'':>7} {'':>9}",
        ]
        for row in self.rows:
            delta = "-" if row.delta is None else f"{row.delta:+.0%}"
            mark = " *" if row.differs else ""
            lines.append(
                f"{row.factor:<20} {_level(row.level):>8} {_counts(row.rate):>10} "
                f"{_interval(row.rate):>13} {delta:>7} {row.p_value:>9.3g}{mark}"
            )
        lines.append(
            f"p: exact McNemar of each level against the control on the same seeds, "
            f"Holm-corrected across the {len(self.rows)} rows; * differs at {ALPHA}"
        )
        return "\n".join(line.rstrip() for line in lines)


def _counts(rate: Rate) -> str:
    return f"{rate.successes}/{rate.n}"


def _interval(rate: Rate) -> str:
    if not rate.n:
        return "-"
    lo, hi = rate.ci95
    return f"{lo:.0%}-{hi:.0%}"


def _level(level: Any) -> str:
    return f"{level:g}" if isinstance(level, int | float) else str(level)


def robustness_table(
    control: Verdicts, levels: Sequence[tuple[str, Any, Verdicts]]
) -> RobustnessTable:
    """The table of `levels` ((factor, level, verdicts) each) against `control`: verdicts
    map an episode index to its (seed, success); the pairs are the indices both ran with
    the same seed."""
    rows = []
    for factor, level, verdicts in levels:
        n_pairs, only_control, only_level = discordant_pairs(control, verdicts)
        delta = (only_level - only_control) / n_pairs if n_pairs else None
        rows.append(
            (factor, level, verdicts, n_pairs, (only_control, only_level), delta,
             mcnemar_exact_p_value(only_control, only_level))
        )  # fmt: skip
    adjusted = holm([row[-1] for row in rows])
    return RobustnessTable(
        control=Rate.of(won for _, won in control.values()),
        rows=tuple(
            LevelRow(
                factor=factor,
                level=level,
                rate=Rate.of(won for _, won in verdicts.values()),
                n_pairs=n_pairs,
                discordant=discordant,
                delta=delta,
                p_value_unadjusted=p,
                p_value=p_holm,
            )
            for (factor, level, verdicts, n_pairs, discordant, delta, p), p_holm in zip(
                rows, adjusted, strict=True
            )
        ),
    )
