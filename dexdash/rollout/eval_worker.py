"""The main of a `dexdash eval --workers N` worker process (`dexdash.jobs.eval_pool`): it
imports what its agent needs, gets its `WorkerStart` (the plan) once the calling process
has it, loads it once on a `LocalRunner` and runs the indices it claims over its pipe,
sending back each outcome. It imports nothing of the server's (no store), so that its
start-up is what its agent needs."""

from __future__ import annotations

import dataclasses
import os
import signal
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from dexdash.policy.agents.ref import AgentRef
from dexdash.rollout.local_runner import RUN_NAME, LiveView, LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan

__all__ = ["IN_BATCH", "WorkerStart", "eval_worker_main"]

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


def eval_worker_main(conn: Any, agent: str) -> None:
    """A worker process: import what `agent` needs, wait for its `WorkerStart` (EOF: the
    pool closed first), load once, then run the indices it claims over `conn` until it is
    told None (one at a time, or `plan.batch_size` in lockstep, each row claiming the next
    index when free), sending back each outcome."""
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
        runner = LocalRunner(
            dataclasses.replace(start.plan, batch_size=start.rows),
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
    taken: list[int] = []

    def indices() -> Iterator[int]:
        while True:
            conn.send(("claim", None, None))
            index = conn.recv()
            if index is None:
                return
            taken.append(index)
            yield index

    try:
        for outcome in runner.run(indices()):
            conn.send(("done", outcome.result.stats.index, outcome))
    except BaseException:
        # One row runs the last index it took; a batch's failure is all of its rows'.
        index = taken[-1] if start.rows == 1 and taken else IN_BATCH
        conn.send(("failed", index, traceback.format_exc()))
        return
    runner.close()
