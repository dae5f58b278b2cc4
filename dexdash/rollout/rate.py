"""How fast a policy computes actions, without stepping the env (`dexdash eval --hz`)."""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy


class SlowPolicyWarning(UserWarning):
    """The policy computes actions more slowly than the control rate asked for."""


@dataclass(frozen=True)
class RateResult:
    """Actions per second of wall time, and the latency of each `policy(obs)` call."""

    rate_hz: float
    latency_mean_s: float
    latency_p95_s: float
    n_steps: int
    threshold_hz: float | None
    below_threshold: bool

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def stats(self) -> dict[str, Any]:
        """The figures as `dexdash eval --hz --json_path` writes them."""
        return {
            "Action_Rate_Hz": self.rate_hz,
            "Threshold_Hz": self.threshold_hz,
            "Below_Threshold": self.below_threshold,
            "Policy_Latency_Mean_s": self.latency_mean_s,
            "Policy_Latency_P95_s": self.latency_p95_s,
            "Num_Steps": self.n_steps,
        }


def measure_action_rate(
    env: Env,
    policy: Policy,
    *,
    n_steps: int,
    threshold_hz: float | None = None,
    seed: int = 0,
) -> RateResult:
    """Time `n_steps` calls of `policy` on the reset observation; the env is never stepped.

    The policy (bound to `env` already) starts one episode with `seeds=[seed]` and is fed
    the same observation every call, so chunking policies run their inference every action
    horizon as in a rollout. `rate_hz` is calls over their total time. Below `threshold_hz`
    a `SlowPolicyWarning` is emitted and `below_threshold` is set.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1; got {n_steps!r}")
    if threshold_hz is not None and not (math.isfinite(threshold_hz) and threshold_hz > 0):
        raise ValueError(f"threshold_hz must be a rate > 0 in Hz or None; got {threshold_hz!r}")
    env.seed(seed)
    obs = env.reset()
    policy.start_episode(seeds=[seed])
    latencies = np.empty(int(n_steps))
    for i in range(int(n_steps)):
        t0 = time.perf_counter()
        policy(obs)
        latencies[i] = time.perf_counter() - t0
    total_s = float(latencies.sum())
    rate_hz = float(n_steps / total_s) if total_s > 0 else math.inf
    below = threshold_hz is not None and rate_hz < threshold_hz
    result = RateResult(
        rate_hz=rate_hz,
        latency_mean_s=float(latencies.mean()),
        latency_p95_s=float(np.percentile(latencies, 95)),
        n_steps=int(n_steps),
        threshold_hz=None if threshold_hz is None else float(threshold_hz),
        below_threshold=bool(below),
    )
    if below:
        warnings.warn(
            f"the policy computes {rate_hz:.1f} actions/s, below the {threshold_hz:g} Hz "
            f"threshold (latency mean {result.latency_mean_s * 1e3:.1f} ms, "
            f"p95 {result.latency_p95_s * 1e3:.1f} ms over {n_steps} calls)",
            SlowPolicyWarning,
            stacklevel=2,
        )
    return result
