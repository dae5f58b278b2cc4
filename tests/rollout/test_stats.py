"""Wilson intervals, two-proportion p-values and averaged rollout statistics."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
import pytest

from dexdash.contract import OBS_EEF_HAND, OBS_EEF_POS, OBS_EEF_QUAT
from dexdash.env import make_env
from dexdash.rollout import EpisodeStats, aggregate, run_episode
from dexdash.rollout.stats import two_proportion_p_value, wilson_interval


def episode(index: int, *, success: bool, steps: int, time_s: float, **kwargs) -> EpisodeStats:
    fields = {
        "index": index,
        "seed": 100 + index,
        "return_": float(success),
        "horizon": steps,
        "success": success,
        "exception": False,
        "time_s": time_s,
        "label_source": "auto",
        "policy_latency_mean_s": 0.0,
        "policy_latency_p95_s": 0.0,
        "control_rate_hz": steps / time_s if steps else 0.0,
        "stopped_early": False,
        "error": None,
        "policy_latencies_s": (),
    }
    fields.update(kwargs)
    return EpisodeStats(**fields)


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


def test_two_proportion_p_value_against_a_hand_computation():
    # 15/20 vs 5/20: pooled p = 0.5, se = sqrt(0.25 * (1/20 + 1/20)) = sqrt(0.025),
    # z = 0.5 / sqrt(0.025) = sqrt(10), two-sided p = erfc(sqrt(10) / sqrt(2)) = erfc(sqrt(5)).
    assert two_proportion_p_value(15, 20, 5, 20) == pytest.approx(0.0015654022580025, rel=1e-12)
    assert two_proportion_p_value(15, 20, 5, 20) == pytest.approx(math.erfc(math.sqrt(5)))
    # 8/10 vs 3/10: pooled 0.55, se = sqrt(0.55 * 0.45 * 0.2), z = 0.5 / se = 2.2473.
    assert two_proportion_p_value(8, 10, 3, 10) == pytest.approx(0.024619, abs=1e-6)
    assert two_proportion_p_value(3, 10, 8, 10) == two_proportion_p_value(8, 10, 3, 10)
    assert two_proportion_p_value(4, 10, 4, 10) == 1.0


def test_two_proportion_p_value_at_zero_and_n():
    assert two_proportion_p_value(0, 10, 0, 12) == 1.0
    assert two_proportion_p_value(10, 10, 12, 12) == 1.0
    assert two_proportion_p_value(0, 0, 3, 10) == 1.0
    assert two_proportion_p_value(0, 20, 20, 20) < 1e-8
    with pytest.raises(ValueError, match="exceeds"):
        two_proportion_p_value(5, 4, 1, 2)


def test_aggregate_on_a_list():
    stats = [
        episode(2, success=False, steps=30, time_s=3.0, exception=True, error="Traceback ..."),
        episode(0, success=True, steps=10, time_s=1.0, policy_latencies_s=(0.01,) * 10),
        episode(1, success=True, steps=20, time_s=2.0, policy_latencies_s=(0.02,) * 9 + (1.0,)),
    ]
    out = aggregate(stats)
    assert out["Return"] == pytest.approx(2 / 3)
    assert out["Horizon"] == pytest.approx(20.0)
    assert out["Success_Rate"] == pytest.approx(2 / 3)
    assert out["Exception_Rate"] == pytest.approx(1 / 3)
    assert out["time"] == pytest.approx(2.0)
    assert out["Num_Success"] == 2 and isinstance(out["Num_Success"], int)
    assert out["Time_Episode"] == pytest.approx(6.0 / 60)
    assert out["Num_Episode"] == 3
    np.testing.assert_allclose(out["Success_Rate_CI95"], wilson_interval(2, 3))
    samples = np.array([0.01] * 10 + [0.02] * 9 + [1.0])
    assert out["Policy_Latency_Mean_s"] == pytest.approx(samples.mean())
    assert out["Policy_Latency_P95_s"] == pytest.approx(np.percentile(samples, 95))
    assert out["Control_Rate_Hz"] == pytest.approx(60 / 6.0)
    assert [row["index"] for row in out["episodes"]] == [0, 1, 2]
    assert out["episodes"][2] == {
        "index": 2,
        "seed": 102,
        "success": False,
        "label_source": "auto",
        "steps": 30,
        "seconds": 3.0,
        "exception": True,
        "error": "Traceback ...",
        "return": 0.0,
        "stopped_early": False,
    }
    assert json.loads(json.dumps(out, allow_nan=False)) == out


def test_aggregate_refuses_empty_and_duplicate_indices():
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])
    with pytest.raises(ValueError, match=r"more than once: \[1\]"):
        aggregate([episode(1, success=True, steps=1, time_s=1.0)] * 2)


class HoldPolicy:
    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        pass

    def __call__(self, obs) -> np.ndarray:
        return np.concatenate([obs[OBS_EEF_POS], obs[OBS_EEF_QUAT], obs[OBS_EEF_HAND]])

    def act_batch(self, obs_list) -> np.ndarray:
        return np.stack([self(o) for o in obs_list])


def test_aggregate_of_real_episodes_of_a_hold_policy():
    env = make_env("pick_place", seed=0)
    results = [run_episode(env, HoldPolicy(), horizon=5, seed=s, index=s) for s in range(3)]
    env.close()
    out = aggregate([r.stats for r in results])
    assert out["Return"] == 0.0 and out["Horizon"] == 5.0 and out["Success_Rate"] == 0.0
    assert out["Exception_Rate"] == 0.0 and out["Num_Success"] == 0 and out["Num_Episode"] == 3
    assert out["time"] == pytest.approx(np.mean([r.stats.time_s for r in results]))
    all_latencies = np.concatenate([r.stats.policy_latencies_s for r in results])
    assert out["Policy_Latency_Mean_s"] == pytest.approx(all_latencies.mean())
    assert out["Control_Rate_Hz"] > 0
    assert [row["seed"] for row in out["episodes"]] == [0, 1, 2]
    assert json.loads(json.dumps(out, allow_nan=False)) == out


# Two-sided p-values of SciPy 1.17.1 (`scipy.stats.fisher_exact`, `binomtest(k, n, 0.5)`),
# computed once for these tables: an independent implementation to agree with.
FISHER_SCIPY = [
    ((3, 10, 8, 10), 0.06977851869492736),
    ((0, 5, 5, 5), 0.007936507936507938),
    ((7, 20, 12, 25), 0.5445633064415389),
    ((10, 10, 0, 10), 1.082508822446903e-05),
    ((2, 3, 1, 4), 0.48571428571428565),
    ((5, 50, 9, 50), 0.388062471578362),
]
MCNEMAR_SCIPY = [((0, 5), 0.0625), ((1, 6), 0.125), ((3, 3), 1.0), ((2, 9), 0.0654296875),
                 ((10, 25), 0.016673847800120715)]  # fmt: skip


@pytest.mark.parametrize(("counts", "expected"), FISHER_SCIPY)
def test_fishers_exact_test_agrees_with_scipy(counts, expected):
    from dexdash.rollout.stats import fisher_exact_p_value

    assert fisher_exact_p_value(*counts) == pytest.approx(expected, rel=1e-12)
    k1, n1, k2, n2 = counts  # symmetric in the two runs
    assert fisher_exact_p_value(k2, n2, k1, n1) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(("counts", "expected"), MCNEMAR_SCIPY)
def test_the_exact_mcnemar_test_agrees_with_scipy(counts, expected):
    from dexdash.rollout.stats import mcnemar_exact_p_value

    assert mcnemar_exact_p_value(*counts) == pytest.approx(expected, rel=1e-12)
    assert mcnemar_exact_p_value(*reversed(counts)) == pytest.approx(expected, rel=1e-12)


def test_exact_tests_without_evidence_are_one_and_bad_counts_are_refused():
    from dexdash.rollout.stats import fisher_exact_p_value, mcnemar_exact_p_value

    assert mcnemar_exact_p_value(0, 0) == 1.0
    assert fisher_exact_p_value(0, 0, 3, 5) == 1.0
    with pytest.raises(ValueError, match="exceeds"):
        fisher_exact_p_value(6, 5, 1, 5)
    with pytest.raises(ValueError, match="int >= 0"):
        mcnemar_exact_p_value(-1, 2)
