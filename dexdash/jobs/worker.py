"""One worker of the job server: it claims episodes from the store, runs them, records them.

`Worker.run()` is the one loop of every local worker (`dexdash.jobs.worker_loop.WorkerLoop`)
with the store as its side (`StoreSide`): `store.claim_next_episode(name)` (the store's
claiming is the scheduler: priority, then fair round-robin between jobs), load the job's
plan (the `RunPlan` stored with the job when it was validated) into an env and a policy
(kept for the job's next episodes: the last `MAX_CACHED_JOBS` jobs stay loaded, so two
interleaved jobs are not reloaded every episode), run the episode on the job's runner
(`dexdash.jobs.episode_runner`: in this process with
`dexdash.rollout.planned.run_plan`, or on a Ray actor that sends the outcome back;
seed `plan.episode_seed(index)`, the seed the episode row holds), write its files
(`dexdash.jobs.artifacts.JobFiles`), then `complete_episode`. Only the process that runs a
`Worker` opens the store and writes the job's files.

What can go wrong, and where it ends up:

- a rollout exception (the env's `rollout_exceptions`): counted by `run_episode` itself; the
  episode completes with the error in its stats and an `errors/episode_NNNN.txt` file;
- the job's env or policy cannot be loaded (a bad checkpoint, obs keys the env lacks): the
  episode fails with the traceback and the job fails with the reason (no reload per episode);
- any other exception: that episode fails with its traceback (no retry), the job goes on;
- the job is cancelled: a `before_step` hook (`dexdash.rollout.hooks.BeforeStep`) asks
  `store.is_cancelled` before every control step and raises `EpisodeCancelled`, so the
  episode stops within one step; it is recorded as cancelled (one that awaits its label is
  kept, unlabelled). The check is a hook, not a wrapper of the policy, so that its ~20 us do
  not count as policy latency;
- the worker must stop (`must_abandon`: the pool shuts down, or its parent died): the same
  check raises `EpisodeInterrupted` and the episode goes back to the queue (the attempt
  counts, unless the episode was waiting to go back for lack of space);
- the disk is full (`dexdash.io.disk`): below the guard's `min_free_mb` the worker does not
  claim; an episode whose files or store row could not be written for lack of space goes
  back to the queue with the reason as its error (`Store.requeue_episode`: the attempt does
  not count), and runs again once there is space. Store writes that record an outcome are
  retried with backoff while the disk is full; a `stats.json` that could not be rewritten
  is rewritten once there is space.

Real-robot jobs (`plan.real`) ask their operator through `dexdash.jobs.store_operator.StoreOperator`
(prompts in the store, answered over HTTP); the label and who gave it go into the episode's
row and HDF5 attributes. With a viewer address, the worker publishes the poses of every
episode it runs to the live viewer (`dexdash.viz.EpisodeFeed`: non-blocking, capped at
30 Hz).

The spawned process around a `Worker` is `dexdash.jobs.local_pool`'s; `dexdash.jobs.ray_pool`
runs its workers as threads of the server, each driving one Ray actor. When that actor is
lost (`WorkerLost`), its episodes stay claimed and the pool retries them.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.io.disk import DiskFullError, DiskGuard, is_disk_full
from dexdash.jobs.artifacts import JobFiles
from dexdash.jobs.disk_space import DiskSpace, Report
from dexdash.jobs.episode_runner import (
    EpisodeCancelled,
    EpisodeInterrupted,
    LoadRunner,
    WorkerLost,
    load_local,
)
from dexdash.jobs.errors import StateError
from dexdash.jobs.labels import LabelDetails
from dexdash.jobs.loaded_job import LoadedJob, load_job, worker_plan
from dexdash.jobs.records import ROBOT_STATS_KEY, EpisodeRow, LabelChange, stats_to_json
from dexdash.jobs.store import Store
from dexdash.jobs.store_operator import StoreOperator
from dexdash.jobs.worker_loop import DISK_POLL_S, IDLE_POLL_S, MAX_CACHED_JOBS, WorkerLoop
from dexdash.robot.errors import RobotConnectionError
from dexdash.rollout.batch import sim_threads_for
from dexdash.rollout.local_runner import RunContext
from dexdash.rollout.operator import OperatorAbort

if TYPE_CHECKING:
    from dexdash.rollout.planned import EpisodeOutcome
    from dexdash.viz.feed import EpisodeFeed

__all__ = [
    "DISK_POLL_S",
    "IDLE_POLL_S",
    "MAX_CACHED_JOBS",
    "EpisodeCancelled",
    "EpisodeInterrupted",
    "StoreSide",
    "Worker",
    "WorkerLost",
]


def _never() -> bool:
    return False


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else "(no error text)"


@dataclass(eq=False)
class StoreSide:
    """The job store as a worker's side: claims from it, each job's plan loaded from it
    (files under `runs_dir/<job_id>/`), outcomes and failures recorded into it, and the
    disk watched by `space`. Policies run on `device` when given (the server's --device);
    the worker is one of `pool_size`; `load_runner` says where a job's episodes run."""

    store: Store
    runs_dir: Path
    name: str
    space: DiskSpace
    _: KW_ONLY
    feed: EpisodeFeed | None
    device: str | None
    pool_size: int
    load_runner: LoadRunner

    def may_claim(self) -> bool:
        return self.space.ok()

    def claim(self, worker: str, *, job_id: str | None = None) -> EpisodeRow | None:
        return self.store.claim_next_episode(worker, job_id=job_id)

    def waiting(self, reason: str) -> None:
        self.space.waiting(reason)

    def finished(self, job_id: str) -> bool:
        return self.store.get_job(job_id).finished

    def cancelled(self, job_id: str) -> bool:
        return self.store.is_cancelled(job_id)

    def load(self, job_id: str, check_stop: Callable[[], None]) -> LoadedJob:
        plan = worker_plan(
            self.store.get_job(job_id).plan, device=self.device, pool_size=self.pool_size
        )
        files = JobFiles(self.runs_dir, job_id)
        context = RunContext(
            job_id,
            video_dir=lambda: files.video_dir,
            check_stop=check_stop,
            feed=self.feed,
            # The pool's workers share this machine's cores (a Ray actor ignores this).
            sim_threads=sim_threads_for(self.pool_size),
        )
        return load_job(
            plan,
            files,
            context,
            self.load_runner,
            lambda: StoreOperator(self.store, job_id, check=check_stop),
        )

    def interrupted(self) -> None:
        self.space.give_back()  # raises on a full disk: the pool owes it then

    def load_failed(self, claim: EpisodeRow, exc: Exception) -> None:
        if isinstance(exc, OperatorAbort):
            self.setup_failed(claim, str(exc), reason=str(exc))
        else:
            self.space.requeue_or_fail(claim, exc, self.setup_failed)

    def batch_failed(self, claim: EpisodeRow, exc: Exception) -> None:
        if isinstance(exc, RobotConnectionError):  # the agent is gone for good: so is the job
            self.setup_failed(claim, traceback.format_exc(), reason=str(exc))
        elif self.space.out_of_space(exc):
            self.space.requeue(claim, exc)
        else:
            self.fail(claim, traceback.format_exc())

    def record(self, loaded: LoadedJob, episode: EpisodeRow, outcome: EpisodeOutcome) -> None:
        """Write the episode's files, then record it as completed (its verdict first in its
        label history, the same entry in the file and the store), or as kept unlabelled."""
        stats = outcome.result.stats
        labelled_by, details = None, LabelDetails()
        if loaded.operator is not None and stats.label_source == "operator":
            labelled_by, details = loaded.operator.labelled_by, loaded.operator.label_details
        verdict = LabelChange(
            bool(stats.success), stats.label_source, labelled_by or self.name, time.time(), details
        )
        try:
            history = [] if stats.unlabelled else [verdict]
            artifacts = loaded.files.write_episode(
                outcome, env_args=loaded.runner.env_args, history=history
            )
        except Exception as exc:
            self.space.requeue_or_fail(episode, exc, self.fail)
            return
        stored = stats_to_json(stats)
        if outcome.timing is not None:  # a robot agent's latency, drops, clamps
            stored[ROBOT_STATS_KEY] = outcome.timing.to_json()
        if stats.unlabelled:  # its job ended while the operator was asked for the label
            with contextlib.suppress(StateError):  # re-queued meanwhile: the new claim counts
                self.space.until_recorded(
                    lambda: self.store.keep_unlabelled(
                        episode.job_id, episode.index, self.name, stored, artifacts
                    )
                )
            return
        try:
            self.store.complete_episode(
                episode.job_id,
                episode.index,
                worker=self.name,
                stats=stored,
                success=verdict.label,
                label_source=verdict.source,
                artifacts=artifacts,
                labelled_by=labelled_by,
                labelled_at=verdict.at,
                details=details,
            )
        except StateError as exc:  # re-queued meanwhile (a restart): the new claim counts
            print(f"dexdash worker {self.name}: result dropped: {exc}", file=sys.stderr)
            return
        except DiskFullError as exc:  # the files are written; the row found no space
            self.space.requeue(episode, exc)
            return
        try:
            loaded.files.write_stats(self.store)
        except Exception as exc:
            if not is_disk_full(exc):
                raise
            self.space.stale_stats.add(episode.job_id)
            self.space.waiting(str(exc))

    def fail(self, episode: EpisodeRow, error: str, *, error_file: bool = True) -> None:
        """Record the episode as failed (cancelled, if its job has ended) with `error`; the
        text also goes to its error file."""
        if error_file:
            with contextlib.suppress(OSError):
                JobFiles(self.runs_dir, episode.job_id).write_error(episode.index, error)
        try:
            self.space.until_recorded(
                lambda: self.store.fail_episode(
                    episode.job_id, episode.index, error=error, retry=False, worker=self.name
                )
            )
        except StateError as exc:
            print(f"dexdash worker {self.name}: failure not recorded: {exc}", file=sys.stderr)

    def setup_failed(self, episode: EpisodeRow, error: str, reason: str | None = None) -> None:
        self.fail(episode, error)
        if reason is None:
            reason = f"the job's env and policy could not be loaded: {_last_line(error)}"
        with contextlib.suppress(StateError):  # already final (the episode was its last)
            self.space.until_recorded(
                lambda: self.store.set_job_status(episode.job_id, "failed", error=reason)
            )


class Worker(WorkerLoop[EpisodeRow, LoadedJob]):
    """Runs episodes from `store` as worker `name`, writing artifacts under `runs_dir`.

    `should_stop()` is asked between episodes (stop claiming); `must_abandon()` before every
    control step (stop now: the running episode is re-queued). `idle(seconds)` waits while
    nothing is queued. `report(kind, job_id, index, reason)` is told of every claim
    ("claimed"), of its end ("released", once the store has recorded the episode) and of an
    episode whose no-space re-queue it stopped waiting for ("uncounted"), so a supervisor
    knows which episodes to re-queue, and how, if this worker dies. With a `disk` guard,
    nothing is claimed while the disk is below it; `device` is the torch device its policies
    run on; `pool_size` the number of workers in its pool (a batch takes at most its share
    of a job's episodes). `load_runner` says where a job's episodes run (default: in this
    process; `dexdash.jobs.ray_runner` runs them on a Ray actor).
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
        report: Report | None = None,
        idle_poll_s: float = IDLE_POLL_S,
        max_cached_jobs: int = MAX_CACHED_JOBS,
        viewer_address: tuple[str, int] | None = None,
        disk: DiskGuard | None = None,
        device: str | None = None,
        pool_size: int = 1,
        load_runner: LoadRunner = load_local,
    ) -> None:
        self.store = store
        self.runs_dir = Path(runs_dir)
        self._feed: EpisodeFeed | None = None
        if viewer_address is not None:
            from dexdash.viz.feed import EpisodeFeed

            host, port = viewer_address
            self._feed = EpisodeFeed((str(host), int(port)), worker=name)
        space = DiskSpace(
            store, self.runs_dir, name, disk, idle=idle, must_abandon=must_abandon, report=report
        )
        side = StoreSide(
            store,
            self.runs_dir,
            name,
            space,
            feed=self._feed,
            device=device,
            pool_size=max(1, int(pool_size)),  # workers in the pool, this one included
            load_runner=load_runner,
        )

        def tell(kind: str, episode: EpisodeRow) -> None:
            if report is not None:
                report(kind, episode.job_id, episode.index, None)

        super().__init__(
            side,
            name,
            should_stop=should_stop,
            must_abandon=must_abandon,
            idle=idle,
            tell=tell,
            idle_poll_s=idle_poll_s,
            max_cached_jobs=max_cached_jobs,
        )

    def close(self) -> None:
        """Close every loaded env (and the viewer feed)."""
        super().close()
        if self._feed is not None:
            self._feed.close()
