"""A worker's view of the disk its job files go to (`dexdash.io.disk`): whether it may claim,
whether a failure came from a full disk, store writes retried while it is full, and an
episode that found no space put back in the queue (the attempt does not count).

A worker that must stop while such a re-queue waits for space leaves the episode running;
it reports it ("uncounted", with the reason) so that whoever re-queues it then, the worker
itself or its pool (`give_back`), does not count the attempt either."""

from __future__ import annotations

import contextlib
import sys
import traceback
from collections.abc import Callable, Mapping
from dataclasses import KW_ONLY, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from dexdash.io.disk import DiskFullError, DiskGuard, free_mb, is_disk_full
from dexdash.jobs.artifacts import JobFiles
from dexdash.jobs.episode_runner import EpisodeInterrupted
from dexdash.jobs.errors import StateError, UnknownEpisodeError, UnknownJobError

if TYPE_CHECKING:
    from dexdash.jobs.records import EpisodeRow
    from dexdash.jobs.store import Store

__all__ = ["DiskSpace", "Report", "give_back"]

# How a worker tells its pool of its episodes: (kind, job_id, index, reason). Kinds:
# "claimed", "released" (recorded), "uncounted" (its no-space re-queue is still owed).
Report = Callable[[str, str, int, str | None], None]

_MAX_STORE_RETRY_S = 5.0  # the longest wait between tries of a store write on a full disk

_T = TypeVar("_T")


def _say(text: str) -> None:
    """Tell the server's log, unless the log is on the full disk too: a line it cannot take
    must not keep an episode from going back to the queue (left running, its attempt would
    count when it is re-queued at the worker's end)."""
    with contextlib.suppress(OSError):
        print(text, file=sys.stderr)


@dataclass(eq=False)
class DiskSpace:
    """The disk of worker `name`'s `runs_dir`, against its `guard` (None: no bound); `idle`
    waits, `must_abandon` says whether the worker must stop, `report` tells its pool."""

    store: Store
    runs_dir: Path
    name: str
    guard: DiskGuard | None
    _: KW_ONLY
    idle: Callable[[float], object]
    must_abandon: Callable[[], bool]
    report: Report | None = None
    # Episodes whose no-space re-queue the worker stopped waiting for: their reasons.
    uncounted: dict[tuple[str, int], str] = field(default_factory=dict, init=False)
    reason: str | None = field(default=None, init=False)  # why it is not claiming, while not
    stale_stats: set[str] = field(default_factory=set, init=False)  # their stats.json found none

    def ok(self) -> bool:
        """Whether there is space to claim (the guard's bound); once there is again, the
        `stats.json` files that found none are rewritten."""
        if self.guard is not None:
            state = self.guard.state()
            if not state.ok:
                self.waiting(state.reason() or "the disk is full")
                return False
        if self.reason is not None:
            _say(f"dexdash worker {self.name}: claiming again: there is space")
            self.reason = None
        for job_id in sorted(self.stale_stats):
            try:
                JobFiles(self.runs_dir, job_id).write_stats(self.store)
            except Exception as exc:
                if not is_disk_full(exc):
                    raise
                self.waiting(str(exc))
                return False
            self.stale_stats.discard(job_id)
        return True

    def waiting(self, reason: str) -> None:
        if self.reason is None:  # said once, when it starts waiting
            _say(f"dexdash worker {self.name}: not claiming: {reason}")
        self.reason = reason

    def out_of_space(self, exc: BaseException) -> bool:
        """Whether `exc` came from a full disk: it says so, or it came while the disk is
        below the guard (a video encoder that lost its output says only "broken pipe")."""
        if is_disk_full(exc):
            return True
        return self.guard is not None and not self.guard.state().ok

    def until_recorded(self, write: Callable[[], _T]) -> _T:
        """The store write `write`, tried again with backoff while the disk is full; raises
        `EpisodeInterrupted` if the worker must stop meanwhile (the pool re-queues)."""
        delay = 0.25
        while True:
            try:
                return write()
            except DiskFullError as exc:
                if self.must_abandon():
                    raise EpisodeInterrupted(f"worker {self.name} is stopping") from exc
                self.waiting(str(exc))
                self.idle(delay)
                delay = min(_MAX_STORE_RETRY_S, delay * 2)

    def requeue_or_fail(
        self, episode: EpisodeRow, exc: Exception, fail: Callable[[EpisodeRow, str], None]
    ) -> None:
        """`episode` raised `exc` (called in its `except` block): queued again when it came
        from a full disk, else `fail`ed with the traceback."""
        if self.out_of_space(exc):
            self.requeue(episode, exc)
        else:
            fail(episode, traceback.format_exc())

    def requeue(self, episode: EpisodeRow, exc: BaseException) -> None:
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        reason = (
            f"no space left in RUNS_DIR {self.runs_dir}: {free_mb(self.runs_dir):.0f} MB free "
            f"({type(exc).__name__}: {detail}); the episode is queued again and runs once "
            "there is space"
        )
        self.waiting(reason)
        _say(
            f"dexdash worker {self.name}: episode {episode.index} of job {episode.job_id} "
            f"queued again: {reason}"
        )
        try:
            self.until_recorded(
                lambda: self.store.requeue_episode(
                    episode.job_id, episode.index, worker=self.name, reason=reason
                )
            )
        except EpisodeInterrupted:
            self.uncounted[(episode.job_id, episode.index)] = reason
            if self.report is not None:
                self.report("uncounted", episode.job_id, episode.index, reason)
            raise

    def give_back(self) -> None:
        """Put the worker's running episodes back in the queue as it stops (`give_back`)."""
        give_back(self.store, self.name, self.uncounted)
        self.uncounted.clear()


def give_back(store: Store, worker: str, uncounted: Mapping[tuple[str, int], str]) -> None:
    """Put `worker`'s running episodes back in the queue: those in `uncounted` (they found
    no space) with their reason, the attempt not counted; the others counted."""
    for (job_id, index), reason in sorted(uncounted.items()):
        # Unless it is no longer the worker's (recorded, or re-queued already):
        with contextlib.suppress(StateError, UnknownJobError, UnknownEpisodeError):
            store.requeue_episode(job_id, index, worker=worker, reason=reason)
    store.requeue_running(worker=worker)
