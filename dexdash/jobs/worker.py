"""One worker of the job server: it claims episodes from the store, runs them, records them.

`Worker.run()` loops: `store.claim_next_episode(name)` (the store's claiming is the
scheduler: priority, then fair round-robin between jobs), load the job's env and policy
(kept for the job's next episodes: the last `MAX_CACHED_JOBS` jobs stay loaded, so two
interleaved jobs are not reloaded every episode), run the episode with
`dexdash.rollout.parallel.run_indexed_episode` (seed `derive_seed(job seed, index)`, the seed the
episode row holds), write its artifacts under `runs/<job_id>/`, then `complete_episode`.

What can go wrong, and where it ends up:

- a rollout exception (the env's `rollout_exceptions`): counted by `run_episode` itself; the
  episode completes with the error in its stats and an `errors/episode_NNNN.txt` file;
- the job's env or policy cannot be loaded (a bad checkpoint, obs keys the env lacks): the
  episode fails with the traceback and the job fails with the reason (no reload per episode);
- any other exception: that episode fails with its traceback (no retry), the job goes on;
- the job is cancelled: a check installed on `env.step` (the way `rollout.pool.StepClock`
  times it) asks `store.is_cancelled` before every control step and raises
  `EpisodeCancelled`, so the episode stops within one step; it is recorded as cancelled.
  The check sits on the env rather than the policy so that its ~20 us do not count as
  policy latency and a `ReplayPolicy` is still found (and positioned) by the runner;
- the worker must stop (`must_abandon`: the pool shuts down, or its parent died): the same
  check raises `EpisodeInterrupted` and the episode goes back to the queue.

Real-robot jobs (`env.real`) ask their operator through `dexdash.jobs.store_operator.StoreOperator`
(prompts in the store, answered over HTTP); the label and who gave it go into the episode's
row and HDF5 attributes. With a viewer address, the worker publishes the poses of every
episode it runs to the live viewer (`dexdash.viz.EpisodeFeed`: non-blocking, capped at
30 Hz).

`worker_main` is the spawned process around a `Worker` (see `dexdash.jobs.local_pool`).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import sys
import time
import traceback
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.jobs.store import EpisodeRow, StateError, Store, stats_to_json
from dexdash.jobs.store_operator import StoreOperator
from dexdash.robot.errors import RobotConnectionError
from dexdash.rollout.operator import OperatorAbort
from dexdash.seeding import derive_seed

__all__ = [
    "MAX_CACHED_JOBS",
    "STATS_NAME",
    "EpisodeCancelled",
    "EpisodeInterrupted",
    "JobSetup",
    "Worker",
    "episode_artifact_names",
    "job_stats",
    "load_agent",
    "worker_main",
    "write_job_stats",
]

MAX_CACHED_JOBS = 2
ROBOT_STATS_KEY = "robot"  # an episode's robot-agent timing figures in its stored stats
IDLE_POLL_S = 0.1
STATS_NAME = "stats.json"
_STATS_LOCK = ".stats.lock"


class EpisodeCancelled(DexdashError):
    """The episode's job was cancelled (or failed) while the episode ran."""


class EpisodeInterrupted(DexdashError):
    """The worker is stopping (pool shutdown, parent gone): the episode is re-queued."""


# --- what a job asks of a worker ---------------------------------------------------------


@dataclass(frozen=True)
class JobSetup:
    """What a worker needs to run a job's episodes, as resolved when the job was submitted.

    The job's stored spec holds these keys (next to the request's own fields): the agent
    string, the env's `env_args` (rebuilt with `make_env_from_args`), the steps per episode
    and the base seed (episode i runs with `derive_seed(seed, i)`).
    """

    agent: str
    env_args: dict[str, Any]
    horizon: int
    seed: int
    dp_eval_steps: int | None = None
    video: bool = False
    camera_names: tuple[str, ...] = ("agentview",)
    camera_height: int = 512
    camera_width: int = 512
    video_skip: int = 5
    fps: float = 20.0
    dataset_obs: bool = False
    # (the env asked for, the env the checkpoint was trained for) when a real-robot job's
    # differ: the operator confirms once before the first episode.
    env_mismatch: tuple[str, str] | None = None

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> JobSetup:
        """The setup stored in a job's spec (extra keys are the request's; ignored here)."""
        required = ["agent", "env_args", "horizon", "seed"]
        missing = [k for k in required if k not in spec]
        if missing:
            raise DexdashError(
                f"the job's spec lacks {', '.join(missing)}; it was not written by this "
                "server's POST /api/jobs"
            )
        values = {f.name: spec[f.name] for f in fields(cls) if f.name in spec}
        values["camera_names"] = tuple(values.get("camera_names", cls.camera_names))
        if values.get("env_mismatch") is not None:
            expected, got = values["env_mismatch"]
            values["env_mismatch"] = (str(expected), str(got))
        values["env_args"] = dict(values["env_args"])
        return cls(**values)

    def to_spec(self) -> dict[str, Any]:
        """The JSON-serialisable form stored in the job's spec."""
        spec = asdict(self)
        spec["camera_names"] = list(self.camera_names)
        if self.env_mismatch is not None:
            spec["env_mismatch"] = list(self.env_mismatch)
        return spec


