"""Early stopping with an always-valid error guarantee: stop a run once its answer is known.

A rule (`EarlyStop`) is checked after every episode, for as long as the run lasts, and may
stop it at any of them; a fixed-n interval looked at after every episode would make its
error far larger than its level (`tests/stats/test_early_stop.py` shows both). The rule
here is a confidence sequence: a sequence of intervals that hold the true rate at every
episode count at once with probability at least 1 - `level`.

The sequence is Robbins' beta-binomial mixture (H. Robbins, "Statistical methods related
to the law of the iterated logarithm", Ann. Math. Statist. 41, 1970; S. R. Howard et al.,
"Time-uniform, nonparametric, nonasymptotic confidence sequences", Ann. Statist. 49,
2021, section 3). For a rate p0 and k successes in n Bernoulli episodes,

    M_n(p0) = B(a + k, b + n - k) / B(a, b) / (p0^k (1 - p0)^(n - k))

is the likelihood ratio of a Beta(a, b) mixture of rates against p0. When the episodes are
independent with rate p0 it is a non-negative martingale with M_0 = 1, so by Ville's
inequality (J. Ville, "Etude critique de la notion de collectif", 1939) P(M_n(p0) >= 1 /
level for some n) <= level. The interval at n is every p0 with M_n(p0) < 1 / level (a
convex condition in p0, so an interval around k/n), and the run's interval is the running
intersection of them (still valid, and it only narrows).

A decision is made the first time the reference is outside the interval: "above" when the
whole interval is above it, "below" when below. A false decision (above while the true rate
is at most the reference, or below while it is at least) needs the true rate outside an
interval of the sequence, which happens with probability at most `level`, however often
the run is looked at and whenever it stops.

- `{"target": t}`: the episodes' successes against rate t.
- `{"versus": JOB_ID}`: the paired episodes of two runs on the same seeds (episode i of
  each faced the same initial state): each discordant pair (one run succeeded, the other
  failed) is a Bernoulli trial "this run won" with rate 1/2 when neither is better
  (McNemar's null), so the same sequence on those trials against 1/2 decides "better" or
  "worse".

Episodes are taken in index order, never in the order they finished: a success often ends
an episode sooner than a failure, so the first episodes to finish are not a fair sample.
The decision is made on the longest run of finished episodes from index 0 (an episode that
failed without a verdict is passed over).
"""

from __future__ import annotations

import functools
import json
import math
import numbers
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from dexdash.errors import SpecError

__all__ = [
    "DEFAULT_LEVEL",
    "Decision",
    "EarlyStop",
    "RunMonitor",
    "confidence_interval",
    "decide",
    "log_mixture_ratio",
    "verdict_prefix",
]

DEFAULT_LEVEL = 0.05
# Beta(1, 1), the uniform mixture: no rate is favoured, and it decides for rates far from
# the reference within a few dozen episodes (Howard et al. tune it to a planned n; a lab's
# runs range from 20 real-robot episodes to thousands in simulation).
PRIOR = (1.0, 1.0)
MAX_LEVEL = 0.5
_BISECT_STEPS = 60  # interval ends to about 1e-18


def _log_beta(a: float, b: float) -> float:
    return math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)


def log_mixture_ratio(
    successes: int, n: int, p0: float, prior: tuple[float, float] = PRIOR
) -> float:
    """log M_n(p0): the Beta(`prior`) mixture's likelihood ratio against rate `p0` after
    `successes` in `n` episodes (+inf when `p0` is 0 or 1 and the episodes rule it out)."""
    a, b = prior
    log_mix = _log_beta(a + successes, b + n - successes) - _log_beta(a, b)
    failures = n - successes
    if (successes and p0 <= 0.0) or (failures and p0 >= 1.0):
        return math.inf
    log_null = (successes * math.log(p0) if successes else 0.0) + (
        failures * math.log1p(-p0) if failures else 0.0
    )
    return log_mix - log_null


