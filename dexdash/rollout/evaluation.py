"""One run of `dexdash.evaluate` (`evaluate_spec`): `_Evaluation` loads the agent, plans the
run, opens its env(s) and outputs, and runs its episodes with `run_plan` in this process and,
with `workers` > 1, in the pool's processes (`dexdash.jobs.eval_pool`: the server's
supervised local processes, fed from this process)."""

from __future__ import annotations

import contextlib
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dexdash.errors import DexdashError
from dexdash.policy.base import Policy
from dexdash.rollout.averages import aggregate
from dexdash.rollout.batch import sim_threads_for
from dexdash.rollout.eval_result import EvalResult, EvalTiming
from dexdash.rollout.local_runner import RUN_NAME, LiveView, LocalRunner, RunContext
from dexdash.rollout.operator import Operator, OperatorAbort
from dexdash.rollout.outputs import EvalOutputs, write_json
from dexdash.rollout.plan import RunPlan, plan_run
from dexdash.rollout.planned import (
    EPISODE_TORCH_THREADS,
    EpisodeOutcome,
    bind_to_envs,
    plan_lanes,
    torch_threads,
)
from dexdash.rollout.results import EpisodeStats
from dexdash.spec import EvalSpec
from dexdash.stats.early_stop import RunMonitor

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.jobs.eval_pool import EvalPool
    from dexdash.viz.feed import EpisodeFeed

