"""Where a plan's episodes run: `EpisodeRunner`, and `LocalRunner` (this process).

Every process that runs episodes holds a runner for its plan and calls `run(indices)`:
`dexdash eval` in its own process and in its `--workers` processes
(`dexdash.jobs.eval_pool`), the server's local workers (`dexdash.jobs.worker`) and its Ray
actors (`dexdash.jobs.ray_actor`). A `LocalRunner` builds the plan's env(s) and policy once
(or takes them loaded) and runs the episodes with `dexdash.rollout.planned.run_plan`;
`dexdash.jobs.ray_runner.RemoteRunner` is the server's runner whose episodes run on a Ray
actor's `LocalRunner`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from dexdash.rollout.hooks import BeforeStep, EpisodeHook
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan

if TYPE_CHECKING:
    from dexdash.env import Env
    from dexdash.io.video import VideoWriter
    from dexdash.policy.base import Policy
    from dexdash.rollout.planned import EpisodeOutcome
    from dexdash.viz.feed import EpisodeFeed

__all__ = ["RUN_NAME", "EpisodeRunner", "LiveView", "LocalRunner", "RunContext"]

# What `dexdash eval`'s episodes are called in the viewer (episode i of "eval").
RUN_NAME = "eval"


def _no_video_dir() -> None:
    return None


@dataclass(frozen=True)
class LiveView:
    """Where `dexdash eval`'s episodes publish their poses for the live viewer (`--render`),
    and the name they go by there (the viewer lists episode `i` of run `run_name`)."""

    address: tuple[str, int]
    run_name: str


@dataclass(frozen=True)
class RunContext:
    """What a runner gets besides the plan: the run's name (a server job's id; the viewer
    lists its episodes under it), where episode videos go (a directory made on first use,
    or None), the check run before every control step (raises to stop; None: none), the
    viewer feed, the threads of a batch's env steps, and for a combined video: whether
    episodes keep their frames, or the open writers a one-row run in this process feeds."""

    run_name: str
    video_dir: Callable[[], str | os.PathLike[str] | None] = _no_video_dir
    check_stop: Callable[[], None] | None = None
    feed: EpisodeFeed | None = None
    sim_threads: int = 1
    keep_frames: bool = False
    writers: Sequence[VideoWriter] = ()


class EpisodeRunner(Protocol):
    """A plan's loaded env(s) and policy, wherever they are."""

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


class LocalRunner:
    """The plan's env(s) and policy in this process: `plan.batch_size` envs, built here, or
    `loaded` (envs and the policy bound to them) when the caller has them already."""

    def __init__(
        self,
        plan: RunPlan,
        context: RunContext,
        *,
        loaded: tuple[list[Env], Policy, int] | None = None,
    ) -> None:
        from dexdash.rollout.planned import load_plan_rows

        self.plan = plan
        self.context = context
        self.envs: list[Env]
        self.policy: Policy
        self.envs, self.policy, self.lanes = loaded or load_plan_rows(
            plan, rows=plan.batch_size, sim_threads=context.sim_threads
        )
        check = context.check_stop
        self._stop_check: tuple[EpisodeHook, ...] = () if check is None else (BeforeStep(check),)

    @property
    def env_args(self) -> dict[str, Any]:
        return dict(self.envs[0].serialize())

    def run(
        self, indices: Iterable[int], *, operator: Operator | None = None
    ) -> Iterator[EpisodeOutcome]:
        from dexdash.env import scene_of
        from dexdash.rollout.planned import run_plan

        context = self.context

        def hooks(env: Env, index: int, row: int | None) -> Sequence[EpisodeHook]:
            feed = context.feed
            if feed is None or scene_of(env) is None:
                return self._stop_check
            row_feed = feed if row is None else feed.row(row)
            shown = row_feed.episode(env, job_id=context.run_name, episode_index=index)
            return (*self._stop_check, shown)

        return run_plan(
            self.envs,
            self.policy,
            self.plan,
            indices,
            operator=operator,
            hooks=hooks,
            writers=context.writers,
            video_dir=None if self.plan.video is None else context.video_dir(),
            keep_frames=context.keep_frames,
            sim_threads=context.sim_threads,
            lanes=self.lanes,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()
