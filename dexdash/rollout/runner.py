"""One evaluation episode: `run_episode(env, policy, *, horizon, seed) -> EpisodeResult`.

The semantics are robomimic's `run_trained_agent.py` rollout (FORMATS.md): seed and reset
the env, then act until the horizon, until the env says done, or until it reports success.
A rollout exception (a type in `env.rollout_exceptions`) ends the episode and is counted;
any other exception propagates. Real-robot episodes (`env.real`) go through an `Operator`:
it confirms the episode, may stop it early, and labels its success. `EpisodeHook`s are told
of the episode as it runs (a cancel check, the live viewer), and the runner times the
policy and the env itself: nothing wraps the env.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import PolicyError
from dexdash.io.hdf5 import EpisodeData
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.operator import Operator, OperatorAbort, SigintStop

if TYPE_CHECKING:
    from dexdash.env import Env, Observation
    from dexdash.policy.base import Policy

LABEL_AUTO = "auto"
LABEL_OPERATOR = "operator"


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
    step (`label_source="auto"`) or the operator's label (`"operator"`). Policy latency is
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
        """The per-demo attributes an episode's HDF5 group carries."""
        return {
            "seed": int(self.seed),
            "success": bool(self.success),
            "label_source": self.label_source,
            "exception": bool(self.exception),
            "stopped_early": bool(self.stopped_early),
        }

    def row(self) -> dict[str, Any]:
        """The episode's row of the per-episode table (JSON-serialisable)."""
        return {
            "index": int(self.index),
            "seed": int(self.seed),
            "success": bool(self.success),
            "label_source": self.label_source,
            "steps": int(self.horizon),
            "seconds": float(self.time_s),
            "exception": bool(self.exception),
            "error": self.error,
            "return": float(self.return_),
            "stopped_early": bool(self.stopped_early),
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
class _Rollout:
    trajectory: Trajectory
    success: bool
    stopped_early: bool
    error: str | None
    latencies_s: tuple[float, ...]
    time_s: float
    loop_s: float
    sim_s: float
    server_s: tuple[float, ...] = ()


def _check_args(
    horizon: int, seed: int, index: int, video_skip: int, rate_hz: float | None
) -> None:
    for name, value, low in (
        ("horizon", horizon, 1),
        ("seed", seed, 0),
        ("index", index, 0),
        ("video_skip", video_skip, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise ValueError(f"{name} must be an int >= {low}; got {value!r}")
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be steps per second > 0, or None; got {rate_hz!r}")


def run_episode(
    env: Env,
    policy: Policy,
    *,
    horizon: int,
    seed: int,
    index: int = 0,
    operator: Operator | None = None,
    sinks: Sequence[FrameSink] = (),
    video_skip: int = 5,
    record_obs: bool = False,
    rate_hz: float | None = None,
    hooks: Sequence[EpisodeHook] = (),
) -> EpisodeResult:
    """Run episode `index` with `seed` for at most `horizon` steps.

    `policy` must already be bound to `env` (`dexdash.policy.bind_policy`); its episode is
    started here with `seeds=[seed]`. Sinks get `on_frame(env, step)` at step 0 and after
    every `video_skip` steps. `rate_hz` paces the loop to that many steps per second of
    wall time (a real robot's control rate); the achieved rate is measured either way.
    `hooks` are told of the reset, of every step before and after it, and of the end.

    Real-robot episodes (`env.real`) need `operator`: it confirms the episode first (a
    refusal raises `OperatorAbort`), `should_stop()` is polled before every step, and its
    label is the success. Ctrl-C during the episode stops it before the next step and the
    label is still asked; a second Ctrl-C ends the run (KeyboardInterrupt). `operator` is
    not used in simulated episodes, whose success the env judges.

    Args:
        env: The env to run in (`dexdash.env.make_env`, or `env_from_checkpoint`).
        policy: The policy, bound to `env`.
        horizon: The most steps the episode may take.
        seed: The seed of the env's reset and of the policy's noise.
        index: The episode's index (the operator's prompts name it).
        operator: Confirms, stops and labels a real-robot episode.
        sinks: Receive the env at frame times (a video writer, say).
        video_skip: Steps between two frames given to `sinks`.
        record_obs: Keep the observations in the trajectory.
        rate_hz: Pace the loop to this many steps per second; None: as fast as it goes.
        hooks: `EpisodeHook`s told of the reset, of each step and of the end.

    Returns:
        The episode's stats (`EpisodeStats`: success, return, steps, latency, the error of a
        failed step) and its trajectory. A rollout exception (a type in
        `env.rollout_exceptions`) ends the episode, counted, with its traceback in
        `stats.error`; any other exception propagates.

    Raises:
        ValueError: A bad argument (`horizon` < 1, ...) or a real-robot env without an
            `operator`.
        OperatorAbort: The operator declined to start the episode.

    Example:
        ```python
        from dexdash import env_from_checkpoint, policy_from_checkpoint, run_episode
        from dexdash.policy import bind_policy

        policy, info = policy_from_checkpoint("model.pth", device="cpu")
        env, _ = env_from_checkpoint(ckpt_path="model.pth")
        episode = run_episode(env, bind_policy(policy, env), horizon=200, seed=0)
        print(episode.stats.success, len(episode.trajectory))
        ```
    """
    _check_args(horizon, seed, index, video_skip, rate_hz)
    loop = _Loop(
        env=env,
        policy=policy,
        horizon=horizon,
        sinks=tuple(sinks),
        video_skip=video_skip,
        record_obs=record_obs,
        period_s=None if rate_hz is None else 1.0 / rate_hz,
        hooks=tuple(hooks),
    )
    if not env.real:
        run = loop.run(seed, None)
        success, label_source = run.success, LABEL_AUTO
    else:
        if operator is None:
            raise ValueError(
                f"{env!r} is a real-robot env: its episodes need an operator to confirm "
                "each start, stop early and label success (pass operator=StdinOperator(), "
                "a ScriptedOperator, or run it through the server)"
            )
        if not operator.confirm_ready(index):
            raise OperatorAbort(f"the operator declined to start episode {index}")
        with SigintStop() as ctrl_c:

            def should_stop() -> bool:
                return ctrl_c.pressed or bool(operator.should_stop())

            run = loop.run(seed, should_stop)
        success, label_source = bool(operator.label_success(index)), LABEL_OPERATOR

    return episode_result(run, index=index, seed=seed, success=success, label_source=label_source)


def server_times(policy: Any, row: int) -> tuple[float, ...]:
    """A policy server's times of row `row`'s replies since it was last asked; () for a
    policy that is not a server's (or a server that sends no timing)."""
    take = getattr(policy, "take_server_seconds", None)
    return tuple(take(row)) if take is not None else ()


def episode_result(
    run: _Rollout, *, index: int, seed: int, success: bool, label_source: str
) -> EpisodeResult:
    """The result of episode `index` from what its loop recorded."""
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
    )
    return EpisodeResult(stats=stats, trajectory=run.trajectory, sim_s=run.sim_s)


class EpisodeRecorder:
    """What one episode's loop records, step by step, and the trajectory it makes: the
    serial loop here and the lockstep rows of `dexdash.rollout.batch` share it."""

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
        latency_s: float,
        sim_s: float,
        server_s: tuple[float, ...] = (),
    ) -> None:
        """One completed step: the state before `action`, the reward after it (and the
        policy server's times of the replies it took, if any)."""
        self.sim_s += sim_s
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
    ) -> _Rollout:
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
        return _Rollout(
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


@dataclass(frozen=True, eq=False)
class _Loop:
    """The step loop of one episode, configured once by `run_episode`."""

    env: Env
    policy: Policy
    horizon: int
    sinks: Sequence[FrameSink]
    video_skip: int
    record_obs: bool
    period_s: float | None
    hooks: tuple[EpisodeHook, ...]

    def run(self, seed: int, should_stop: Callable[[], bool] | None) -> _Rollout:
        env = self.env
        t_start = time.perf_counter()
        env.seed(seed)
        obs = env.reset()
        initial_state = env.get_state()
        self.policy.start_episode(seeds=[seed])
        server_times(self.policy, 0)  # a server's times before this episode are not its
        try:
            for hook in self.hooks:
                hook.after_reset(env)
                hook.after_observation(env, 0, obs)
            for sink in self.sinks:
                sink.on_frame(env, 0)
            return self._steps(obs, initial_state, should_stop, t_start)
        finally:
            for hook in self.hooks:
                hook.after_episode(env)

    @property
    def _rollout_exceptions(self) -> tuple[type[Exception], ...]:
        """What ends an episode as a rollout exception: the env's, and a policy's that could
        not act (a policy server's bad reply, error or lost connection)."""
        return (*self.env.rollout_exceptions, PolicyError)

    def _steps(
        self,
        obs: Observation,
        initial_state: dict[str, Any],
        should_stop: Callable[[], bool] | None,
        t_start: float,
    ) -> _Rollout:
        env, policy, hooks, sinks = self.env, self.policy, self.hooks, self.sinks
        perf_counter = time.perf_counter
        recorder = EpisodeRecorder(initial_state, record_obs=self.record_obs, t_start=t_start)
        success = False
        stopped_early = False
        error: str | None = None
        t_loop = t_last = deadline = perf_counter()
        try:
            for step in range(self.horizon):
                if should_stop is not None and should_stop():
                    stopped_early = True
                    break
                for hook in hooks:
                    hook.before_step(env, step)
                state = np.asarray(env.get_state()["states"], dtype=np.float64)
                t0 = perf_counter()
                action = policy(obs)
                t1 = perf_counter()
                next_obs, reward, done, info = env.step(action)
                recorder.record(
                    state, action, reward, obs, next_obs, latency_s=t1 - t0,
                    sim_s=perf_counter() - t1, server_s=server_times(policy, 0),
                )  # fmt: skip
                n_done = step + 1
                for hook in hooks:
                    hook.after_step(env, step, float(reward), info)
                    hook.after_observation(env, n_done, next_obs)
                if sinks and n_done % self.video_skip == 0:
                    for sink in sinks:
                        sink.on_frame(env, n_done)
                if self.period_s is not None:
                    deadline += self.period_s
                    delay_s = deadline - perf_counter()
                    if delay_s > 0:
                        time.sleep(delay_s)
                    else:
                        deadline = perf_counter()
                t_last = perf_counter()
                success = bool(env.is_success()["task"])
                if done or success:
                    break
                obs = next_obs
        except self._rollout_exceptions:
            error = traceback.format_exc()
        t_end = perf_counter()
        return recorder.finish(
            obs, success=success, stopped_early=stopped_early, error=error, t_end=t_end,
            loop_s=t_last - t_loop,
        )  # fmt: skip


def _stack(seq: list[Observation], like: Observation) -> dict[str, np.ndarray]:
    """Per-key stacks of `seq`; empty (0, ...) arrays shaped like `like` when no step ran."""
    if seq:
        return {k: np.stack([np.asarray(o[k]) for o in seq]) for k in seq[0]}
    return {k: np.zeros((0, *np.shape(v)), dtype=np.asarray(v).dtype) for k, v in like.items()}
