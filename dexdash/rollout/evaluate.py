"""`evaluate(agent, ...) -> EvalResult`: what robomimic's `run_trained_agent.py` does.

Load the agent, rebuild its env from the checkpoint's `env_metadata` (`env` overrides the
name, `env_kwargs` the kwargs), check the policy's observation keys against the env, then
run `n_rollouts` episodes (episode `i` seeded with `derive_seed(seed, i)`), `workers` at a
time (this process and `workers - 1` spawned ones, `dexdash.rollout.parallel`), and write what
was asked for:

- `video_path`: one MP4 of every episode in index order; `per_episode_video`: one per
  episode (`episode_{i:04d}.mp4`);
- `dataset_path`: a robomimic HDF5 file, `demo_i` for episode `i` written in index order
  whatever order the episodes finish in, flushed after each one (an interrupted run keeps
  what finished); real-robot episodes too, with the operator's label;
- `json_path`: the aggregated stats; `error_path`: the traceback if the run fails (the
  exception is raised again).

With `hz`, no episode is run: the policy's action rate is measured and compared with it.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError, SpecError
from dexdash.io.hdf5 import DatasetWriter
from dexdash.io.video import VideoWriter
from dexdash.policy.base import CheckpointInfo
from dexdash.rollout.operator import Operator, OperatorAbort
from dexdash.rollout.parallel import (
    EPISODE_TORCH_THREADS,
    EpisodeJob,
    EpisodeOutcome,
    EpisodePool,
    LiveView,
    StepClock,
    VideoSettings,
    WorkerSetup,
    load_agent_policy,
    run_indexed_episode,
    torch_threads,
)
from dexdash.rollout.rate import RateResult
from dexdash.rollout.runner import EpisodeStats
from dexdash.rollout.stats import aggregate
from dexdash.spec import DEFAULT_CAMERA_NAMES, DEFAULT_CAMERA_SIZE, DEFAULT_N_ROLLOUTS, EvalSpec

__all__ = ["EvalResult", "EvalTiming", "evaluate", "evaluate_spec"]

# `hz`: the number of policy calls timed, at most (fewer when the horizon is shorter).
RATE_STEPS = 200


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
    `seed` is the base seed used (drawn when none was given), `horizon` the steps allowed
    per episode, `env_args` the env's `serialize()`. `ended_by_operator` is True when the
    operator declined an episode and the run ended before `n_rollouts`.
    """

    stats: dict[str, Any]
    episodes: tuple[EpisodeStats, ...]
    info: CheckpointInfo
    spec: EvalSpec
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


def evaluate(
    agent: str | os.PathLike,
    *,
    n_rollouts: int = DEFAULT_N_ROLLOUTS,
    horizon: int | None = None,
    env: str | None = None,
    env_kwargs: dict[str, Any] | str | None = None,
    video_path: str | os.PathLike | None = None,
    video_skip: int = 5,
    camera_names: tuple[str, ...] | list[str] = DEFAULT_CAMERA_NAMES,
    camera_height: int = DEFAULT_CAMERA_SIZE,
    camera_width: int = DEFAULT_CAMERA_SIZE,
    dataset_path: str | os.PathLike | None = None,
    dataset_obs: bool = False,
    seed: int | None = 0,
    json_path: str | os.PathLike | None = None,
    error_path: str | os.PathLike | None = None,
    hz: float | None = None,
    dp_eval_steps: int | None = None,
    workers: int = 1,
    fps: float = 20.0,
    per_episode_video: str | os.PathLike | None = None,
    operator: Operator | None = None,
    trust_checkpoint: bool = False,
    robot: str | None = None,
    progress: bool = True,
) -> EvalResult:
    """Evaluate `agent` with the options of `dexdash eval` (see `dexdash.spec.EvalSpec`).

    `seed` defaults to 0 here, so a notebook call is reproducible; robomimic's (and the
    CLI's) default is None, for which a fresh base seed is drawn and reported in
    `EvalResult.seed`. `operator` answers the prompts of real-robot episodes
    (`env_kwargs={"real": True}`, or `robot="HOST:PORT"` for a robot agent); `progress`
    shows a tqdm bar.
    """
    try:
        spec = EvalSpec(
            agent=agent,
            n_rollouts=n_rollouts,
            horizon=horizon,
            env=env,
            env_kwargs=env_kwargs,
            video_path=video_path,
            video_skip=video_skip,
            camera_names=tuple(camera_names),
            camera_height=camera_height,
            camera_width=camera_width,
            dataset_path=dataset_path,
            dataset_obs=dataset_obs,
            seed=seed,
            json_path=json_path,
            error_path=error_path,
            hz=hz,
            dp_eval_steps=dp_eval_steps,
            workers=workers,
            fps=fps,
            per_episode_video=per_episode_video,
            trust_checkpoint=trust_checkpoint,
            robot=robot,
        )
    except SpecError:
        if isinstance(error_path, str | os.PathLike) and os.fspath(error_path):
            _write_traceback(Path(error_path))
        raise
    return evaluate_spec(spec, operator=operator, progress=progress)


