"""The main of a `dexdash eval --workers N` worker process (`dexdash.jobs.eval_pool`): it
imports what its agent needs, gets its `WorkerStart` (the plan) once the calling process
has it and loads it once on a `LocalRunner`, then runs the one worker loop
(`dexdash.jobs.worker_loop.WorkerLoop`, as the server's workers do) with its pipe to the
calling process as its side (`PipeSide`): each claim is asked over the pipe, each outcome
sent back; the first failure is sent back and ends the worker, as it ends the run."""

from __future__ import annotations

import dataclasses
import os
import signal
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dexdash.jobs.worker_loop import WorkerLoop
from dexdash.policy.agents.ref import AgentRef
from dexdash.rollout.local_runner import RUN_NAME, LiveView, LocalRunner, RunContext
from dexdash.rollout.operator import Operator
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import EpisodeOutcome

__all__ = [
    "IN_BATCH",
    "LoadedRun",
    "PipeSide",
    "RunClaim",
    "WorkerStart",
    "eval_worker_main",
]

IN_BATCH = -1  # the index a worker reports when its batch (several episodes at once) fails


@dataclass(frozen=True)
class WorkerStart:
    """What a worker needs once the caller has planned the run."""

    plan: RunPlan
    video_dir: str | None  # where episode videos are written (where the episode runs)
    keep_frames: bool  # frames travel back for the combined --video_path file
    live: LiveView | None
    rows: int = 1  # episodes it runs in lockstep (its batch's rows)
    sim_threads: int = 1  # threads for its rows' env steps


@dataclass(frozen=True)
class RunClaim:
    """An episode of the run, claimed: its seed is the plan's (`plan.episode_seed`)."""

    job_id: str
    index: int
    seed: int


@dataclass(frozen=True)
class LoadedRun:
    """The run's plan as a worker loaded it, once, before its first claim."""

    plan: RunPlan
    runner: LocalRunner
    operator: Operator | None = None  # a real robot's run stays in the calling process

    def close(self) -> None:
        self.runner.close()


class PipeSide:
    """The calling process as a worker's side: `conn` answers each claim with an index (None:
    nothing is left), and gets each outcome ("done") and the first failure ("failed"),
    after which nothing more is claimed. The run's one job is `loaded`, loaded already."""

    def __init__(self, conn: Any, loaded: LoadedRun) -> None:
        self._conn = conn
        self._loaded = loaded
        self.ended = False  # nothing is left to claim, or a failure ended the run

    def may_claim(self) -> bool:
        return not self.ended

    def claim(self, worker: str, *, job_id: str | None = None) -> RunClaim | None:
        self._conn.send(("claim", None, None))
        index = self._conn.recv()
        if index is None:
            self.ended = True
            return None
        return RunClaim(RUN_NAME, index, self._loaded.plan.episode_seed(index))

    def waiting(self, reason: str) -> None:
        return  # a claim over the pipe needs no disk

    def finished(self, job_id: str) -> bool:
        return False

    def cancelled(self, job_id: str) -> bool:
        return False  # the calling process stops its workers itself

    def load(self, job_id: str, check_stop: Callable[[], None]) -> LoadedRun:
        return self._loaded

    def record(self, loaded: LoadedRun, claim: RunClaim, outcome: EpisodeOutcome) -> None:
        self._conn.send(("done", claim.index, outcome))

    def fail(self, claim: RunClaim, error: str, *, error_file: bool = True) -> None:
        if not self.ended:  # a batch's failure is all of its rows': it is sent once
            index = claim.index if self._loaded.plan.batch_size == 1 else IN_BATCH
            self._conn.send(("failed", index, error))
        self.ended = True

    def load_failed(self, claim: RunClaim, exc: Exception) -> None:
        self.fail(claim, traceback.format_exc())  # never: the job is loaded before any claim

    def batch_failed(self, claim: RunClaim, exc: Exception) -> None:
        self.fail(claim, traceback.format_exc())

    def interrupted(self) -> None:
        return  # nothing to put back: the calling process retries what a worker held


def eval_worker_main(conn: Any, agent: str) -> None:
    """A worker process: import what `agent` needs, wait for its `WorkerStart` (EOF: the
    pool closed first), load once, then run the worker loop on the indices it claims over
    `conn` until it is told None (one at a time, or `rows` in lockstep, each row claiming
    the next index when free), sending back each outcome."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    # Mesa's CPU renderer (llvmpipe) renders with one thread per core by default; the
    # workers already use the cores, so each renders on one (before its first GL context).
    os.environ.setdefault("LP_NUM_THREADS", "1")
    feed = None
    try:
        if AgentRef.parse(agent).needs_torch:
            import torch  # noqa: F401  (most of a start-up)

            import dexdash.policy.agents.loader  # noqa: F401
        start = conn.recv()
        if start.live is not None:
            from dexdash.viz.feed import EpisodeFeed

            feed = EpisodeFeed(start.live.address, worker=f"pid {os.getpid()}")
        plan = dataclasses.replace(start.plan, batch_size=start.rows)
        runner = LocalRunner(
            plan,
            RunContext(
                RUN_NAME if start.live is None else start.live.run_name,
                video_dir=lambda: start.video_dir,
                feed=feed,
                sim_threads=start.sim_threads,
                keep_frames=start.keep_frames,
            ),
        )
    except EOFError:
        return
    except BaseException:
        conn.send(("failed", None, traceback.format_exc()))
        return
    side = PipeSide(conn, LoadedRun(plan, runner))
    WorkerLoop(side, f"pid {os.getpid()}", should_stop=lambda: side.ended, idle=_no_wait).run()


def _no_wait(seconds: float) -> None:
    return  # a claim over the pipe waits for its answer itself
