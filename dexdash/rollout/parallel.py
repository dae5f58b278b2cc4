"""Episodes of one evaluation in parallel processes (`dexdash eval --workers N`).

`--workers N` runs N episodes at a time: in the calling process, which has its env and
policy loaded already, and in N-1 workers. Each worker is a `spawn`ed process (never
forked: MuJoCo's GL contexts and torch do not survive a fork) that builds its env and loads
its policy once (`load_plan`); every process takes episode indices from one shared queue
until it is empty, and results come back as they finish, in any order.

A worker's start-up is seconds of CPU (an interpreter and, for a checkpoint, torch). The
workers start before the calling process loads its own agent, import what that agent needs
meanwhile (`EpisodePool(n, agent=...)`) and get their plan once the caller knows it
(`start(plan)`), so a fresh `dexdash eval --workers 2` spends its start-up once, not twice
in a row. The calling process runs its share of the episodes from the first one, so no core
idles while a worker loads. Episode `i` always runs with `plan.episode_seed(i)`
(`dexdash.rollout.planned.run_plan`), so the worker that runs it and the order do
not change its result.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import queue
import signal
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from dexdash.errors import DexdashError
from dexdash.policy.agents.ref import AgentRef
from dexdash.rollout.local_runner import LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import EpisodeOutcome

__all__ = ["RUN_NAME", "EpisodePool", "LiveView", "WorkerError"]

# What `dexdash eval`'s episodes are called in the viewer (episode i of "eval").
RUN_NAME = "eval"

# How often the parent checks that its workers are alive while it waits for a result.
_POLL_S = 0.5
# How long a terminated worker gets before it is killed.
_KILL_AFTER_S = 5.0
# How long the calling process waits for a queued index before it leaves them to workers.
_TAKE_S = 1.0
# The index a worker reports when its batch (several episodes at once) fails.
_IN_BATCH = -1


class WorkerError(DexdashError, RuntimeError):
    """A worker process failed: its traceback is part of the message."""


@dataclass(frozen=True)
class LiveView:
    """Where episodes publish their poses for the live viewer (`--render`), and the name
    they go by there (the viewer lists episode `i` of run `run_name`)."""

    address: tuple[str, int]
    run_name: str


@dataclass(frozen=True)
class _WorkerStart:
    """What a worker needs once the caller has planned the run."""

    plan: RunPlan
    video_dir: str | None  # where episode videos are written (where the episode runs)
    keep_frames: bool  # frames travel back for the combined --video_path file
    live: LiveView | None
    rows: int = 1  # episodes it runs in lockstep (its batch's rows)
    sim_threads: int = 1  # threads for its rows' env steps


def _worker_main(agent: str, setups: Any, jobs: Any, results: Any) -> None:
    """A worker process: import what `agent` needs, wait for its `_WorkerStart` (None: the
    pool closed first), load once, then run episode indices from `jobs` until None (one at
    a time, or `plan.batch_size` in lockstep, each row taking the next index when free)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    # Mesa's CPU renderer (llvmpipe) renders with one thread per core by default; the
    # workers already use the cores, so each renders on one (before its first GL context).
    os.environ.setdefault("LP_NUM_THREADS", "1")
    pid = os.getpid()
    feed = None
    try:
        if AgentRef.parse(agent).needs_torch:
            import torch  # noqa: F401  (most of a start-up)

            import dexdash.policy.agents.loader  # noqa: F401
        start = setups.get()
        if start is None:
            return
        if start.live is not None:
            from dexdash.viz.feed import EpisodeFeed

            feed = EpisodeFeed(start.live.address, worker=f"pid {pid}")
        # The runner of the server's local workers, with this pool's rows, videos and feed.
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
    except BaseException:
        results.put(("failed", None, pid, traceback.format_exc()))
        return
    results.put(("ready", None, pid, None))
    taken: list[int] = []

    def indices() -> Iterator[int]:
        while (index := jobs.get()) is not None:
            taken.append(index)
            yield index

    try:
        for outcome in runner.run(indices()):
            results.put(("done", outcome.result.stats.index, pid, outcome))
    except BaseException:
        # One row runs the last index it took; a batch's failure is all of its rows'.
        index = taken[-1] if start.rows == 1 and taken else _IN_BATCH
        results.put(("failed", index, pid, traceback.format_exc()))
        return
    runner.close()