def resolve_env_args(spec: EvalSpec, info: Any) -> dict[str, Any]:
    """The env args of a run: the agent's `env_metadata`, with `--env` replacing the task,
    `--env_kwargs` updating its kwargs and `--robot` adding the robot agent's address (a
    SpecError when no task is known)."""
    from dexdash.sim.constants import DEXDASH_ENV_TYPE
    from dexdash.sim.scene import TASKS

    meta = info.env_metadata
    if meta is None:
        if spec.env is None:
            raise SpecError(
                f"--env: agent {info.source!r} does not say which env it acts in; give --env "
                f"(valid: {', '.join(TASKS)})"
            )
        meta = {"env_name": spec.env, "type": DEXDASH_ENV_TYPE, "env_kwargs": {}}
    env_args = {
        "env_name": meta["env_name"] if spec.env is None else spec.env,
        "type": meta.get("type", DEXDASH_ENV_TYPE),
        "env_kwargs": {**(meta.get("env_kwargs") or {}), **spec.env_kwargs},
    }
    if spec.robot is not None:  # the agent there is the env (dexdash.robot.RealBimanualEnv)
        env_args["env_kwargs"].update(robot=spec.robot, real=True)
    if env_args["env_name"] not in TASKS:
        raise SpecError(
            f"--env: the agent's env {env_args['env_name']!r} is not a dexdash task; "
            f"valid: {', '.join(TASKS)}"
        )
    return env_args


def evaluate_spec(
    spec: EvalSpec,
    *,
    operator: Operator | None = None,
    make_operator: Callable[[], Operator] | None = None,
    progress: bool = True,
) -> EvalResult:
    """`evaluate` for a built `EvalSpec` (what `dexdash eval` calls).

    `make_operator` builds the operator only if the env turns out to be a real robot (and
    no `operator` was given): the CLI's terminal operator fails without a terminal, which
    must not stop simulated runs.
    """
    try:
        return _Evaluation(
            spec, operator=operator, make_operator=make_operator, progress=progress
        ).run()
    except (Exception, KeyboardInterrupt):
        if spec.error_path is not None:
            _write_traceback(spec.error_path)
        raise


def _write_traceback(path: Path) -> None:
    try:
        path.write_text(traceback.format_exc())
    except OSError as exc:  # the original failure matters more; say why this one failed
        warnings.warn(f"could not write the traceback to {path}: {exc}", stacklevel=3)


# What a `render` run's episodes are called in the viewer (episode i of "eval").
RENDER_RUN_NAME = "eval"


def _fresh_seed() -> int:
    return secrets.randbits(31)


