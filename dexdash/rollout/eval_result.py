"""What an evaluation measured and wrote (`EvalResult`), and where its time went."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.policy.base import CheckpointInfo
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.rate import RateResult
from dexdash.rollout.runner import EpisodeStats
from dexdash.spec import EvalSpec

__all__ = ["EvalResult", "EvalTiming"]


@dataclass(frozen=True)
class EvalTiming:
    """Where the wall time of a run went (seconds, summed over every episode and worker).

    `sim_s` is the time inside `env.step` (physics, IK and observations), `policy_s` the time
    inside `policy(obs)`; both are measured where the episodes run. `wall_s` is the whole of
    `evaluate`, loading and writing included.
    """

    wall_s: float
    sim_s: float
    policy_s: float
    workers: int
    local_episodes: int = 0  # episodes run in the calling process (all of them with 1 worker)

    @property
    def inside_s(self) -> float:
        return self.sim_s + self.policy_s

    @property
    def overhead_ratio(self) -> float:
        """Wall time over the time inside physics and policy, per worker process."""
        per_worker = self.inside_s / self.workers
        return self.wall_s / per_worker if per_worker > 0 else float("inf")


@dataclass(frozen=True)
class EvalResult:
    """What an evaluation measured and wrote.

    `stats` is `dexdash.rollout.aggregate` of `episodes` (robomimic's averaged keys and
    dexdash's, with the per-episode table under "episodes"), or the rate figures with `hz`.
    `plan` is the run as resolved (`dexdash.rollout.plan`); `seed` is its base seed (drawn
    when none was given), `horizon` the steps allowed per episode, `env_args` the env's
    `serialize()`. `ended_by_operator` is True when the
    operator declined an episode and the run ended before `n_rollouts`.

    Attributes:
        stats: The averaged stats: `Return`, `Horizon`, `Success_Rate`, `Exception_Rate`,
            `time`, `Num_Success`, `Time_Episode`, `Num_Episode`, `Success_Rate_CI95`
            ([lo, hi], Wilson), the policy latency and control rate, and the per-episode
            table under `"episodes"` (or the rate figures, with `hz`).
        episodes: One `EpisodeStats` per episode, in index order.
        info: What the agent is (`CheckpointInfo`: algo, obs keys, env metadata).
        spec: The options the run was asked for.
        plan: The run as resolved (`RunPlan`: env, horizon, seed, batch size, ...).
        seed: The base seed; episode `i` ran with `derive_seed(seed, i)`.
        horizon: The steps allowed per episode.
        env_args: The env's `serialize()`, to rebuild it with `make_env_from_args`.
        video_path: The video of every episode, when one was asked for.
        episode_videos: One video per episode (`per_episode_video`).
        dataset_path: The HDF5 file of the rollouts, when one was asked for.
        json_path: The stats JSON, when one was asked for.
        rate: The action-rate measurement of an `hz` run.
        timing: Where the wall time went (`EvalTiming`).
        ended_by_operator: The operator declined an episode and the run ended early.

    Example:
        ```python
        result = dexdash.evaluate(agent="demo", n_rollouts=10, seed=0)
        lo, hi = result.stats["Success_Rate_CI95"]
        failed = [e.index for e in result.episodes if not e.success]
        ```
    """

    stats: dict[str, Any]
    episodes: tuple[EpisodeStats, ...]
    info: CheckpointInfo
    spec: EvalSpec
    plan: RunPlan
    seed: int
    horizon: int
    env_args: dict[str, Any]
    video_path: Path | None = None
    episode_videos: tuple[Path, ...] = ()
    dataset_path: Path | None = None
    json_path: Path | None = None
    rate: RateResult | None = None
    timing: EvalTiming | None = None
    ended_by_operator: bool = False
