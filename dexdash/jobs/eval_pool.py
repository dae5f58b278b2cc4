"""`EvalPool`: the pool of `dexdash eval --workers N` (`dexdash.evaluate(workers=N)`).

The server's supervised local processes (`dexdash.jobs.supervisor`,
`dexdash.jobs.processes`) with the episodes of one run as their source: a `MemorySource`
in the calling process, which answers its workers' claims over their pipes. So, as on the
server, a worker that dies is replaced (with backoff when it dies again and again) and the
episode it was running is retried, up to `max_attempts` attempts; an episode that raises
ends the run with its traceback (`WorkerError`), as the same error would every time.

A worker's start-up is seconds of CPU (an interpreter and, for a checkpoint, torch). The
workers start before the calling process loads its own agent, import what that agent needs
meanwhile (`EvalPool(n, agent=...).start()`) and get their plan once the caller knows it
(`load(plan)`), so a fresh `dexdash eval --workers 2` spends its start-up once, not twice
in a row. Each loads the plan once on the runner of the server's local workers
(`LocalRunner`) and runs their loop (`dexdash.jobs.worker_loop`, its side the pipe:
`dexdash.jobs.eval_worker`), claiming an index whenever one of its rows is free; outcomes
come back as they finish, in any order. The calling process runs its share from the first episode
(`run(indices, local=...)`), so no core idles while a worker loads. Episode `i` always runs
with `plan.episode_seed(i)`, so the process that runs it and the order do not change it.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import threading
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

from dexdash.errors import DexdashError
from dexdash.jobs import processes
from dexdash.jobs.eval_worker import IN_BATCH, WorkerStart, eval_worker_main
from dexdash.jobs.processes import ProcessSlot, describe_exit
from dexdash.jobs.supervisor import DEFAULT_MAX_ATTEMPTS, SupervisedPool
from dexdash.rollout.local_runner import RUN_NAME, LiveView
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import EpisodeOutcome

__all__ = ["EvalPool", "MemorySource", "WorkerError"]

_KILL_AFTER_S = 5.0  # how long a terminated worker gets before it is killed
_LOCAL = "local"  # the calling process, as a claimant


class WorkerError(DexdashError, RuntimeError):
    """A worker process failed: its traceback is part of the message."""


class MemorySource:
    """The episodes of one run as an `EpisodeSource` (its job id is `RUN_NAME`): the
    queued indices, who runs which, how many attempts each had. `failed(error)` is told of
    an episode that ran out of attempts. Thread-safe: the calling process claims from it
    while the pool's supervisor serves its workers."""

    def __init__(self, failed: Callable[[WorkerError], None]) -> None:
        self._failed = failed
        self._lock = threading.Lock()
        self._queued: deque[int] = deque()
        self._running: dict[int, str] = {}
        self._attempts: Counter[int] = Counter()
        self.opened = False  # claims wait until the run's indices are added

    def add(self, indices: Iterable[int]) -> None:
        with self._lock:
            self._queued.extend(indices)
            self.opened = True

    def claim(self, worker: str) -> int | None:
        """The next queued index for `worker`, or None when none is queued."""
        with self._lock:
            if not self._queued:
                return None
            index = self._queued.popleft()
            self._running[index] = worker
            self._attempts[index] += 1
            return index

    def attempts(self, index: int) -> int:
        """The attempts episode `index` had (a claim is one)."""
        with self._lock:
            return self._attempts[index]

    def done(self, index: int) -> None:
        with self._lock:
            self._running.pop(index, None)

    def drop_queued(self) -> list[int]:
        """Take every queued index out of the queue (the run stops early)."""
        with self._lock:
            dropped = list(self._queued)
            self._queued.clear()
            return dropped

    def retry(self, worker: str, job_id: str, index: int, *, error: str, max_attempts: int) -> None:
        with self._lock:
            if self._running.get(index) != worker:
                return  # its outcome came in before the worker died
            del self._running[index]
            attempts = self._attempts[index]
            if attempts < max_attempts:
                self._queued.appendleft(index)
                return
        self._failed(WorkerError(f"{error}; it had {attempts} of {max_attempts} attempts"))

    def give_back(self, worker: str, uncounted: Mapping[tuple[str, int], str]) -> None:
        with self._lock:
            held = sorted(i for i, w in self._running.items() if w == worker)
            for index in reversed(held):
                del self._running[index]
                self._queued.appendleft(index)
                if (RUN_NAME, index) in uncounted:
                    self._attempts[index] -= 1