class _Evaluation:
    """One run of `evaluate_spec`: the loaded agent, its env and the open output files."""

    def __init__(
        self,
        spec: EvalSpec,
        *,
        operator: Operator | None,
        make_operator: Callable[[], Operator] | None,
        progress: bool,
    ) -> None:
        self.spec = spec
        self.operator = operator
        self.make_operator = make_operator
        self.progress = progress
        self.t_start = time.perf_counter()
        self.live: LiveView | None = None  # set by a `render` run
        self.pool: EpisodePool | None = None  # the workers of a `workers > 1` run

    # -- setup ----------------------------------------------------------------------------

    def _load(self) -> tuple[Any, Any]:
        """The policy (built once) and its info; `check_agent` before dp_eval_steps is used."""
        spec = self.spec
        policy, info = load_agent_policy(
            spec.agent,
            dp_eval_steps=None,
            trust_checkpoint=spec.trust_checkpoint,
            progress=self.progress,
        )
        spec.check_agent(info)
        if spec.dp_eval_steps is not None:
            from dexdash.policy.checkpoint import load_checkpoint
            from dexdash.policy.loader import build_policy

            ckpt = load_checkpoint(info.path, trust_checkpoint=spec.trust_checkpoint)
            policy = build_policy(ckpt, dp_eval_steps=spec.dp_eval_steps)
        return policy, info

    def _env_args(self, info: Any) -> dict[str, Any]:
        return resolve_env_args(self.spec, info)

    def _make_env(self, env_args: dict[str, Any]) -> Any:
        from dexdash.env import make_env_from_args

        try:
            return make_env_from_args(env_args)
        except DexdashError:
            raise
        except (TypeError, ValueError) as exc:
            raise SpecError(
                f"cannot build env {env_args['env_name']!r} with kwargs "
                f"{json.dumps(env_args['env_kwargs'])}: {exc}"
            ) from exc

    def _check_env(self, env: Any, info: Any) -> None:
        from dexdash.policy.base import validate_for_env

        if env.real and self.operator is None and self.make_operator is not None:
            self.operator = self.make_operator()
        if env.real and self.operator is None:
            raise DexdashError(
                "a real-robot run needs an operator to confirm each episode, stop it and "
                "label its success: pass operator= (StdinOperator, ScriptedOperator) or "
                "run it from a terminal or through the server"
            )
        trained = None if info.env_metadata is None else info.env_metadata["env_name"]
        asked = self.spec.env
        mismatch = env.real and asked is not None and trained is not None and trained != asked
        if mismatch and not self.operator.confirm_env_mismatch(asked, trained):
            raise OperatorAbort(
                f"the operator stopped the run: the checkpoint was trained for env "
                f"{trained!r}, not {asked!r}"
            )
        validate_for_env(info, env.get_observation())

    # -- the run --------------------------------------------------------------------------

    def run(self) -> EvalResult:
        """The run; with `render`, a live viewer shows its episodes while they run and,
        with a dataset file, replays them afterwards."""
        if not self.spec.render:
            return self._run()
        from dexdash.viz import Viewer

        self.spec.check_outputs()
        viewer = Viewer(port=self.spec.viser_port).start()
        print(f"dexdash: live viewer at {viewer.url}", file=sys.stderr)
        self.live = LiveView(viewer.channel_address, run_name=RENDER_RUN_NAME)
        try:
            result = self._run()
            if result.dataset_path is not None:
                for stats in result.episodes:
                    viewer.add_recording(
                        RENDER_RUN_NAME,
                        stats.index,
                        result.dataset_path,
                        demo=f"demo_{stats.index}",
                    )
            if sys.stdin is not None and sys.stdin.isatty():
                with contextlib.suppress(KeyboardInterrupt, EOFError):
                    input(f"dexdash: the viewer at {viewer.url} stays open; press Enter to quit ")
            return result
        finally:
            viewer.stop()

    def _run(self) -> EvalResult:
        spec = self.spec
        spec.check_outputs()
        seed = spec.seed if spec.seed is not None else _fresh_seed()
        self.pool = self._prestart_pool()
        try:
            return self._load_and_run(seed)
        finally:
            if self.pool is not None:
                self.pool.close()

    def _prestart_pool(self) -> EpisodePool | None:
        """The workers of a `workers > 1` run, started before this process loads its agent
        so that their start-up (an interpreter, torch) runs beside that loading; None when
        the run will not use them (one worker, `hz`, a real robot)."""
        spec = self.spec
        n_workers = min(spec.workers, spec.n_rollouts)
        if n_workers < 2 or spec.hz is not None or spec.real_requested:
            return None
        return EpisodePool(n_workers - 1, agent=spec.agent, dp_eval_steps=spec.dp_eval_steps)

    def _load_and_run(self, seed: int) -> EvalResult:
        from dexdash.policy.base import bind_policy

        spec = self.spec
        policy, info = self._load()
        env_args = self._env_args(info)
        env = self._make_env(env_args)
        try:
            self._check_env(env, info)
            horizon = spec.horizon or info.horizon or env.task.default_horizon
            policy = bind_policy(policy, env)
            base = {
                "info": info,
                "spec": spec,
                "seed": seed,
                "horizon": horizon,
                "env_args": env.serialize(),
            }
            with torch_threads(EPISODE_TORCH_THREADS):
                if spec.hz is not None:
                    return self._measure_rate(env, policy, **base)
                return self._rollouts(env, policy, **base)
        finally:
            env.close()

    def _measure_rate(self, env: Any, policy: Any, **base: Any) -> EvalResult:
        from dexdash.rollout.rate import measure_action_rate

        spec = self.spec
        rate = measure_action_rate(
            env,
            policy,
            n_steps=min(base["horizon"], RATE_STEPS),
            threshold_hz=spec.hz,
            seed=_first_seed(base["seed"]),
        )
        stats = {
            "Action_Rate_Hz": rate.rate_hz,
            "Threshold_Hz": rate.threshold_hz,
            "Below_Threshold": rate.below_threshold,
            "Policy_Latency_Mean_s": rate.latency_mean_s,
            "Policy_Latency_P95_s": rate.latency_p95_s,
            "Num_Steps": rate.n_steps,
        }
        if spec.json_path is not None:
            _write_json(spec.json_path, stats)
        wall_s = time.perf_counter() - self.t_start
        timing = EvalTiming(
            wall_s=wall_s, sim_s=0.0, policy_s=rate.n_steps / rate.rate_hz, workers=1
        )
        return EvalResult(
            stats=stats, episodes=(), json_path=spec.json_path, rate=rate, timing=timing, **base
        )

    def _rollouts(self, env: Any, policy: Any, **base: Any) -> EvalResult:
        spec = self.spec
        n_workers = min(spec.workers, spec.n_rollouts)
        if env.real and n_workers > 1:
            warnings.warn(
                f"--workers {spec.workers}: a real robot runs one episode at a time, in order; "
                "using 1 worker",
                stacklevel=4,
            )
            n_workers = 1
        if n_workers == 1 and self.pool is not None:  # the checkpoint's env is a real robot
            self.pool.close()
            self.pool = None
        job = EpisodeJob(
            base_seed=base["seed"],
            horizon=base["horizon"],
            video_skip=spec.video_skip,
            record_obs=spec.dataset_obs and spec.dataset_path is not None,
            video=self._video_settings(in_process=n_workers == 1),
            live=self.live,
        )
        writer = _Outputs(spec, base["env_args"], n_workers=n_workers)
        episodes: list[EpisodeStats] = []
        robot_timings: dict[int, Any] = {}  # a real robot's figures (RealBimanualEnv)
        sim_s = policy_s = 0.0
        local_episodes = 0
        ended_by_operator = False
        bar = _progress_bar(spec, enabled=self.progress)
        try:
            if n_workers == 1:
                outcomes = self._in_process(env, policy, job, writer.video_writers())
            else:
                outcomes = self._in_pool(env, policy, base, job, n_workers)
            try:
                for outcome in outcomes:
                    stats = outcome.result.stats
                    episodes.append(stats)
                    if hasattr(env, "episode_timing"):  # one worker: env ran this episode
                        robot_timings[stats.index] = env.episode_timing()
                    sim_s += outcome.sim_s
                    policy_s += outcome.policy_s
                    local_episodes += outcome.worker_pid == os.getpid()
                    writer.add(outcome)
                    n_success = sum(s.success for s in episodes)
                    bar.update(1)
                    bar.set_postfix(success=f"{n_success}/{len(episodes)}")
            except OperatorAbort as exc:
                if not episodes:
                    raise
                warnings.warn(
                    f"{exc}; ending the run after {len(episodes)} of {spec.n_rollouts} episodes",
                    stacklevel=4,
                )
                ended_by_operator = True
        finally:
            bar.close()
            writer.close()
        stats = aggregate(episodes)
        if robot_timings:
            from dexdash.robot.episode_timing import with_robot_stats

            stats = with_robot_stats(stats, robot_timings)
        if spec.json_path is not None:
            _write_json(spec.json_path, stats)
        timing = EvalTiming(
            wall_s=time.perf_counter() - self.t_start,
            sim_s=sim_s,
            policy_s=policy_s,
            workers=n_workers,
            local_episodes=local_episodes,
        )
        return EvalResult(
            stats=stats,
            episodes=tuple(sorted(episodes, key=lambda s: s.index)),
            video_path=spec.video_path,
            episode_videos=writer.episode_videos,
            dataset_path=spec.dataset_path,
            json_path=spec.json_path,
            timing=timing,
            ended_by_operator=ended_by_operator,
            **base,
        )

    def _video_settings(self, *, in_process: bool) -> VideoSettings | None:
        spec = self.spec
        if not spec.writes_video:
            return None
        if spec.per_episode_video is not None:
            spec.per_episode_video.mkdir(parents=True, exist_ok=True)
        return VideoSettings(
            camera_names=spec.camera_names,
            height=spec.camera_height,
            width=spec.camera_width,
            fps=spec.fps,
            per_episode_dir=(
                None if spec.per_episode_video is None else os.fspath(spec.per_episode_video)
            ),
            # In this process frames go straight into the open --video_path writer.
            keep_frames=spec.video_path is not None and not in_process,
        )

    def _in_process(
        self, env: Any, policy: Any, job: EpisodeJob, writers: tuple[VideoWriter, ...]
    ) -> Iterator[EpisodeOutcome]:
        clock = StepClock(env)
        for index in range(self.spec.n_rollouts):
            yield run_indexed_episode(
                env, policy, index, job, clock=clock, operator=self.operator, writers=writers
            )

    def _in_pool(
        self, env: Any, policy: Any, base: dict[str, Any], job: EpisodeJob, n_workers: int
    ) -> Iterator[EpisodeOutcome]:
        spec = self.spec
        setup = WorkerSetup(
            agent=spec.agent,
            env_args=base["env_args"],
            dp_eval_steps=spec.dp_eval_steps,
            trust_checkpoint=spec.trust_checkpoint,
            torch_threads=EPISODE_TORCH_THREADS,
            job=job,
        )
        clock = StepClock(env)

        def local(index: int) -> EpisodeOutcome:
            # Frames are kept (job.video.keep_frames) and written in index order like a
            # worker's; episode videos are written here.
            return run_indexed_episode(env, policy, index, job, clock=clock)

        # This process runs episodes too: the pool has n_workers - 1 (see rollout/parallel.py),
        # started by _run. It is closed here, so that the run's wall time includes that.
        pool = self.pool
        assert pool is not None and pool.n_workers == n_workers - 1
        with pool:
            pool.start(setup)
            yield from pool.run(list(range(spec.n_rollouts)), local=local)


