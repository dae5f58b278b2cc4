"""The one loop of a pool's worker: `WorkerLoop` claims episodes, runs them on the runner of
their job (kept loaded for the job's next episodes) and hands each outcome over.

Every local worker runs it: the server's (`dexdash.jobs.worker.Worker`, whose side is the
job store: `StoreSide`) and `dexdash eval --workers N`'s (`dexdash.jobs.eval_worker`, whose
side is its pipe to the calling process). What the loop does is the same for both: claim
when it may; load the job's runner once (the last `max_cached_jobs` jobs stay loaded);
run its episodes in lockstep over the plan's `batch_size` rows, each free row claiming the
job's next episode; give every outcome to the side the moment it ends; and end an episode
that cannot finish as its cause says. Where the episodes come from and where their
outcomes, failures and re-queues go is the side's (`WorkSide`).

How an episode ends besides an outcome: its job is cancelled (`EpisodeCancelled`: failed,
without an error file); the worker must stop (`EpisodeInterrupted`: the side puts it back);
the process that ran it is gone (`WorkerLost`: still claimed, the pool retries it); loading
the job fails (`WorkSide.load_failed`) or its batch raises (`WorkSide.batch_failed`: every
episode in it ends with the traceback); its stored seed is not the plan's (failed).
"""

from __future__ import annotations

import contextlib
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Generic, Protocol, TypeVar

from dexdash.io.disk import DiskFullError
from dexdash.jobs.episode_runner import EpisodeCancelled, EpisodeInterrupted, WorkerLost

if TYPE_CHECKING:
    from dexdash.rollout.local_runner import EpisodeRunner
    from dexdash.rollout.operator import Operator
    from dexdash.rollout.plan import RunPlan
    from dexdash.rollout.planned import EpisodeOutcome

__all__ = [
    "DISK_POLL_S",
    "IDLE_POLL_S",
    "MAX_CACHED_JOBS",
    "Claim",
    "Loaded",
    "WorkSide",
    "WorkerLoop",
]

MAX_CACHED_JOBS = 2
IDLE_POLL_S = 0.1
DISK_POLL_S = 1.0  # how often a worker looks again at a disk below its guard


class Claim(Protocol):
    """A claimed episode: its job, its index, the seed it is stored with."""

    @property
    def job_id(self) -> str: ...

    @property
    def index(self) -> int: ...

    @property
    def seed(self) -> int: ...


class Loaded(Protocol):
    """A job as a worker keeps it loaded: its plan, the runner of its episodes and, for a
    real robot, its operator (`dexdash.jobs.loaded_job.LoadedJob` on the server)."""

    @property
    def plan(self) -> RunPlan: ...

    @property
    def runner(self) -> EpisodeRunner: ...

    @property
    def operator(self) -> Operator | None: ...

    def close(self) -> None: ...


C = TypeVar("C", bound=Claim)
L = TypeVar("L", bound=Loaded)


class WorkSide(Protocol[C, L]):
    """Where a worker's episodes come from and their ends go (the job store, or the pipe to
    `dexdash eval`'s process)."""

    def may_claim(self) -> bool:
        """Whether the worker may claim now (not while the disk is below its guard)."""
        ...

    def claim(self, worker: str, *, job_id: str | None = None) -> C | None:
        """The next episode for `worker` (of `job_id` only: a batch's free row), or None;
        `DiskFullError` when the claim found no space."""
        ...

    def waiting(self, reason: str) -> None:
        """A claim found no space (`reason`): the worker waits for it."""
        ...

    def finished(self, job_id: str) -> bool:
        """Whether the job has ended (its loaded runner is dropped)."""
        ...

    def load(self, job_id: str, check_stop: Callable[[], None]) -> L:
        """The job's plan, loaded: its runner calls `check_stop` before every control step."""
        ...

    def cancelled(self, job_id: str) -> bool: ...

    def record(self, loaded: L, claim: C, outcome: EpisodeOutcome) -> None:
        """The episode ended with `outcome`."""
        ...

    def fail(self, claim: C, error: str, *, error_file: bool = True) -> None:
        """The episode failed with `error` (written to its error file when `error_file`)."""
        ...

    def load_failed(self, claim: C, exc: Exception) -> None:
        """The job could not be loaded for episode `claim` (`exc`, being handled)."""
        ...

    def batch_failed(self, claim: C, exc: Exception) -> None:
        """The batch episode `claim` ran in raised `exc` (being handled)."""
        ...

    def interrupted(self) -> None:
        """The worker stops with episodes it was running: put them back."""
        ...


def _never() -> bool:
    return False


def _seed_mismatch(claim: Claim, plan: RunPlan) -> str:
    return (
        f"episode {claim.index} is stored with seed {claim.seed}, but the job's base "
        f"seed {plan.seed} gives {plan.episode_seed(claim.index)}; the job was not created "
        "by this server"
    )