def episode_artifact_names(index: int) -> dict[str, str]:
    """The names (paths relative to `runs/<job_id>/`) of episode `index`'s files."""
    stem = f"episode_{index:04d}"
    return {
        "hdf5": f"episodes/{stem}.hdf5",
        "video": f"videos/{stem}.mp4",
        "error": f"errors/{stem}.txt",
    }


# --- loading -----------------------------------------------------------------------------


def load_agent(agent: str, *, dp_eval_steps: int | None = None) -> tuple[Any, Any]:
    """The agent's policy and info, loaded safely (never `trust_checkpoint`).

    `dexdash.rollout.parallel.load_agent_policy`, with replay agents built directly as well: like
    the expert they need no torch, whose import costs seconds in every fresh worker.
    """
    from dexdash.policy.replay import REPLAY_PREFIX

    if agent.startswith(REPLAY_PREFIX) and agent != REPLAY_PREFIX and dp_eval_steps is None:
        from dexdash.policy.replay import ReplayPolicy

        replay = ReplayPolicy(agent[len(REPLAY_PREFIX) :])
        return replay, replay.info()
    from dexdash.rollout.parallel import load_agent_policy

    return load_agent_policy(
        agent, dp_eval_steps=dp_eval_steps, trust_checkpoint=False, progress=False
    )


@dataclass(eq=False)
class _LoadedJob:
    """A job's env and policy, as one worker keeps them between the job's episodes."""

    setup: JobSetup
    env: Any
    policy: Any
    clock: Any  # rollout.pool.StepClock
    episode_job: Any  # rollout.pool.EpisodeJob
    operator: Any = None  # a StoreOperator for real-robot jobs

    def close(self) -> None:
        self.env.close()


def _load_job(
    setup: JobSetup,
    job_dir: Path,
    stop_check: Callable[[], None],
    make_operator: Callable[[], Any],
) -> _LoadedJob:
    from dexdash.env import make_env_from_args
    from dexdash.policy.base import bind_policy
    from dexdash.rollout.parallel import EpisodeJob, StepClock, VideoSettings

    policy, info = load_agent(setup.agent, dp_eval_steps=setup.dp_eval_steps)
    if "torch" in sys.modules:  # oversubscribed cores make torch many times slower
        import torch

        torch.set_num_threads(1)
    env = make_env_from_args(setup.env_args)
    try:
        if info.obs_keys:  # the expert and replay read none (and need no torch import)
            from dexdash.policy.base import validate_for_env

            validate_for_env(info, env.get_observation())
        policy = bind_policy(policy, env)
        _install_stop_check(env, stop_check)
        clock = StepClock(env)
        operator = None
        if env.real:
            operator = make_operator()
            if setup.env_mismatch is not None and not operator.confirm_env_mismatch(
                *setup.env_mismatch
            ):
                expected, got = setup.env_mismatch
                raise OperatorAbort(
                    f"the operator stopped the job: the checkpoint was trained for env "
                    f"{got!r}, not {expected!r}"
                )
    except BaseException:
        env.close()
        raise
    video = None
    if setup.video:
        video_dir = job_dir / "videos"
        video_dir.mkdir(parents=True, exist_ok=True)
        video = VideoSettings(
            camera_names=setup.camera_names,
            height=setup.camera_height,
            width=setup.camera_width,
            fps=setup.fps,
            per_episode_dir=os.fspath(video_dir),
            keep_frames=False,
        )
    episode_job = EpisodeJob(
        base_seed=setup.seed,
        horizon=setup.horizon,
        video_skip=setup.video_skip,
        record_obs=setup.dataset_obs,
        video=video,
    )
    return _LoadedJob(setup, env, policy, clock, episode_job, operator)