class EpisodePool:
    """`n_workers` spawned processes running the episodes of one plan.

    They start at once and import what `agent` needs; `start(plan)` tells them the plan to
    load (it must be `agent`'s) and where its files go. A pool closed before that stops its
    workers where they are.
    """

    def __init__(self, n_workers: int, *, agent: str) -> None:
        if n_workers < 1:
            raise ValueError(f"n_workers must be >= 1; got {n_workers}")
        self._ctx = mp.get_context("spawn")
        self._setups = self._ctx.Queue()
        self._jobs = self._ctx.Queue()
        self._results = self._ctx.Queue()
        self._agent = agent
        self._processes = [
            self._ctx.Process(
                target=_worker_main,
                args=(agent, self._setups, self._jobs, self._results),
                name=f"dexdash-eval-worker-{k}",
                daemon=True,
            )
            for k in range(n_workers)
        ]
        self._started = False
        self._closed = False
        for process in self._processes:
            process.start()

    def __enter__(self) -> EpisodePool:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def n_workers(self) -> int:
        return len(self._processes)

    def start(
        self,
        plan: RunPlan,
        *,
        video_dir: str | os.PathLike[str] | None = None,
        keep_frames: bool = False,
        live: LiveView | None = None,
        rows: int = 1,
        sim_threads: int = 1,
    ) -> None:
        """Give every worker `plan`: they load its env and policy, then take episodes, one
        at a time or `rows` in lockstep (their env steps on `sim_threads` threads). Episode
        videos go to `video_dir`; `keep_frames` sends every frame back."""
        if self._started:
            raise RuntimeError("the pool's workers have their setup already (a plan)")
        if plan.agent != self._agent:
            raise ValueError(
                f"the pool's workers were started for agent {self._agent!r}, not {plan.agent!r}"
            )
        start = _WorkerStart(
            plan=plan,
            video_dir=None if video_dir is None else os.fspath(video_dir),
            keep_frames=keep_frames,
            live=live,
            rows=rows,
            sim_threads=sim_threads,
        )
        for _ in self._processes:
            self._setups.put(start)
        self._started = True

    def run(
        self,
        indices: list[int],
        *,
        local: Callable[[Iterator[int]], Iterator[EpisodeOutcome]] | None = None,
        stop: Callable[[], bool] | None = None,
    ) -> Iterator[EpisodeOutcome]:
        """Yield the outcome of every index as it finishes (any order).

        `local(taken)` runs episodes in the calling process: it gets an iterator over the
        indices this process takes from the same queue as the workers (lazily: one per free
        row), from the start, while the workers are still loading, and the workers' results
        are collected between its own. It leaves at least one episode per worker, so that a
        run the caller could finish alone before the workers are up still ends in parallel.
        Once `stop()` is true (checked after each outcome) the indices no process has taken
        are dropped; those running finish and are yielded.
        A worker that raises or dies ends the run with a `WorkerError` holding its traceback.
        """
        if not self._started:
            raise RuntimeError("EpisodePool.run before start(plan): the workers wait for it")
        for index in indices:
            self._jobs.put(index)
        for _ in self._processes:
            self._jobs.put(None)
        pending = set(indices)
        taken = 0

        stopped = False

        def take() -> Iterator[int]:
            nonlocal taken
            while not stopped and len(indices) - taken > len(self._processes):
                index = self._take_job()
                if index is None:
                    return
                taken += 1
                yield index

        def received(outcomes: Iterator[EpisodeOutcome]) -> Iterator[EpisodeOutcome]:
            nonlocal stopped
            for outcome in outcomes:
                yield outcome
                if not stopped and stop is not None and stop():
                    stopped = True
                    self._drop_queued(pending)

        if local is not None:
            for outcome in received(local(take())):
                pending.discard(outcome.result.stats.index)
                yield outcome
                while (message := self._next_message(block=False)) is not None:
                    yield from received(self._receive(message, pending))
        while pending:
            message = self._next_message(block=True)
            assert message is not None
            yield from received(self._receive(message, pending))

    def _drop_queued(self, pending: set[int]) -> None:
        """Take the indices no process has taken out of the queue (and out of `pending`);
        the workers' stop sentinels go back."""
        sentinels = 0
        while True:
            try:
                index = self._jobs.get(timeout=0.05)
            except queue.Empty:
                break
            if index is None:
                sentinels += 1
            else:
                pending.discard(index)
        for _ in range(sentinels):
            self._jobs.put(None)

    @staticmethod
    def _receive(message: tuple[Any, ...], pending: set[int]) -> Iterator[EpisodeOutcome]:
        kind, index, pid, payload = message
        if kind == "failed":
            where = (
                "while loading its env and policy" if index is None
                else "in its batch of episodes" if index == _IN_BATCH
                else f"in episode {index}"
            )  # fmt: skip
            raise WorkerError(f"worker (pid {pid}) failed {where}:\n{payload}")
        if kind == "done":
            pending.discard(index)
            yield payload

    def _take_job(self) -> int | None:
        """The next queued index for the calling process, or None when none is left."""
        try:
            index = self._jobs.get(timeout=_TAKE_S)
        except queue.Empty:
            return None
        if index is None:
            self._jobs.put(None)  # a worker's stop sentinel: give it back
        return index

    def _next_message(self, *, block: bool) -> tuple[Any, ...] | None:
        """The next worker message; None at once when not blocking and there is none."""
        while True:
            try:
                return self._results.get(timeout=_POLL_S) if block else self._results.get_nowait()
            except queue.Empty:
                dead = [p for p in self._processes if p.exitcode not in (None, 0)]
                # Workers that ran out of episodes exit cleanly: only a wait for a result
                # that none of them is left to send is an error.
                ended = block and all(p.exitcode is not None for p in self._processes)
                if dead or ended:
                    codes = ", ".join(f"{p.name} exit code {p.exitcode}" for p in self._processes)
                    raise WorkerError(
                        f"worker process(es) ended before the run did ({codes})"
                    ) from None
                if not block:
                    return None

    def close(self) -> None:
        """Stop the workers at once and free the queues.

        After a whole run the workers hold nothing of it (every result is in, episode videos
        are closed before their result is sent), so they are not left to shut their
        interpreters down: that would only add to the run's wall time.
        """
        if self._closed:
            return
        self._closed = True
        for process in self._processes:
            if process.is_alive():
                process.terminate()
        for process in self._processes:
            process.join(timeout=_KILL_AFTER_S)
            if process.is_alive():
                process.kill()
                process.join()
        for q in (self._setups, self._jobs, self._results):
            q.close()
            q.cancel_join_thread()