@functools.lru_cache(maxsize=1 << 16)  # a job's page recomputes every interval of its run
def confidence_interval(
    successes: int, n: int, *, level: float = DEFAULT_LEVEL, prior: tuple[float, float] = PRIOR
) -> tuple[float, float]:
    """The sequence's interval after `successes` in `n` episodes (before intersecting it
    with the earlier ones): every rate p0 with M_n(p0) < 1 / `level`."""
    if n == 0:
        return 0.0, 1.0
    bound = math.log(1.0 / level)
    centre = successes / n

    def inside(p: float) -> bool:
        return log_mixture_ratio(successes, n, p, prior) < bound

    def edge(outside: float) -> float:
        if inside(outside):
            return outside
        lo, hi = (outside, centre) if outside < centre else (centre, outside)
        for _ in range(_BISECT_STEPS):
            mid = (lo + hi) / 2.0
            if inside(mid) == (outside < centre):
                hi = mid
            else:
                lo = mid
        return lo if outside > centre else hi

    return edge(0.0), edge(1.0)


@dataclass(frozen=True)
class EarlyStop:
    """A run's early-stopping rule: `target` (a success rate in (0, 1)) or `versus` (the id
    of a server job run on the same task and seeds), at error `level` (0.05)."""

    target: float | None = None
    versus: str | None = None
    level: float = DEFAULT_LEVEL

    @property
    def rule(self) -> str:
        return "target" if self.target is not None else "versus"

    @property
    def reference(self) -> float:
        """The rate the interval is decided against: the target, or 1/2 for a pair."""
        return 0.5 if self.target is None else self.target

    @property
    def outcomes(self) -> tuple[str, str]:
        """The decisions' names: above / below a target, better / worse than a job."""
        return ("above", "below") if self.target is not None else ("better", "worse")

    def as_json(self) -> dict[str, Any]:
        return {"target": self.target, "versus": self.versus, "level": self.level}

    @classmethod
    def parse(cls, value: object, *, flag: str = "--early_stop") -> EarlyStop:
        """A rule from a mapping, its JSON text or a bare target rate ("0.8"); a bad one is
        a `SpecError` naming `flag` and what is allowed."""
        if isinstance(value, EarlyStop):
            return value
        allowed = (
            f'{flag} takes {{"target": RATE}} (a success rate in (0, 1)) or {{"versus": '
            f'JOB_ID}}, with an optional "level" (the error rate, in (0, {MAX_LEVEL}], default '
            f"{DEFAULT_LEVEL}); a bare rate means a target"
        )
        if isinstance(value, str):
            text = value.strip()
            try:
                value = json.loads(text)
            except json.JSONDecodeError:
                raise SpecError(f"{allowed}; got {text!r}") from None
        if isinstance(value, numbers.Real) and not isinstance(value, bool):
            value = {"target": value}
        if not isinstance(value, Mapping):
            raise SpecError(f"{allowed}; got {value!r}")
        unknown = sorted(set(value) - {"target", "versus", "level"})
        if unknown:
            raise SpecError(f"{allowed}; got unknown key(s) {', '.join(map(repr, unknown))}")
        target, versus = value.get("target"), value.get("versus")
        if (target is None) == (versus is None):
            raise SpecError(f"{allowed}; give exactly one of target and versus, got {dict(value)}")
        level = value.get("level", DEFAULT_LEVEL)
        if not _real(level) or not 0.0 < float(level) <= MAX_LEVEL:
            raise SpecError(f"{flag}: level must be a number in (0, {MAX_LEVEL}]; got {level!r}")
        if target is not None and (not _real(target) or not 0.0 < float(target) < 1.0):
            raise SpecError(
                f"{flag}: target must be a success rate strictly between 0 and 1; got {target!r}"
            )
        if versus is not None and (not isinstance(versus, str) or not versus.strip()):
            raise SpecError(f"{flag}: versus must be a job id (a string); got {versus!r}")
        return cls(
            target=None if target is None else float(target),
            versus=None if versus is None else versus.strip(),
            level=float(level),
        )