def _install_stop_check(env: Any, check: Callable[[], None]) -> None:
    """Call `check()` before every `env.step` of this env instance (it raises to stop)."""
    step = env.step

    def checked_step(action: Any) -> Any:
        check()
        return step(action)

    env.step = checked_step


# --- artifacts ---------------------------------------------------------------------------


def _write_text(path: Path, text: str) -> None:
    """Write `text` to `path` atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def job_stats(store: Store, job_id: str) -> dict[str, Any] | None:
    """`dexdash.rollout.stats.aggregate` over the job's completed episodes (their verdicts),
    the format of `dexdash eval --json_path`, with a robot agent's timing figures when the
    episodes ran on one; None while none has completed."""
    from dexdash.rollout.stats import aggregate

    completed = store.episodes(job_id, status="completed")
    if not completed:
        return None
    stats = aggregate([e.to_episode_stats() for e in completed])
    timings = {e.index: e.stats[ROBOT_STATS_KEY] for e in completed if ROBOT_STATS_KEY in e.stats}
    if timings:
        from dexdash.robot.episode_timing import EpisodeTiming, with_robot_stats

        stats = with_robot_stats(stats, {i: EpisodeTiming.from_json(t) for i, t in timings.items()})
    return stats


def write_job_stats(store: Store, runs_dir: Path, job_id: str) -> None:
    """Rewrite `runs/<job_id>/stats.json` from the store. Workers that finish episodes of
    one job at once take turns (a file lock), so the last writer has seen every episode."""
    job_dir = Path(runs_dir) / job_id
    job_dir.mkdir(parents=True, exist_ok=True)
    with open(job_dir / _STATS_LOCK, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        stats = job_stats(store, job_id)
        if stats is not None:
            _write_text(job_dir / STATS_NAME, json.dumps(stats, indent=4) + "\n")


def _write_episode_file(
    path: Path, env_args: dict[str, Any], outcome: Any, extra_attrs: dict[str, Any]
) -> None:
    from dexdash.io.hdf5 import DatasetWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    stats = outcome.result.stats
    attrs = {**stats.hdf5_attrs(), **extra_attrs}
    tmp = path.with_name(f".{path.name}.tmp")
    with DatasetWriter(tmp, env_args=env_args, overwrite=True) as writer:
        writer.write_episode(stats.index, outcome.result.trajectory.to_episode_data(attrs))
    os.replace(tmp, path)


# --- the worker --------------------------------------------------------------------------


def _never() -> bool:
    return False


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "(no error text)"


class Worker:
    """Runs episodes from `store` as worker `name`, writing artifacts under `runs_dir`.

    `should_stop()` is asked between episodes (stop claiming); `must_abandon()` before every
    control step (stop now: the running episode is re-queued). `idle(seconds)` waits while
    nothing is queued. `report(kind, job_id, index)` is told of every claim ("claimed") and
    of its end ("released", once the store has recorded the episode), so a supervisor knows
    which episode to re-queue if this worker dies.
    """

    def __init__(
        self,
        store: Store,
        runs_dir: str | os.PathLike[str],
        name: str,
        *,
        should_stop: Callable[[], bool] = _never,
        must_abandon: Callable[[], bool] = _never,
        idle: Callable[[float], object] = time.sleep,
        report: Callable[[str, str, int], None] | None = None,
        idle_poll_s: float = IDLE_POLL_S,
        max_cached_jobs: int = MAX_CACHED_JOBS,
        viewer_address: tuple[str, int] | None = None,
    ) -> None:
        self.store = store
        self.runs_dir = Path(runs_dir)
        self.name = name
        self._should_stop = should_stop
        self._must_abandon = must_abandon
        self._idle = idle
        self._report = report
        self._idle_poll_s = idle_poll_s
        self._max_cached_jobs = max(1, int(max_cached_jobs))
        self._loaded: OrderedDict[str, _LoadedJob] = OrderedDict()
        self._running_job: str | None = None
        self._feed = None
        if viewer_address is not None:
            from dexdash.viz.feed import EpisodeFeed

            self._feed = EpisodeFeed(tuple(viewer_address), worker=name)

    # -- the loop

    def run(self) -> None:
        """Claim and run episodes until `should_stop()` (or `must_abandon()`)."""
        try:
            while not (self._should_stop() or self._must_abandon()):
                episode = self.store.claim_next_episode(self.name)
                if episode is None:
                    self._idle(self._idle_poll_s)
                    continue
                self.run_claimed(episode)
        except EpisodeInterrupted:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Close every loaded env (and the viewer feed)."""
        while self._loaded:
            _, loaded = self._loaded.popitem()
            with contextlib.suppress(Exception):
                loaded.close()
        if self._feed is not None:
            self._feed.close()

    def run_claimed(self, episode: EpisodeRow) -> None:
        """Run an episode this worker has claimed and record how it ended. Raises
        `EpisodeInterrupted` (after re-queueing it) when the worker must stop."""
        self._tell("claimed", episode)
        try:
            self._run(episode)
        finally:
            self._tell("released", episode)

    # -- one episode

    def _tell(self, kind: str, episode: EpisodeRow) -> None:
        if self._report is not None:
            self._report(kind, episode.job_id, episode.index)

    def _check_stop(self) -> None:
        if self._must_abandon():
            raise EpisodeInterrupted(f"worker {self.name} is stopping")
        job_id = self._running_job
        if job_id is not None and self.store.is_cancelled(job_id):
            raise EpisodeCancelled(
                f"cancelled: job {job_id} was cancelled (or failed) while this episode ran; "
                "it stopped before its next control step"
            )

    def _job(self, job_id: str) -> _LoadedJob:
        loaded = self._loaded.get(job_id)
        if loaded is not None:
            self._loaded.move_to_end(job_id)
            return loaded
        for other in [j for j in self._loaded if self.store.get_job(j).finished]:
            self._drop(other)
        setup = JobSetup.from_spec(self.store.get_job(job_id).spec)
        loaded = _load_job(
            setup,
            self.runs_dir / job_id,
            self._check_stop,
            lambda: StoreOperator(self.store, job_id, check=self._check_stop),
        )
        if self._feed is not None and hasattr(loaded.env, "model"):  # a twin to show
            self._feed.watch(loaded.env)
        self._loaded[job_id] = loaded
        while len(self._loaded) > self._max_cached_jobs:
            self._drop(next(iter(self._loaded)))
        return loaded

    def _drop(self, job_id: str) -> None:
        loaded = self._loaded.pop(job_id, None)
        if loaded is not None:
            with contextlib.suppress(Exception):
                loaded.close()

    def _run(self, episode: EpisodeRow) -> None:
        from dexdash.rollout.parallel import run_indexed_episode

        self._running_job = episode.job_id  # a cancel also ends waiting for the operator
        try:
            loaded = self._job(episode.job_id)
        except OperatorAbort as exc:
            self._setup_failed(episode, str(exc), reason=str(exc))
            return
        except EpisodeCancelled as exc:
            self._fail(episode, str(exc), error_file=False)
            return
        except EpisodeInterrupted:
            self.store.requeue_running(worker=self.name)
            raise
        except Exception:
            self._setup_failed(episode, traceback.format_exc())
            return
        finally:
            self._running_job = None
        expected_seed = derive_seed(loaded.setup.seed, episode.index)
        if episode.seed != expected_seed:
            self._fail(
                episode,
                f"episode {episode.index} is stored with seed {episode.seed}, but the job's "
                f"base seed {loaded.setup.seed} gives {expected_seed}; the job was not created "
                "by this server",
            )
            return
        self._running_job = episode.job_id
        shown = contextlib.nullcontext()
        if self._feed is not None and hasattr(loaded.env, "model"):
            shown = self._feed.episode(
                loaded.env, job_id=episode.job_id, episode_index=episode.index
            )
        try:
            with shown:
                outcome = run_indexed_episode(
                    loaded.env,
                    loaded.policy,
                    episode.index,
                    loaded.episode_job,
                    clock=loaded.clock,
                    operator=loaded.operator,
                )
        except EpisodeCancelled as exc:
            self._fail(episode, str(exc), error_file=False)
            return
        except EpisodeInterrupted:
            self.store.requeue_running(worker=self.name)
            raise
        except RobotConnectionError as exc:  # the agent is gone for good: so is the job
            self._drop(episode.job_id)
            self._setup_failed(episode, traceback.format_exc(), reason=str(exc))
            return
        except Exception:
            self._drop(episode.job_id)  # the env or policy may be in a bad state
            self._fail(episode, traceback.format_exc())
            return
        finally:
            self._running_job = None
        try:
            artifacts = self._write_artifacts(episode, loaded, outcome)
        except Exception:
            self._fail(episode, traceback.format_exc())
            return
        stats = outcome.result.stats
        labelled_by = self._labelled_by(loaded, stats)
        stored = stats_to_json(stats)
        if hasattr(loaded.env, "episode_timing"):  # a robot agent's latency, drops, clamps
            stored[ROBOT_STATS_KEY] = loaded.env.episode_timing().to_json()
        try:
            self.store.complete_episode(
                episode.job_id,
                episode.index,
                worker=self.name,
                stats=stored,
                success=bool(stats.success),
                label_source=stats.label_source,
                artifacts=artifacts,
                labelled_by=labelled_by,
            )
        except StateError as exc:  # re-queued meanwhile (a restart): the new claim counts
            print(f"dexdash worker {self.name}: result dropped: {exc}", file=sys.stderr)
            return
        write_job_stats(self.store, self.runs_dir, episode.job_id)

    @staticmethod
    def _labelled_by(loaded: _LoadedJob, stats: Any) -> str | None:
        if loaded.operator is None or stats.label_source != "operator":
            return None
        return loaded.operator.labelled_by

    def _write_artifacts(
        self, episode: EpisodeRow, loaded: _LoadedJob, outcome: Any
    ) -> dict[str, str]:
        job_dir = self.runs_dir / episode.job_id
        names = episode_artifact_names(episode.index)
        extra: dict[str, Any] = {}
        labelled_by = self._labelled_by(loaded, outcome.result.stats)
        if labelled_by is not None:
            extra["labelled_by"] = labelled_by
        if hasattr(loaded.env, "episode_timing"):
            timing = loaded.env.episode_timing().row()
            extra.update({f"robot_{k}": v for k, v in timing.items() if v is not None})
        _write_episode_file(job_dir / names["hdf5"], loaded.env.serialize(), outcome, extra)
        artifacts = {"hdf5": names["hdf5"]}
        if outcome.episode_video is not None:
            artifacts["video"] = Path(outcome.episode_video).relative_to(job_dir).as_posix()
        error = outcome.result.stats.error
        if error is not None:
            _write_text(job_dir / names["error"], error)
            artifacts["error"] = names["error"]
        return artifacts

    def _fail(self, episode: EpisodeRow, error: str, *, error_file: bool = True) -> None:
        """Record the episode as failed (cancelled, if its job has ended) with `error`; the
        text also goes to its error file."""
        if error_file:
            with contextlib.suppress(OSError):
                name = episode_artifact_names(episode.index)["error"]
                _write_text(self.runs_dir / episode.job_id / name, error)
        try:
            self.store.fail_episode(
                episode.job_id, episode.index, error=error, retry=False, worker=self.name
            )
        except StateError as exc:
            print(f"dexdash worker {self.name}: failure not recorded: {exc}", file=sys.stderr)

    def _setup_failed(self, episode: EpisodeRow, error: str, reason: str | None = None) -> None:
        self._fail(episode, error)
        if reason is None:
            reason = f"the job's env and policy could not be loaded: {_last_line(error)}"
        with contextlib.suppress(StateError):  # already final (the episode was its last)
            self.store.set_job_status(episode.job_id, "failed", error=reason)


