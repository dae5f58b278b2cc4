"""The slow part of a submission, kept off the request handlers.

Fetching a job's agent from a URL or asking its robot agent whether it is up can take as
long as the other end likes. Those calls run here, in a few threads of their own and for a
bounded time, while the request that asked awaits them; every other request (`GET
/api/health` included) is served meanwhile. A call that outlasts its time is a
`ResolveTimeout` (504); one still queued is dropped.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Callable
from typing import TypeVar

from dexdash.errors import DexdashError

__all__ = ["ResolveTimeout", "Resolver"]

T = TypeVar("T")


class ResolveTimeout(DexdashError, TimeoutError):
    """A submission's download or robot check did not finish in time."""


class Resolver:
    """At most `threads` slow calls at a time, each awaited for at most `timeout_s`."""

    def __init__(self, *, threads: int, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=threads, thread_name_prefix="dexdash-resolve"
        )

    async def run(self, what: str, fn: Callable[[], T]) -> T:
        """`fn()` in a resolver thread; ResolveTimeout naming `what` when it takes longer."""
        future = self._executor.submit(fn)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), self.timeout_s)
        except TimeoutError:
            future.cancel()  # still queued: never runs; running: its own timeouts end it
            raise ResolveTimeout(
                f"{what} did not finish within {self.timeout_s:g} s; try again later, or "
                "check that it answers"
            ) from None

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
