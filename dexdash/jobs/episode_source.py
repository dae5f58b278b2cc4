"""Where a pool's episodes come from: `EpisodeSource`, as the supervisor of a pool sees it.

A pool's workers claim episodes from a source and report each outcome to it; when a worker
ends before it reported (killed, crashed, stopped), the supervisor puts back what it held:
`retry` an episode it was running (queued again while it has had fewer than
`max_attempts` attempts, else failed), `give_back` the rest. Two sources implement it:

- `StoreSource`: the server's job store (`dexdash.jobs.store.Store`); the workers of
  `dexdash.jobs.local_pool` and `dexdash.jobs.ray_pool` claim from it and record into it
  themselves, and its writes may fail (a full disk): the supervisor then owes them;
- `dexdash.jobs.eval_pool.MemorySource`: the episodes of one `dexdash eval --workers N`
  run, in the calling process, which serves its workers' claims over their pipes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Protocol

from dexdash.jobs.disk_space import give_back
from dexdash.jobs.errors import StateError, UnknownEpisodeError, UnknownJobError
from dexdash.jobs.store import Store

__all__ = ["EpisodeSource", "StoreSource"]


class EpisodeSource(Protocol):
    """What a pool's supervisor needs of where its episodes come from."""

    def retry(self, worker: str, job_id: str, index: int, *, error: str, max_attempts: int) -> None:
        """Episode `index` of `job_id` was running on `worker`, which died (`error`): queue it
        again while it has had fewer than `max_attempts` attempts, else fail it."""
        ...

    def give_back(self, worker: str, uncounted: Mapping[tuple[str, int], str]) -> None:
        """Put every episode `worker` still holds back in the queue; those in `uncounted`
        (job id, index: reason) without counting the attempt."""
        ...


class StoreSource:
    """The server's job store as a pool's `EpisodeSource`."""

    def __init__(self, store: Store) -> None:
        self.store = store

    def retry(self, worker: str, job_id: str, index: int, *, error: str, max_attempts: int) -> None:
        # Unless the worker did record the episode before it died:
        with contextlib.suppress(StateError, UnknownJobError, UnknownEpisodeError):
            self.store.fail_episode(
                job_id, index, error=error, retry=True, max_attempts=max_attempts, worker=worker
            )

    def give_back(self, worker: str, uncounted: Mapping[tuple[str, int], str]) -> None:
        give_back(self.store, worker, uncounted)

    def close(self) -> None:
        self.store.close()
