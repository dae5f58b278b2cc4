"""The rows' env steps of one control step: `step_env` (one row's, timed, its rollout
exception kept as a traceback) and `StepThreads.step` (every row's, on threads).

A MuJoCo step releases the GIL and every row has its own model and data, so the rows of a
batch step side by side on `sim_threads` threads (`step_threads`): the calling thread steps
the first block of rows and each pool thread one further block, contiguous, so that a
control step hands work to each thread once, not once per row. The results are the same
bit for bit, whatever the count: each row's step reads and writes only its own env.
"""

from __future__ import annotations

import contextlib
import itertools
import time
import traceback
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    from dexdash.env import Env

__all__ = ["StepThreads", "Stepped", "step_env", "step_threads"]


class Stepped(NamedTuple):
    """One row's env step: what it returned, or the traceback of a rollout exception (a
    tuple: made at every step of every row)."""

    returned: tuple[Any, float, bool, dict[str, Any]] | None
    sim_s: float
    error: str | None = None


def step_env(env: Env, action: Any) -> Stepped:
    t1 = time.perf_counter()
    try:
        returned = env.step(action)
    except tuple(env.rollout_exceptions):
        return Stepped(None, time.perf_counter() - t1, traceback.format_exc())
    return Stepped(returned, time.perf_counter() - t1)


def _step_block(envs: Sequence[Env], actions: Sequence[Any]) -> list[Stepped]:
    return [step_env(env, action) for env, action in zip(envs, actions, strict=True)]


class StepThreads:
    """`count` threads that step a batch's rows: this one and `count - 1` of `pool`."""

    def __init__(self, pool: ThreadPoolExecutor, count: int) -> None:
        self._pool = pool
        self.count = count

    def step(self, envs: Sequence[Env], actions: Sequence[Any]) -> list[Stepped]:
        """Each env stepped with its action, in one contiguous block of rows per thread."""
        n = len(envs)
        blocks = min(self.count, n)
        bounds = [n * k // blocks for k in range(blocks + 1)]
        futures = [
            self._pool.submit(_step_block, envs[a:b], actions[a:b])
            for a, b in itertools.pairwise(bounds[1:])
        ]
        out = _step_block(envs[: bounds[1]], actions[: bounds[1]])
        for future in futures:
            out += future.result()
        return out


@contextlib.contextmanager
def step_threads(envs: Sequence[Env], sim_threads: int) -> Iterator[StepThreads | None]:
    """The threads that step the rows' envs (None: this thread steps them): `sim_threads`
    at most, one per env, none for one env or for envs whose step renders."""
    if sim_threads <= 1 or len(envs) <= 1:
        yield None
        return
    # An env whose step renders (images, a point cloud) is stepped on this thread: its GL
    # context is current here. Any other env says so by lacking `renders_in_step`.
    if any(getattr(env, "renders_in_step", True) for env in envs):
        yield None
        return
    count = min(sim_threads, len(envs))
    with ThreadPoolExecutor(count - 1, thread_name_prefix="dexdash-sim") as pool:
        yield StepThreads(pool, count)
