"""`RowBatcher`: the one thread that runs a served policy, a batch of rows per call.

Sessions submit one request each (its row, its observation, the episode's seed on its
first step) and wait for the action. The thread takes the first request waiting, then
more until every connected session has one waiting or `wait_s` has passed since the
first, and acts for them all in one `policy.act_rows` call (a diffusion policy denoises
the rows whose queue is empty in one forward). A lone client never waits: its request is
the whole batch. Every call into the policy happens on this thread.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dexdash.policy.base import Policy, RowRestartPolicy, RowSubsetPolicy

__all__ = ["Acted", "RowBatcher", "ServablePolicy"]


@runtime_checkable
class ServablePolicy(Policy, RowSubsetPolicy, RowRestartPolicy, Protocol):
    """A policy a server can run: its rows act a few at a time and restart one at a time
    (dexdash's diffusion and BC policies)."""


@dataclass(frozen=True)
class Acted:
    """One row's action, how long the policy call took and how many rows it served."""

    action: np.ndarray
    infer_s: float
    batch_size: int


@dataclass(eq=False)
class _Request:
    row: int
    obs: Mapping[str, Any]
    seed: int | None
    future: concurrent.futures.Future[Acted] = field(default_factory=concurrent.futures.Future)


class RowBatcher:
    """Batches the requests of a served policy's rows (see the module docstring)."""

    def __init__(
        self, policy: ServablePolicy, *, wait_s: float, sessions: Callable[[], int]
    ) -> None:
        self.policy = policy
        self.wait_s = wait_s
        self._sessions = sessions
        self._queue: queue.SimpleQueue[_Request | None] = queue.SimpleQueue()
        self.batch_sizes: list[int] = []  # every call's rows (the bench reads them)
        self._thread = threading.Thread(target=self._run, name="dexdash-policy-batcher")
        self._thread.daemon = True
        self._thread.start()

    def submit(
        self, row: int, obs: Mapping[str, Any], *, seed: int | None
    ) -> concurrent.futures.Future[Acted]:
        """Ask for `row`'s action on `obs`; `seed` (its episode's first step) restarts the
        row's episode with that seed first."""
        request = _Request(row, obs, seed)
        self._queue.put(request)
        return request.future

    def close(self) -> None:
        """Stop the thread once the requests already submitted are answered."""
        self._queue.put(None)
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while True:
            first = self._queue.get()
            if first is None:
                return
            batch = [first]
            deadline = time.monotonic() + self.wait_s
            stop = False
            while len(batch) < self._sessions():
                timeout = deadline - time.monotonic()
                if timeout <= 0:
                    break
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    break
                if item is None:
                    stop = True
                    break
                batch.append(item)
            self._act(batch)
            if stop:
                return

    def _act(self, batch: list[_Request]) -> None:
        try:
            for request in batch:
                if request.seed is not None:
                    self.policy.restart_row(request.row, index=0, seed=request.seed)
            t0 = time.perf_counter()
            actions = self.policy.act_rows([r.row for r in batch], [r.obs for r in batch])
            infer_s = time.perf_counter() - t0
        except Exception as exc:  # told to every session of the batch, which sends it on
            for request in batch:
                request.future.set_exception(exc)
            return
        self.batch_sizes.append(len(batch))
        for request, action in zip(batch, actions, strict=True):
            request.future.set_result(Acted(np.asarray(action), infer_s, len(batch)))