def _real(value: object) -> bool:
    return (
        isinstance(value, numbers.Real)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


@dataclass(frozen=True)
class Decision:
    """The rule on a stream of outcomes: `decided` (None, or one of `rule.outcomes`) at
    outcome `decided_at` (1-based), the interval now (the running intersection), and
    `history`: (n, lo, hi) after each outcome."""

    rule: EarlyStop
    n: int
    successes: int
    interval: tuple[float, float]
    decided: str | None
    decided_at: int | None
    history: tuple[tuple[int, float, float], ...]

    def as_json(self) -> dict[str, Any]:
        return {
            "rule": self.rule.rule,
            **self.rule.as_json(),
            "decided": self.decided,
            "decided_at": self.decided_at,
            "n": self.n,
            "successes": self.successes,
            "interval": list(self.interval),
            "history": [list(h) for h in self.history],
        }


def decide(rule: EarlyStop, outcomes: Iterable[bool]) -> Decision:
    """Apply `rule` to `outcomes` in order (successes of a target run, or "this run won" of
    the discordant pairs of a versus run); the first decision stands."""
    lo, hi = 0.0, 1.0
    n = k = 0
    decided: str | None = None
    decided_at: int | None = None
    history = []
    bound = math.log(1.0 / rule.level)
    above, below = rule.outcomes
    for outcome in outcomes:
        n += 1
        k += bool(outcome)
        now_lo, now_hi = confidence_interval(k, n, level=rule.level)
        # The intersection is empty only on an event of probability <= level; then the
        # newest interval is shown (a decision, if any, is made already).
        if max(lo, now_lo) <= min(hi, now_hi):
            lo, hi = max(lo, now_lo), min(hi, now_hi)
        else:
            lo, hi = now_lo, now_hi
        if decided is None and log_mixture_ratio(k, n, rule.reference) >= bound:
            decided = above if k / n > rule.reference else below
            decided_at = n
        history.append((n, lo, hi))
    return Decision(
        rule=rule,
        n=n,
        successes=k,
        interval=(lo, hi),
        decided=decided,
        decided_at=decided_at,
        history=tuple(history),
    )


def verdict_prefix(verdicts: Mapping[int, bool | None], pending: Iterable[int]) -> list[bool]:
    """The outcomes the rule weighs, in index order: episode verdicts from index 0 up to
    the first episode still `pending` (queued or running); an index in neither (a failed
    or cancelled episode) is passed over."""
    stop = min(pending, default=None)
    return [
        bool(verdict)
        for index, verdict in sorted(verdicts.items())
        if (stop is None or index < stop) and verdict is not None
    ]


class RunMonitor:
    """A `target` rule over a run's episodes as they finish, in any order (`dexdash eval`
    in one process or a pool): `add` each verdict; `decided()` is true from the first
    decision, after which `indices` hands out no more episodes."""

    def __init__(self, rule: EarlyStop, n_rollouts: int) -> None:
        if rule.versus is not None:
            raise SpecError(
                f"--early_stop versus {rule.versus!r} compares with a job on a server: run "
                "this with --server URL (or give a target rate)"
            )
        self.rule = rule
        self.n_rollouts = n_rollouts
        self._verdicts: dict[int, bool | None] = {}
        self._first: Decision | None = None

    def decided(self) -> bool:
        return self._first is not None

    def add(self, index: int, success: bool | None) -> None:
        self._verdicts[index] = success
        if self._first is None:
            now = self._decision()
            if now.decided is not None:
                self._first = now

    def indices(self) -> Iterator[int]:
        """Episode indices in order, until the rule decides."""
        for index in range(self.n_rollouts):
            if self.decided():
                return
            yield index

    def _decision(self) -> Decision:
        pending = (i for i in range(self.n_rollouts) if i not in self._verdicts)
        return decide(self.rule, verdict_prefix(self._verdicts, pending))

    def summary(self) -> dict[str, Any]:
        """The rule on the episodes now, with the first decision (`stopped_early`,
        `decided`, `decided_at`) and the episodes that did not run (`episodes_saved`)."""
        out = self._decision().as_json()
        first = self._first
        out["decided"] = None if first is None else first.decided
        out["decided_at"] = None if first is None else first.decided_at
        out["stopped_early"] = first is not None
        out["episodes_saved"] = self.n_rollouts - len(self._verdicts)
        return out
