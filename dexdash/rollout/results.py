"""What an episode records and measures: `Trajectory`, `EpisodeStats`, `EpisodeResult`,
and the `EpisodeRecorder` that builds them step by step in the episode loop
(`dexdash.rollout.episode`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.io.episode_data import EpisodeData

if TYPE_CHECKING:
    from dexdash.env import Env, Observation
    from dexdash.rollout.timing import TimingStats

__all__ = [
    "LABEL_AUTO",
    "LABEL_NONE",
    "LABEL_OPERATOR",
    "EpisodeRecorder",
    "EpisodeResult",
    "EpisodeStats",
    "FrameSink",
    "Rollout",
    "Trajectory",
    "episode_result",
    "server_times",
]

LABEL_AUTO = "auto"
LABEL_OPERATOR = "operator"
LABEL_NONE = "unlabelled"  # a real-robot episode whose label was never given


@dataclass(frozen=True)
class Trajectory:
    """The steps an episode completed, in robomimic's rollout layout.

    `states[t]` is the simulator state before `actions[t]`, so `env.reset_to(initial_state)`
    followed by the actions reproduces `states` exactly. A step that raised a rollout
    exception is not part of the trajectory. `obs` / `next_obs` (with `record_obs`) hold the
    observation before and after each action, stacked per key.
    """

    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    states: np.ndarray
    initial_state: dict[str, Any]
    obs: dict[str, np.ndarray] | None = None
    next_obs: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def to_episode_data(self, attrs: dict[str, Any] | None = None) -> EpisodeData:
        """The trajectory as an HDF5 demo, with the env's MJCF as `model_file`."""
        return EpisodeData(
            actions=self.actions,
            states=self.states,
            rewards=self.rewards,
            dones=self.dones,
            obs=dict(self.obs or {}),
            next_obs=dict(self.next_obs or {}),
            model_file=self.initial_state.get("model"),
            attrs=dict(attrs or {}),
        )


@dataclass(frozen=True)
class EpisodeStats:
    """What one episode measured.

    `horizon` counts the steps taken; `time_s` is the wall time from reset to the end of the
    last step (operator prompts excluded). `success` is the env's judgement after the last
    step (`label_source="auto"`) or the operator's label (`"operator"`); an episode the
    operator gave no label (`"unlabelled"`: the run was cancelled while it was asked) has no
    success, and `success` is then False and means nothing. Policy latency is
    the time of each `policy(obs)` call; `policy_latencies_s` keeps every sample so that
    percentiles over several episodes are exact. `control_rate_hz` is steps per second of
    the loop (0.0 when no step was taken, as are the latency figures).
    """

    index: int
    seed: int
    return_: float
    horizon: int
    success: bool
    exception: bool
    time_s: float
    label_source: str
    policy_latency_mean_s: float
    policy_latency_p95_s: float
    control_rate_hz: float
    stopped_early: bool
    error: str | None
    policy_latencies_s: tuple[float, ...] = field(default=(), repr=False)
    # A policy server's own time per reply (its `server_timing.infer_ms`), when it says.
    policy_server_s: tuple[float, ...] = field(default=(), repr=False)
    # What the plan's timing model cost it (None: a run whose world waits for the policy).
    timing: TimingStats | None = None

    @property
    def unlabelled(self) -> bool:
        """Whether the episode has no verdict (`label_source="unlabelled"`)."""
        return self.label_source == LABEL_NONE

    def robomimic(self) -> dict[str, float]:
        """robomimic's per-episode rollout stats."""
        return {
            "Return": float(self.return_),
            "Horizon": float(self.horizon),
            "Success_Rate": float(self.success),
            "Exception_Rate": float(self.exception),
            "time": float(self.time_s),
        }

    def hdf5_attrs(self) -> dict[str, Any]:
        """The per-demo attributes an episode's HDF5 group carries (no `success` when it
        is unlabelled)."""
        attrs: dict[str, Any] = {
            "seed": int(self.seed),
            "success": bool(self.success),
            "label_source": self.label_source,
            "exception": bool(self.exception),
            "stopped_early": bool(self.stopped_early),
        }
        if self.unlabelled:
            del attrs["success"]
        return attrs

    def row(self) -> dict[str, Any]:
        """The episode's row of the per-episode table (JSON-serialisable)."""
        return {
            "index": int(self.index),
            "seed": int(self.seed),
            "success": None if self.unlabelled else bool(self.success),
            "label_source": self.label_source,
            "steps": int(self.horizon),
            "seconds": float(self.time_s),
            "exception": bool(self.exception),
            "error": self.error,
            "return": float(self.return_),
            "stopped_early": bool(self.stopped_early),
            **({} if self.timing is None else self.timing.row()),
        }


@dataclass(frozen=True)
class EpisodeResult:
    """An episode's stats and trajectory; `sim_s` is the time spent inside `env.step`."""

    stats: EpisodeStats
    trajectory: Trajectory
    sim_s: float = 0.0