class WorkerLoop(Generic[C, L]):
    """Runs the episodes of `side` as worker `name` until `should_stop()` (asked between
    episodes) or `must_abandon()` (asked before every control step too: the running
    episodes go back). `idle(seconds)` waits while nothing is claimed; `tell(kind, claim)`
    is told of each claim ("claimed") and of its end ("released", once the side has it)."""

    def __init__(
        self,
        side: WorkSide[C, L],
        name: str,
        *,
        should_stop: Callable[[], bool] = _never,
        must_abandon: Callable[[], bool] = _never,
        idle: Callable[[float], object] = time.sleep,
        tell: Callable[[str, C], None] | None = None,
        idle_poll_s: float = IDLE_POLL_S,
        max_cached_jobs: int = MAX_CACHED_JOBS,
    ) -> None:
        self.side = side
        self.name = name
        self._should_stop = should_stop
        self._must_abandon = must_abandon
        self._idle = idle
        self._tell_side = tell
        self._idle_poll_s = idle_poll_s
        self._max_cached_jobs = max(1, int(max_cached_jobs))
        self._loaded: OrderedDict[str, L] = OrderedDict()
        self._running_job: str | None = None

    # -- the loop

    def run(self) -> None:
        """Claim and run episodes until `should_stop()` (or `must_abandon()`)."""
        try:
            while not (self._should_stop() or self._must_abandon()):
                if not self.side.may_claim():
                    self._idle(DISK_POLL_S)
                    continue
                try:
                    claim = self.side.claim(self.name)
                except DiskFullError as exc:
                    self.side.waiting(str(exc))
                    self._idle(DISK_POLL_S)
                    continue
                if claim is None:
                    self._idle(self._idle_poll_s)
                    continue
                self.run_claimed(claim)
        except EpisodeInterrupted:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Close every loaded job's runner."""
        while self._loaded:
            _, loaded = self._loaded.popitem()
            with contextlib.suppress(Exception):
                loaded.close()

    def run_claimed(self, claim: C) -> None:
        """Run an episode this worker has claimed and hand over how it ended. Raises
        `EpisodeInterrupted` (after its episodes are put back) when the worker must stop."""
        self._tell("claimed", claim)
        try:
            self._run(claim)
        except WorkerLost:
            raise  # still claimed: the pool retries it, as it does a dead process's
        except EpisodeInterrupted:
            try:
                self.side.interrupted()  # may raise (a full disk): the pool owes it then
            finally:
                self._tell("released", claim)
            raise
        except BaseException:
            self._tell("released", claim)
            raise
        self._tell("released", claim)

    # -- one episode

    def _tell(self, kind: str, claim: C) -> None:
        if self._tell_side is not None:
            self._tell_side(kind, claim)

    def _check_stop(self) -> None:
        if self._must_abandon():
            raise EpisodeInterrupted(f"worker {self.name} is stopping")
        job_id = self._running_job
        if job_id is not None and self.side.cancelled(job_id):
            raise EpisodeCancelled(
                f"cancelled: job {job_id} was cancelled (or failed) while this episode ran; "
                "it stopped before its next control step"
            )

    def _job(self, job_id: str) -> L:
        loaded = self._loaded.get(job_id)
        if loaded is not None:
            self._loaded.move_to_end(job_id)
            return loaded
        for other in [j for j in self._loaded if self.side.finished(j)]:
            self._drop(other)
        loaded = self.side.load(job_id, self._check_stop)
        self._loaded[job_id] = loaded
        while len(self._loaded) > self._max_cached_jobs:
            self._drop(next(iter(self._loaded)))
        return loaded

    def _drop(self, job_id: str) -> None:
        loaded = self._loaded.pop(job_id, None)
        if loaded is not None:
            with contextlib.suppress(Exception):
                loaded.close()

    def _run(self, claim: C) -> None:
        self._running_job = claim.job_id  # a cancel also ends waiting for the operator
        try:
            loaded = self._job(claim.job_id)
        except EpisodeCancelled as exc:
            self.side.fail(claim, str(exc), error_file=False)
            return
        except EpisodeInterrupted:
            raise  # put back by run_claimed
        except Exception as exc:
            self.side.load_failed(claim, exc)
            return
        finally:
            self._running_job = None
        self._run_episodes(loaded, claim)

    def _run_episodes(self, loaded: L, first: C) -> None:
        """Episode `first` and, with `plan.batch_size` > 1 rows, more of its job in lockstep
        (the runner's `run`: `dexdash.rollout.planned.run_plan`): a row that frees claims
        the job's next episode, and each episode is handed over the moment it ends. What
        stops the batch (a cancel, a stop, an error) ends every episode in it as it would
        end one."""
        job_id, plan = first.job_id, loaded.plan
        in_flight: dict[int, C] = {}

        def claims() -> Iterator[int]:
            claim: C | None = first
            while claim is not None:
                if claim.seed != plan.episode_seed(claim.index):
                    self.side.fail(claim, _seed_mismatch(claim, plan))
                else:
                    in_flight[claim.index] = claim
                    yield claim.index
                if plan.batch_size == 1 or self._should_stop() or self._must_abandon():
                    return
                if not self.side.may_claim():
                    return
                try:
                    claim = self.side.claim(self.name, job_id=job_id)
                except DiskFullError:
                    return
                if claim is not None:
                    self._tell("claimed", claim)

        self._running_job = job_id
        lost = False
        try:
            for outcome in loaded.runner.run(claims(), operator=loaded.operator):
                claim = in_flight.pop(outcome.result.stats.index)
                try:
                    self.side.record(loaded, claim, outcome)
                finally:
                    if claim is not first:  # `first` is released by run_claimed
                        self._tell("released", claim)
        except EpisodeCancelled as exc:
            for claim in in_flight.values():
                self.side.fail(claim, str(exc), error_file=False)
        except EpisodeInterrupted:
            raise  # put back by run_claimed
        except WorkerLost:
            lost = True  # its episodes stay claimed: the pool retries them
            raise
        except Exception as exc:
            self._drop(job_id)  # the envs or policy may be in a bad state
            for claim in in_flight.values():
                self.side.batch_failed(claim, exc)
        finally:
            self._running_job = None
            for claim in in_flight.values():
                if claim is not first and not lost:
                    self._tell("released", claim)