# --- the process -------------------------------------------------------------------------


def worker_main(
    store_path: str,
    runs_dir: str,
    name: str,
    conn: Any,
    stop_claiming: Any,
    abandon: Any,
    parent_pid: int,
    idle_poll_s: float = IDLE_POLL_S,
    viewer_address: tuple[str, int] | None = None,
) -> None:
    """A spawned worker process: a `Worker` on its own store connection.

    `conn` (the write end of a pipe) carries the worker's claim reports to the pool.
    `stop_claiming` and `abandon` are the pool's flags (shared `RawValue`s: no lock a killed
    process could leave held). SIGTERM abandons the running episode (re-queued) and exits;
    so does the parent's death (an orphan must not keep writing results that a restarted
    server runs again). SIGINT is ignored: Ctrl-C reaches the whole group, the pool stops us.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    terminated = []
    signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(signum))

    def must_abandon() -> bool:
        return bool(abandon.value) or bool(terminated) or os.getppid() != parent_pid

    def report(kind: str, job_id: str, index: int) -> None:
        try:
            conn.send((kind, job_id, index))
        except OSError:  # the pool is gone
            raise EpisodeInterrupted(f"worker {name}: the pool is gone") from None

    with Store(store_path) as store:
        Worker(
            store,
            runs_dir,
            name,
            should_stop=lambda: bool(stop_claiming.value),
            must_abandon=must_abandon,
            report=report,
            idle_poll_s=idle_poll_s,
            viewer_address=viewer_address,
        ).run()
    conn.close()