@runtime_checkable
class FrameSink(Protocol):
    """Receives the env at frame times; renders (or reads) what it needs from it."""

    def on_frame(self, env: Env, step: int) -> None:
        """`step` = steps taken so far: 0 (after reset), then every `video_skip` steps."""
        ...


@dataclass(frozen=True)
class Rollout:
    """What one episode's loop recorded, before its success is labelled."""

    trajectory: Trajectory
    success: bool
    stopped_early: bool
    error: str | None
    latencies_s: tuple[float, ...]
    time_s: float
    loop_s: float
    sim_s: float
    server_s: tuple[float, ...] = ()


def server_times(policy: Any, row: int) -> tuple[float, ...]:
    """A policy server's times of row `row`'s replies since it was last asked; () for a
    policy that is not a server's (or a server that sends no timing)."""
    take = getattr(policy, "take_server_seconds", None)
    return tuple(take(row)) if take is not None else ()


def episode_result(
    run: Rollout,
    *,
    index: int,
    seed: int,
    success: bool,
    label_source: str,
    timing: TimingStats | None = None,
) -> EpisodeResult:
    """The result of episode `index` from what its loop recorded (and its timing model's
    figures, under one)."""
    latencies = np.asarray(run.latencies_s, dtype=np.float64)
    n_steps = len(run.trajectory)
    stats = EpisodeStats(
        index=int(index),
        seed=int(seed),
        return_=float(run.trajectory.rewards.sum()),
        horizon=n_steps,
        success=bool(success),
        exception=run.error is not None,
        time_s=run.time_s,
        label_source=label_source,
        policy_latency_mean_s=float(latencies.mean()) if latencies.size else 0.0,
        policy_latency_p95_s=float(np.percentile(latencies, 95)) if latencies.size else 0.0,
        control_rate_hz=n_steps / run.loop_s if n_steps and run.loop_s > 0 else 0.0,
        stopped_early=run.stopped_early,
        error=run.error,
        policy_latencies_s=run.latencies_s,
        policy_server_s=run.server_s,
        timing=timing,
    )
    return EpisodeResult(stats=stats, trajectory=run.trajectory, sim_s=run.sim_s)


class EpisodeRecorder:
    """What one episode's loop records, step by step, and the trajectory it makes."""

    def __init__(self, initial_state: dict[str, Any], *, record_obs: bool, t_start: float):
        self.initial_state = initial_state
        self.record_obs = record_obs
        self.t_start = t_start
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.states: list[np.ndarray] = []
        self.obs_seq: list[Observation] = []
        self.next_obs_seq: list[Observation] = []
        self.latencies: list[float] = []
        self.server_s: list[float] = []
        self.sim_s = 0.0

    def record(
        self,
        state: np.ndarray,
        action: np.ndarray,
        reward: float,
        obs: Observation,
        next_obs: Observation,
        *,
        latency_s: float | None,
        sim_s: float,
        server_s: tuple[float, ...] = (),
    ) -> None:
        """One completed step: the state before `action`, the reward after it, the time of
        the policy's call (None: the step made none, under a timing model), and the
        policy server's times of the replies it took, if any."""
        self.sim_s += sim_s
        if latency_s is not None:
            self.latencies.append(latency_s)
        self.server_s.extend(server_s)
        self.states.append(state)
        self.actions.append(np.array(action, dtype=np.float64))
        self.rewards.append(float(reward))
        if self.record_obs:
            self.obs_seq.append(obs)
            self.next_obs_seq.append(next_obs)

    def finish(
        self,
        last_obs: Observation,
        *,
        success: bool,
        stopped_early: bool,
        error: str | None,
        t_end: float,
        loop_s: float,
    ) -> Rollout:
        """The episode as recorded (`last_obs` shapes empty obs arrays of a 0-step one)."""
        n = len(self.actions)
        state_dim = np.asarray(self.initial_state["states"]).size
        dones = np.zeros(n, dtype=np.int64)
        if n:
            dones[-1] = 1
        trajectory = Trajectory(
            actions=np.stack(self.actions) if n else np.zeros((0, ACTION_DIM)),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            dones=dones,
            states=np.stack(self.states) if n else np.zeros((0, state_dim)),
            initial_state=self.initial_state,
            obs=_stack(self.obs_seq, last_obs) if self.record_obs else None,
            next_obs=_stack(self.next_obs_seq, last_obs) if self.record_obs else None,
        )
        return Rollout(
            trajectory=trajectory,
            success=success,
            stopped_early=stopped_early,
            error=error,
            latencies_s=tuple(self.latencies),
            time_s=t_end - self.t_start,
            loop_s=loop_s,
            sim_s=self.sim_s,
            server_s=tuple(self.server_s),
        )


def _stack(seq: list[Observation], like: Observation) -> dict[str, np.ndarray]:
    """Per-key stacks of `seq`; empty (0, ...) arrays shaped like `like` when no step ran."""
    if seq:
        return {k: np.stack([np.asarray(o[k]) for o in seq]) for k in seq[0]}
    return {k: np.zeros((0, *np.shape(v)), dtype=np.asarray(v).dtype) for k, v in like.items()}