# `hz`: the number of policy calls timed, at most (fewer when the horizon is shorter).
RATE_STEPS = 200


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
        self.feed: EpisodeFeed | None = None  # this process's viewer feed (`render`)
        self.pool: EvalPool | None = None  # the workers of a `workers > 1` run
        self._lanes = 1  # this process's batch lanes (`dexdash.rollout.lanes`)
        # The early-stopping rule, checked (a versus rule needs a server) before anything runs.
        self.monitor = (
            None if spec.early_stop is None else RunMonitor(spec.early_stop, spec.n_rollouts)
        )

    def run(self) -> EvalResult:
        """The run; with `render`, a live viewer shows its episodes while they run and,
        with a dataset file, replays them afterwards."""
        if not self.spec.render:
            return self._run()
        from dexdash.viz import EpisodeFeed, Viewer

        self.spec.check_outputs()
        viewer = Viewer(port=self.spec.viser_port).start()
        print(f"dexdash: live viewer at {viewer.url}", file=sys.stderr)
        self.live = LiveView(viewer.channel_address, run_name=RUN_NAME)
        self.feed = EpisodeFeed(viewer.channel_address, worker=f"pid {os.getpid()}")
        try:
            result = self._run()
            if result.dataset_path is not None:
                for stats in result.episodes:
                    viewer.add_recording(
                        RUN_NAME,
                        stats.index,
                        result.dataset_path,
                        demo=f"demo_{stats.index}",
                    )
            if sys.stdin is not None and sys.stdin.isatty():
                with contextlib.suppress(KeyboardInterrupt, EOFError):
                    input(f"dexdash: the viewer at {viewer.url} stays open; press Enter to quit ")
            return result
        finally:
            self.feed.close()
            viewer.stop()

    def _run(self) -> EvalResult:
        self.spec.check_outputs()
        self.pool = self._prestart_pool()
        try:
            return self._load_and_run()
        finally:
            if self.pool is not None:
                self.pool.close()

    def _prestart_pool(self) -> EvalPool | None:
        """The workers of a `workers > 1` run, started before this process loads its agent
        so that their start-up (an interpreter, torch) runs beside that loading; None when
        the run will not use them (one worker, `hz`, a real robot)."""
        spec = self.spec
        n_workers = min(spec.workers, spec.n_rollouts)
        if n_workers < 2 or spec.hz is not None or spec.real_requested:
            return None
        from dexdash.jobs.eval_pool import EvalPool

        pool = EvalPool(n_workers - 1, agent=spec.agent)
        pool.start()
        return pool

    def _load_and_run(self) -> EvalResult:
        from dexdash.policy.agents.loader import open_agent
        from dexdash.policy.agents.remote import RemoteOptions

        spec = self.spec
        opened = open_agent(
            spec.agent,
            trust_checkpoint=spec.trust_checkpoint,
            progress=self.progress,
            remote=RemoteOptions.of(spec),
        )
        plan = plan_run(spec, opened.info)
        policy = opened.policy(device=plan.device, dp_eval_steps=plan.dp_eval_steps)
        rows, share = self._rows(plan)
        lanes = 1 if spec.hz is not None else plan_lanes(
            plan, policy, rows=rows, episodes=share, sim_threads=self._sim_threads()
        )  # fmt: skip
        envs, policy = bind_to_envs(plan, opened.info, policy, rows=rows * lanes)
        self._lanes = lanes
        env = envs[0]
        try:
            self._check_operator(plan)
            base = {
                "info": opened.info,
                "spec": spec,
                "plan": plan,
                "seed": plan.seed,
                "horizon": plan.horizon,
                "env_args": env.serialize(),
            }
            with torch_threads(EPISODE_TORCH_THREADS):
                if spec.hz is not None:
                    return self._measure_rate(env, policy, base)
                return self._rollouts(envs, policy, plan, base)
        finally:
            for each in envs:
                each.close()

    def _rows(self, plan: RunPlan) -> tuple[int, int]:
        """The batch rows of each process, `plan.batch_size` but no more than its share of
        the episodes (an env per row is built whether or not it gets one), and that share."""
        n_processes = 1 if self.pool is None else self.pool.n_workers + 1
        share = -(-plan.n_rollouts // n_processes)
        return max(1, min(plan.batch_size, share)), share

    def _check_operator(self, plan: RunPlan) -> None:
        """A real robot's run has an operator, who confirms a checkpoint of another env."""
        if not plan.real:
            return
        if self.operator is None and self.make_operator is not None:
            self.operator = self.make_operator()
        if self.operator is None:
            raise DexdashError(
                "a real-robot run needs an operator to confirm each episode, stop it and "
                "label its success: pass operator= (StdinOperator, ScriptedOperator) or "
                "run it from a terminal or through the server"
            )
        mismatch = plan.env_mismatch
        if mismatch is not None and not self.operator.confirm_env_mismatch(*mismatch):
            asked, trained = mismatch
            raise OperatorAbort(
                f"the operator stopped the run: the checkpoint was trained for env "
                f"{trained!r}, not {asked!r}"
            )

    def _measure_rate(self, env: Env, policy: Policy, base: dict[str, Any]) -> EvalResult:
        from dexdash.rollout.rate import measure_action_rate

        spec = self.spec
        plan: RunPlan = base["plan"]
        rate = measure_action_rate(
            env,
            policy,
            n_steps=min(plan.horizon, RATE_STEPS),
            threshold_hz=spec.hz,
            seed=plan.episode_seed(0),
        )
        stats = rate.stats()
        if spec.json_path is not None:
            write_json(spec.json_path, stats)
        wall_s = time.perf_counter() - self.t_start
        timing = EvalTiming(
            wall_s=wall_s, sim_s=0.0, policy_s=rate.n_steps / rate.rate_hz, workers=1
        )
        return EvalResult(
            stats=stats, episodes=(), json_path=spec.json_path, rate=rate, timing=timing, **base
        )

    def _rollouts(
        self, envs: list[Env], policy: Policy, plan: RunPlan, base: dict[str, Any]
    ) -> EvalResult:
        spec = self.spec
        n_workers = min(spec.workers, spec.n_rollouts)
        if plan.real and n_workers > 1:
            warnings.warn(
                f"--workers {spec.workers}: a real robot runs one episode at a time, in order; "
                "using 1 worker",
                stacklevel=4,
            )
            n_workers = 1
        if n_workers == 1 and self.pool is not None:  # the checkpoint's env is a real robot
            self.pool.close()
            self.pool = None
        outputs = EvalOutputs(spec, base["env_args"], n_workers=n_workers, batch_size=len(envs))
        episodes: list[EpisodeStats] = []
        robot_timings: dict[int, Any] = {}  # a real robot's figures (RealBimanualEnv)
        sim_s = policy_s = 0.0
        local_episodes = 0
        ended_by_operator = False
        bar = _progress_bar(spec, enabled=self.progress)
        monitor = self.monitor
        try:
            if n_workers == 1:
                indices = iter(range(spec.n_rollouts)) if monitor is None else monitor.indices()
                outcomes = self._local(envs, policy, plan, outputs, indices)
            else:
                outcomes = self._in_pool(
                    envs, policy, plan, outputs, stop=None if monitor is None else monitor.decided
                )
            try:
                for outcome in outcomes:
                    stats = outcome.result.stats
                    episodes.append(stats)
                    if outcome.timing is not None:
                        robot_timings[stats.index] = outcome.timing
                    sim_s += outcome.sim_s
                    policy_s += outcome.policy_s
                    local_episodes += outcome.worker_pid == os.getpid()
                    outputs.add(outcome)
                    if monitor is not None:
                        monitor.add(stats.index, stats.success)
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
            outputs.close()
        aggregated = aggregate(episodes)
        if plan.perturb:
            aggregated["Perturb"] = plan.perturb
        if monitor is not None:
            aggregated["Early_Stop"] = monitor.summary()
        if robot_timings:
            from dexdash.robot.episode_timing import with_robot_stats

            aggregated = with_robot_stats(aggregated, robot_timings)
        if spec.json_path is not None:
            write_json(spec.json_path, aggregated)
        timing = EvalTiming(
            wall_s=time.perf_counter() - self.t_start,
            sim_s=sim_s,
            policy_s=policy_s,
            workers=n_workers,
            local_episodes=local_episodes,
        )
        return EvalResult(
            stats=aggregated,
            episodes=tuple(sorted(episodes, key=lambda s: s.index)),
            video_path=spec.video_path,
            episode_videos=outputs.episode_videos,
            dataset_path=spec.dataset_path,
            json_path=spec.json_path,
            timing=timing,
            ended_by_operator=ended_by_operator,
            **base,
        )

    def _local(
        self,
        envs: list[Env],
        policy: Policy,
        plan: RunPlan,
        outputs: EvalOutputs,
        indices: Iterator[int],
    ) -> Iterator[EpisodeOutcome]:
        """The episodes `indices` in this process, on the runner of the server's local
        workers (`LocalRunner`: `run_plan`, in lockstep over `envs`)."""
        per_episode = self.spec.per_episode_video
        context = RunContext(
            RUN_NAME,
            video_dir=lambda: per_episode,
            feed=self.feed,
            sim_threads=self._sim_threads(),
            keep_frames=outputs.keep_frames,
            writers=outputs.video_writers(),
        )
        # The envs are ours to close.
        runner = LocalRunner(plan, context, loaded=(envs, policy, self._lanes))
        yield from runner.run(indices, operator=self.operator)

    def _sim_threads(self) -> int:
        """Each process's share of the cores for its batch's env steps."""
        return sim_threads_for(min(self.spec.workers, self.spec.n_rollouts))

    def _in_pool(
        self,
        envs: list[Env],
        policy: Policy,
        plan: RunPlan,
        outputs: EvalOutputs,
        *,
        stop: Callable[[], bool] | None = None,
    ) -> Iterator[EpisodeOutcome]:
        # This process runs episodes too: the pool has n_workers - 1 (dexdash.jobs.eval_pool),
        # started by _run. It is closed here, so that the run's wall time includes that.
        pool = self.pool
        assert pool is not None
        try:
            pool.load(
                plan,
                video_dir=self.spec.per_episode_video,
                keep_frames=outputs.keep_frames,
                live=self.live,
                rows=len(envs),
                sim_threads=self._sim_threads(),
            )
            yield from pool.run(
                list(range(self.spec.n_rollouts)),
                local=lambda indices: self._local(envs, policy, plan, outputs, indices),
                stop=stop,
            )
        finally:
            pool.close()


def _progress_bar(spec: EvalSpec, *, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=spec.n_rollouts,
        desc=f"eval {Path(spec.agent).name if os.sep in spec.agent else spec.agent}",
        unit="episode",
        disable=not enabled,
        dynamic_ncols=True,
    )
