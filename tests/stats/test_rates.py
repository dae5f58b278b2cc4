"""Wilson score intervals of success rates, and `Rate`."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.stats import Rate, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "confidence", "expected"),
    [
        (8, 10, 0.95, (0.4902, 0.9433)),
        (0, 10, 0.95, (0.0, 0.2775)),
        (10, 10, 0.95, (0.7225, 1.0)),
        (1, 2, 0.95, (0.0945, 0.9055)),
        (50, 100, 0.90, (0.4188, 0.5812)),
    ],
)
def test_wilson_interval_known_values(k, n, confidence, expected):
    np.testing.assert_allclose(wilson_interval(k, n, confidence), expected, atol=5e-5)


def test_wilson_interval_edges_and_errors():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(0, 5)
    assert lo == 0.0 and 0 < hi < 1
    assert wilson_interval(5, 5)[1] == 1.0
    for bad in [(-1, 3), (4, 3), (1.5, 3), (True, 3)]:
        with pytest.raises(ValueError):
            wilson_interval(*bad)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 2, confidence=1.0)


def test_a_rate_counts_its_verdicts():
    rate = Rate.of([True, False, True, True])
    assert (rate.n, rate.successes, rate.success_rate) == (4, 3, 0.75)
    assert rate.ci95 == wilson_interval(3, 4)
    assert rate.as_json() == {"n": 4, "successes": 3, "success_rate": 0.75, "ci95": rate.ci95}
    assert Rate.of([]).success_rate == 0.0
    with pytest.raises(ValueError, match="exceeds"):
        Rate(n=2, successes=3)