class _EvalSlot(ProcessSlot):
    def __init__(self, index: int) -> None:
        super().__init__(index)
        self.wants = 0  # claims its worker waits for an answer to
        self.finished = False  # its worker was told that nothing is left, or it failed


class EvalPool(SupervisedPool[_EvalSlot]):
    """`n_workers` spawned processes running the episodes of one plan.

    They start with `start()` and import what `agent` needs; `load(plan)` tells them the
    plan to load (it must be `agent`'s) and where its files go. A pool closed before that
    stops its workers where they are.
    """

    def __init__(
        self, n_workers: int, *, agent: str, max_attempts: int = DEFAULT_MAX_ATTEMPTS
    ) -> None:
        super().__init__(n_workers, _EvalSlot, max_attempts=max_attempts, grace_s=0.0)
        self._agent = agent
        self._ctx = mp.get_context("spawn")
        self._results: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._memory = MemorySource(failed=lambda error: self._results.put(("error", error)))
        self._source = self._memory
        self._setup: WorkerStart | None = None

    def start(self) -> None:
        """Spawn the workers (they import what the agent needs, then wait for `load`) and
        the supervisor thread."""
        self._check_not_started()
        with self._lock:
            for slot in self._slots:
                self._spawn(slot)
        self._start_supervisor()

    def load(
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
        if self._setup is not None:
            raise RuntimeError("the pool's workers have their setup already (a plan)")
        if plan.agent != self._agent:
            raise ValueError(
                f"the pool's workers were started for agent {self._agent!r}, not {plan.agent!r}"
            )
        setup = WorkerStart(
            plan=plan,
            video_dir=None if video_dir is None else os.fspath(video_dir),
            keep_frames=keep_frames,
            live=live,
            rows=rows,
            sim_threads=sim_threads,
        )
        with self._lock:
            self._setup = setup
            for slot in self._slots:
                if slot.process is not None and slot.restart_at is None:
                    _send(slot, setup)

    def run(
        self,
        indices: list[int],
        *,
        local: Callable[[Iterator[int]], Iterator[EpisodeOutcome]] | None = None,
        stop: Callable[[], bool] | None = None,
    ) -> Iterator[EpisodeOutcome]:
        """Yield the outcome of every index as it finishes (any order).

        `local(taken)` runs episodes in the calling process: it gets an iterator over the
        indices this process claims (lazily: one per free row), from the start, while the
        workers are still loading, and the workers' results are collected between its own.
        It leaves at least one episode per worker, so that a run the caller could finish
        alone before the workers are up still ends in parallel. Once `stop()` is true
        (checked after each outcome) the queued indices are dropped; those running finish
        and are yielded. A worker that raises, or an episode that ran out of attempts, ends
        the run with a `WorkerError` holding the reason.
        """
        if self._setup is None:
            raise RuntimeError("EvalPool.run before load(plan): the workers wait for it")
        pending = set(indices)
        self._memory.add(indices)
        taken = 0
        stopped = False

        def take() -> Iterator[int]:
            nonlocal taken
            while not stopped and len(indices) - taken > self.n_workers:
                index = self._memory.claim(_LOCAL)
                if index is None:
                    return
                taken += 1
                yield index

        def received(outcome: EpisodeOutcome) -> EpisodeOutcome:
            nonlocal stopped
            self._memory.done(outcome.result.stats.index)
            pending.discard(outcome.result.stats.index)
            if not stopped and stop is not None and stop():
                stopped = True
                pending.difference_update(self._memory.drop_queued())
            return outcome

        if local is not None:
            for outcome in local(take()):
                yield received(outcome)
                while not self._results.empty():
                    yield received(self._result())
        while pending:
            yield received(self._result())

    def _result(self) -> EpisodeOutcome:
        kind, payload = self._results.get()
        if kind == "error":
            raise payload
        return payload

    # -- the supervisor thread (`_lock` held)

    def _spawn(self, slot: _EvalSlot) -> None:
        slot.begin(self._prefix)
        slot.wants, slot.finished = 0, False
        slot.start(
            self._ctx, eval_worker_main, (self._agent,), duplex=True, name="dexdash-eval-worker"
        )
        if self._setup is not None:
            _send(slot, self._setup)

    def _wait(self, timeout_s: float) -> None:
        live = [s for s in self._slots if not s.finished]
        processes.wait(live, timeout_s, idle=self._closing.wait)

    def _poll(self, slot: _EvalSlot) -> tuple[str, int | None] | None:
        for message in slot.messages():
            self._receive(slot, message)
        if self._memory.opened:
            while slot.wants and not slot.finished:
                index = self._memory.claim(slot.name)
                slot.wants -= 1
                _send(slot, index)
                if index is None:
                    slot.finished = True  # its runs end once its rows are done
                else:
                    slot.note("claimed", RUN_NAME, index)
        code = slot.process.exitcode
        if code is None or (slot.finished and code == 0):
            return None
        slot.conn.close()
        slot.finished = False
        return describe_exit(code), slot.process.pid

    def _receive(self, slot: _EvalSlot, message: tuple[Any, ...]) -> None:
        kind, index, payload = message
        if kind == "claim":
            slot.wants += 1
        elif kind == "done":  # recorded before its worker's end is seen: never retried
            self._memory.done(index)
            slot.note("released", RUN_NAME, index)
            self._results.put(("done", payload))
        else:  # "failed": the run ends with it
            slot.finished = True
            where = (
                "while loading its env and policy" if index is None
                else "in its batch of episodes" if index == IN_BATCH
                else f"in episode {index}"
            )  # fmt: skip
            error = WorkerError(f"worker (pid {slot.pid}) failed {where}:\n{payload}")
            self._results.put(("error", error))

    def _died(self, slot: _EvalSlot, cause: str) -> None:
        if slot.deaths > self.max_attempts:  # it will not start: nobody is left to run them
            error = f"worker {slot.name} died {slot.deaths} times in a row (last: {cause})"
            self._results.put(("error", WorkerError(error)))

    def close(self, *, grace_s: float | None = None) -> None:
        """Stop the workers at once: after a whole run they hold nothing of it (every result
        is in, episode videos are closed before their result is sent), so they are not left
        to shut their interpreters down: that would only add to the run's wall time.
        Idempotent."""
        if self._thread is None or self._closing.is_set():
            return
        self._closing.set()
        with self._lock:
            for slot in self._slots:  # their ends wake the supervisor at once
                if slot.process is not None and slot.process.is_alive():
                    slot.process.terminate()
        self._thread.join()
        self._stop_workers(0.0)

    def _stop_workers(self, grace_s: float) -> None:
        live = [s.process for s in self._slots if s.process is not None]
        for process in live:
            if process.is_alive():
                process.terminate()
        for process in live:
            process.join(timeout=_KILL_AFTER_S)
            if process.is_alive():
                process.kill()
                process.join()
        for slot in self._slots:
            if slot.conn is not None:
                slot.conn.close()


def _send(slot: ProcessSlot, message: Any) -> None:
    with contextlib.suppress(OSError):  # it has ended: the supervisor sees it
        slot.conn.send(message)
