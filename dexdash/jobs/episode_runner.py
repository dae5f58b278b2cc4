"""Where a server worker's episodes run: `EpisodeRunner`, and `LocalRunner` (this process).

A `dexdash.jobs.worker.Worker` claims episodes and records their outcomes; the episodes
themselves run on the runner it loaded for their job (`LoadRunner(plan, context)`):

- `LocalRunner`: the job's env(s) and policy in this process (the local pool's workers);
- `dexdash.jobs.ray_runner.RemoteRunner`: a Ray actor on any node of a cluster, which gets
  the plan and the episode indices and sends back the outcomes (`--backend ray`).

Either way the worker records the outcome through the same code (`Worker._record`: the
HDF5 file, the video, the store row), and the same exceptions tell it how an episode ended:
`EpisodeCancelled` (the job was cancelled), `EpisodeInterrupted` (the worker stops: the
episode is re-queued), `WorkerLost` (the process that ran it is gone: the pool retries it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from dexdash.errors import DexdashError
from dexdash.rollout.hooks import BeforeStep, EpisodeHook
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.policy.base import Policy
    from dexdash.rollout.planned import EpisodeOutcome
    from dexdash.viz.feed import EpisodeFeed

__all__ = [
    "EpisodeCancelled",
    "EpisodeInterrupted",
    "EpisodeRunner",
    "JobContext",
    "LoadRunner",
    "LocalRunner",
    "WorkerLost",
    "load_local",
]


class EpisodeCancelled(DexdashError):
    """The episode's job was cancelled (or failed) while the episode ran."""


class EpisodeInterrupted(DexdashError):
    """The worker is stopping (pool shutdown, parent gone): the episode is re-queued."""


class WorkerLost(BaseException):
    """The process that ran the episode is gone (a Ray actor whose node died, that was
    killed or crashed): the pool retries its episodes, as it does a dead local worker's.

    A `BaseException`, as `SystemExit` is: no `except Exception` of the worker may record
    the episode as failed for good; it is still claimed, and the pool's supervisor gives it
    another attempt (or fails it after the last one)."""

    def __init__(self, cause: str, *, pid: int | None = None) -> None:
        super().__init__(cause)
        self.cause = cause
        self.pid = pid


@dataclass(frozen=True)
class JobContext:
    """What a runner gets from the worker, besides the plan: the job, where its videos end
    up, the check to run before every control step (raises `EpisodeCancelled` or
    `EpisodeInterrupted`), and the viewer feed, if any."""

    job_id: str
    video_dir: Callable[[], Path]  # created on first use
    check_stop: Callable[[], None]
    feed: EpisodeFeed | None = None
    sim_threads: int = 1  # threads for a batch's env steps where it runs in this process


class EpisodeRunner(Protocol):
    """A job's loaded env(s) and policy, wherever they are."""

    @property
    def env_args(self) -> dict[str, Any]:
        """The env's `serialize()` (the HDF5 file's `env_args`)."""
        ...

    def run(
        self, indices: Iterable[int], *, operator: Operator | None = None
    ) -> Iterator[EpisodeOutcome]:
        """Episodes `indices` (read lazily; seed `plan.episode_seed(index)`) in lockstep over
        the plan's `batch_size` rows, outcomes as they end (`dexdash.rollout.planned.run_plan`);
        a real robot's with `operator`. Videos are in the context's `video_dir` when the plan
        has one."""
        ...

    def close(self) -> None: ...


LoadRunner = Callable[[RunPlan, JobContext], EpisodeRunner]


class LocalRunner:
    """The job's env(s) and policy in this process (`plan.batch_size` envs)."""

    def __init__(self, plan: RunPlan, context: JobContext) -> None:
        from dexdash.rollout.planned import load_plan_rows

        self.plan = plan
        self.context = context
        self.envs: list[Env]
        self.policy: Policy
        self.envs, self.policy = load_plan_rows(plan, rows=plan.batch_size)
        self._stop_check: EpisodeHook = BeforeStep(context.check_stop)

    @property
    def env_args(self) -> dict[str, Any]:
        return dict(self.envs[0].serialize())

    def _video_dir(self) -> Path | None:
        return None if self.plan.video is None else self.context.video_dir()

    def run(
        self, indices: Iterable[int], *, operator: Operator | None = None
    ) -> Iterator[EpisodeOutcome]:
        from dexdash.env import scene_of
        from dexdash.rollout.planned import run_plan

        def hooks(env: Env, index: int, row: int | None) -> list[EpisodeHook]:
            watchers: list[EpisodeHook] = [self._stop_check]
            feed = self.context.feed
            if feed is not None and scene_of(env) is not None:
                row_feed = feed if row is None else feed.row(row)
                job_id = self.context.job_id
                watchers.append(row_feed.episode(env, job_id=job_id, episode_index=index))
            return watchers

        return run_plan(
            self.envs,
            self.policy,
            self.plan,
            indices,
            operator=operator,
            hooks=hooks,
            video_dir=self._video_dir(),
            sim_threads=self.context.sim_threads,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()


def load_local(plan: RunPlan, context: JobContext) -> EpisodeRunner:
    """`LoadRunner` of a worker whose episodes run in its own process."""
    return LocalRunner(plan, context)