def _first_seed(base_seed: int) -> int:
    """The seed of episode 0 (what `--hz` resets the env with)."""
    from dexdash.seeding import derive_seed

    return derive_seed(base_seed, 0)


def _progress_bar(spec: EvalSpec, *, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=spec.n_rollouts,
        desc=f"eval {Path(spec.agent).name if os.sep in spec.agent else spec.agent}",
        unit="episode",
        disable=not enabled,
        dynamic_ncols=True,
    )


def _write_json(path: Path, stats: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(stats, indent=4) + "\n")
    os.replace(tmp, path)


class _Outputs:
    """The run's files: HDF5 demos and the combined video in index order, episode videos.

    Outcomes may arrive in any order; they are buffered until every lower index has been
    written, so `demo_i` is episode `i` and the file is valid after every written episode.
    """

    def __init__(self, spec: EvalSpec, env_args: dict[str, Any], *, n_workers: int) -> None:
        self.spec = spec
        self._next = 0
        self._pending: dict[int, EpisodeOutcome] = {}
        self._episode_videos: list[tuple[int, Path]] = []
        self._dataset: DatasetWriter | None = None
        self._video: VideoWriter | None = None
        self._streamed_video = n_workers == 1
        try:
            if spec.dataset_path is not None:
                # As run_trained_agent.py does, an existing rollout file is replaced.
                self._dataset = DatasetWriter(spec.dataset_path, env_args=env_args, overwrite=True)
            if spec.video_path is not None:
                self._video = VideoWriter(spec.video_path, fps=spec.fps)
        except BaseException:
            self.close()
            raise

    def video_writers(self) -> tuple[VideoWriter, ...]:
        """The open combined-video writer, for episodes that run in this process."""
        return () if self._video is None else (self._video,)

    @property
    def episode_videos(self) -> tuple[Path, ...]:
        return tuple(p for _, p in sorted(self._episode_videos))

    def add(self, outcome: EpisodeOutcome) -> None:
        index = outcome.result.stats.index
        if outcome.episode_video is not None:
            self._episode_videos.append((index, Path(outcome.episode_video)))
        self._pending[index] = outcome
        while self._next in self._pending:
            self._write(self._pending.pop(self._next))
            self._next += 1

    def _write(self, outcome: EpisodeOutcome) -> None:
        stats = outcome.result.stats
        if self._video is not None and not self._streamed_video:
            self._video.extend(outcome.frames)
        if self._dataset is not None:
            attrs = stats.hdf5_attrs()
            self._dataset.write_episode(
                stats.index, outcome.result.trajectory.to_episode_data(attrs)
            )

    def close(self) -> None:
        for closable in (self._dataset, self._video):
            if closable is not None:
                closable.close()
