"""Success rates over episodes and their Wilson score intervals."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

__all__ = ["Rate", "check_counts", "wilson_interval"]


def check_counts(successes: int, n: int, what: str = "") -> None:
    """A ValueError unless `successes` and `n` are ints with 0 <= successes <= n (`what`
    suffixes the names in the message, e.g. "1" for the first of two runs)."""
    for name, value in ((f"successes{what}", successes), (f"n{what}", n)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"{name} must be an int >= 0; got {value!r}")
    if successes > n:
        raise ValueError(f"successes{what}={successes} exceeds n{what}={n}")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate; (0.0, 1.0) when `n == 0`."""
    check_counts(successes, n)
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


@dataclass(frozen=True)
class Rate:
    """`successes` of `n` episodes, with the Wilson 95% interval of the rate."""

    n: int
    successes: int

    def __post_init__(self) -> None:
        check_counts(self.successes, self.n)

    @classmethod
    def of(cls, outcomes: Iterable[bool]) -> Rate:
        """The rate of a sequence of episode verdicts."""
        verdicts = [bool(v) for v in outcomes]
        return cls(n=len(verdicts), successes=sum(verdicts))

    @property
    def success_rate(self) -> float:
        """successes / n; 0.0 without episodes."""
        return self.successes / self.n if self.n else 0.0

    @property
    def ci95(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    def as_row(self) -> dict[str, Any]:
        """`n`, `successes`, `success_rate` and `ci95` (a list), the last two None without
        episodes: a line of a table of runs."""
        return {
            "n": self.n,
            "successes": self.successes,
            "success_rate": self.success_rate if self.n else None,
            "ci95": list(self.ci95) if self.n else None,
        }

    def as_json(self) -> dict[str, Any]:
        """`n`, `successes`, `success_rate` and `ci95`, as the API and the stats files say
        a rate."""
        return {
            "n": self.n,
            "successes": self.successes,
            "success_rate": self.success_rate,
            "ci95": self.ci95,
        }
