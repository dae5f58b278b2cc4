"""Why episodes failed: how often each failure tag was given, over the failed episodes.

An episode counts with its verdict and the tags of the label that gave it (the latest in
its history): a failed episode adds one to each of its tags (so the counts may sum past
the failures), a failed episode with no tag is counted as untagged, and tags on successful
episodes (an "unsafe" success, say) are counted apart, beside the failures'.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["TagBreakdown", "tag_breakdown"]


@dataclass(frozen=True)
class TagBreakdown:
    """The failed episodes, those without a tag, and each tag's count (most given first,
    then by name); `on_successes` the same counts over successful episodes."""

    n_failures: int
    n_untagged: int
    counts: tuple[tuple[str, int], ...]
    on_successes: tuple[tuple[str, int], ...] = ()

    def as_json(self) -> dict[str, Any]:
        return {
            "n_failures": self.n_failures,
            "n_untagged": self.n_untagged,
            "counts": dict(self.counts),
            "on_successes": dict(self.on_successes),
        }


def _ordered(counter: Counter[str]) -> tuple[tuple[str, int], ...]:
    return tuple(sorted(counter.items(), key=lambda item: (-item[1], item[0])))


def tag_breakdown(labels: Iterable[tuple[bool, Sequence[str]]]) -> TagBreakdown:
    """The breakdown of `labels`: (verdict, tags) of each labelled episode."""
    failures: Counter[str] = Counter()
    successes: Counter[str] = Counter()
    n_failures = n_untagged = 0
    for verdict, tags in labels:
        unique = list(dict.fromkeys(tags))
        if verdict:
            successes.update(unique)
            continue
        n_failures += 1
        n_untagged += not unique
        failures.update(unique)
    return TagBreakdown(n_failures, n_untagged, _ordered(failures), _ordered(successes))
