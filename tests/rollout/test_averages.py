"""A run's averaged rollout statistics (`dexdash.rollout.aggregate`)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pytest

from dexdash.contract import OBS_EEF_HAND, OBS_EEF_POS, OBS_EEF_QUAT
from dexdash.env import make_env
from dexdash.rollout import EpisodeStats, aggregate, run_episode
from dexdash.stats import wilson_interval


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
