"""Two lanes for a batch: one group's policy forward runs beside the other group's env steps.

A batch of B rows in lockstep leaves the cores idle in turn: while the policy's network
runs (one torch thread) nothing steps, and while the rows step the network waits for their
observations. With two lanes, `run_rows` runs 2B envs as two groups of B rows, each a
lockstep batch of its own, and a policy-lane thread runs one group's forward while this
thread steps the other group (its physics releases the GIL, and so does torch's forward).
A chunked policy (a diffusion policy) runs its network once a chunk, so each forward
overlaps the other group's steps of a whole chunk. Taken by default for a network on a
GPU only: on the CPU the forward and the physics compete for the same cores
(`lanes_for`; `$DEXDASH_LANES` chooses).

Bit for bit the same episodes as one batch of B rows (`tests/rollout/test_lanes.py`):

- each forward is over one group, B rows, as the one batch's forwards are over B rows (a
  row that has no episode left keeps being fed in both), and a row's result at a fixed
  batch size does not depend on its place in the batch or on the other rows' values (what
  the CPU kernels do: each output row is the same sequence of operations);
- episode `i` has seed `i`'s env and noise in whichever row and group it runs;
- a group steps exactly as the one batch does (`_advance`), and the groups share nothing
  but the episode queue, the policy's network and this thread.

Which episode runs in which row, and the order the results come in, differ: every consumer
orders them by index (the stats, the files, early stopping). The policy's rows of the two
groups are called from two threads at once (one forward on the policy lane, one group's
queued actions here), so a policy takes part only when it says its rows are independent
(`concurrent_rows`, see `lanes_for`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from dexdash.errors import SpecError

if TYPE_CHECKING:
    from dexdash.rollout.control_step import Row
    from dexdash.rollout.episode import BatchEpisode, Group, Loop
    from dexdash.rollout.results import EpisodeResult
    from dexdash.rollout.stepping import StepThreads
    from dexdash.rollout.timing import TimingModel

__all__ = ["LANES", "LANES_ENV", "lanes_for", "run_lanes"]

LANES = 2  # a forward on the policy lane, the other group's steps on this one
LANES_ENV = "DEXDASH_LANES"  # 2: lanes wherever they can be; 1: never


def lanes_for(
    policy: Any,
    *,
    rows: int,
    episodes: int,
    sim_threads: int,
    timing: TimingModel | None = None,
    video: bool = False,
) -> int:
    """The lanes to run a batch of `rows` rows in (`run_rows(lanes=...)`; its envs are
    `rows * lanes`): `LANES` when they are wanted (`$DEXDASH_LANES`; by default for a
    policy whose network runs on a GPU) and they can be: the policy's rows are independent
    (its `concurrent_rows`: the diffusion and LeRobot policies), the process has two cores
    or more for it (`sim_threads`), the run has episodes for both groups
    (`episodes >= LANES * rows`), no timing model (each row asks in its own time there)
    and no video (frames render on the stepping thread); else 1.

    A network on the CPU is not given lanes by default: its forward then competes with
    the physics for the same cores, and on the 2-core machine of BENCHMARKS.md that made a
    batch of 16 slower, not faster ("Against the physics limit")."""
    wanted = os.environ.get(LANES_ENV, "").strip()
    if wanted not in ("", "1", str(LANES)):
        raise SpecError(f"${LANES_ENV} must be 1 or {LANES}; got {wanted!r}")
    device = getattr(policy, "device", None)
    on_gpu = getattr(device, "type", "cpu") != "cpu"
    if (
        wanted == "1"
        or (not wanted and not on_gpu)
        or not getattr(policy, "concurrent_rows", False)
        or sim_threads < LANES
        or rows < 1
        or episodes < LANES * rows
        or timing is not None
        or video
    ):
        return 1
    return LANES


def run_lanes(
    rows: list[Row],
    groups: Sequence[Group],
    policy: Any,
    loop: Loop,
    threads: StepThreads | None,
    queue: Iterator[BatchEpisode],
) -> Iterator[EpisodeResult]:
    """Run `groups` of `rows` (started) until every one ends: each steps until its next
    forward, which goes to the policy lane, then the next group goes on from its own."""
    from dexdash.rollout.episode import _advance

    if loop.timing is not None or not getattr(policy, "concurrent_rows", False):
        raise SpecError(
            f"{type(policy).__name__} cannot run in two lanes: its rows are not independent "
            "(no concurrent_rows), or a timing model is set; run it with lanes=1"
        )
    live = list(groups)
    with ThreadPoolExecutor(1, thread_name_prefix="dexdash-policy") as lane:
        while live:
            for group in list(live):
                going = yield from _advance(rows, group, policy, loop, threads, queue, lane.submit)
                if going is None:
                    live.remove(group)
