"""A run's averaged rollout statistics: robomimic's keys over its episodes, and dexdash's
figures (the rate's interval, policy latencies, the control rate)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dexdash.rollout.runner import EpisodeStats
from dexdash.stats.rates import wilson_interval

ROBOMIMIC_KEYS = ("Return", "Horizon", "Success_Rate", "Exception_Rate", "time")


def aggregate(stats: Sequence[EpisodeStats]) -> dict[str, Any]:
    """robomimic's averaged rollout stats over `stats`, plus dexdash's figures.

    robomimic's keys: `Return`, `Horizon`, `Success_Rate`, `Exception_Rate`, `time`
    (averaged over episodes), `Num_Success`, `Time_Episode` (total minutes), `Num_Episode`.
    Added: `Success_Rate_CI95` ([lo, hi], Wilson), `Policy_Latency_Mean_s` and
    `Policy_Latency_P95_s` over every policy call of every episode (from the episodes'
    `policy_latencies_s`; 0.0 when there are none), `Policy_Server_Time_Mean_s` and
    `Policy_Server_Time_P95_s` (a policy server's own time per reply, when it reports one;
    absent otherwise), `Control_Rate_Hz` (all steps over all loop time), under a timing
    model `Stalled_Steps` and `Late_Chunks` (per episode, on average) and `Latency_Model`
    (the model in words), and `episodes`, the per-episode rows in index order. Plain JSON
    values only.
    """
    episodes = sorted(stats, key=lambda s: s.index)
    if not episodes:
        raise ValueError("aggregate needs at least one episode's stats; got none")
    indices = [s.index for s in episodes]
    duplicates = sorted({i for i in indices if indices.count(i) > 1})
    if duplicates:
        raise ValueError(f"episode indices appear more than once: {duplicates}")

    n = len(episodes)
    per_episode = [s.robomimic() for s in episodes]
    out: dict[str, Any] = {
        key: float(np.mean([row[key] for row in per_episode])) for key in ROBOMIMIC_KEYS
    }
    n_success = sum(bool(s.success) for s in episodes)
    out["Num_Success"] = int(n_success)
    out["Time_Episode"] = float(sum(s.time_s for s in episodes) / 60.0)
    out["Num_Episode"] = n
    out["Success_Rate_CI95"] = list(wilson_interval(n_success, n))

    latencies = np.concatenate(
        [np.asarray(s.policy_latencies_s, dtype=np.float64) for s in episodes]
    )
    out["Policy_Latency_Mean_s"] = float(latencies.mean()) if latencies.size else 0.0
    out["Policy_Latency_P95_s"] = float(np.percentile(latencies, 95)) if latencies.size else 0.0
    server = np.asarray([t for s in episodes for t in s.policy_server_s], dtype=np.float64)
    if server.size:
        out["Policy_Server_Time_Mean_s"] = float(server.mean())
        out["Policy_Server_Time_P95_s"] = float(np.percentile(server, 95))

    timed = [s for s in episodes if s.horizon > 0 and s.control_rate_hz > 0]
    loop_s = sum(s.horizon / s.control_rate_hz for s in timed)
    out["Control_Rate_Hz"] = float(sum(s.horizon for s in timed) / loop_s) if loop_s else 0.0
    timing = [s.timing for s in episodes if s.timing is not None]
    if timing:  # a run under a timing model: per episode, on average
        out["Stalled_Steps"] = float(np.mean([t.stalled_steps for t in timing]))
        out["Late_Chunks"] = float(np.mean([t.late_chunks for t in timing]))
        out["Latency_Model"] = timing[0].model
    out["episodes"] = [s.row() for s in episodes]
    return out
