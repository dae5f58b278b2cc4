"""The agent's clock discipline: a fixed control rate and a deadline on every action.

`RateLimiter` keeps commands on a grid of `period_s` (20 Hz by default): after applying a
command the agent waits for the next tick before it reads the observation it sends back.
`ActionDeadline` stamps each observation the agent sends with its capture time (the agent's
monotonic clock) and judges each action by how old its observation is when the action
arrives: older than `deadline_s`, or answering an observation that is not the latest, and
the action is dropped (the robot holds the previous command). Both take the clock as an
argument so their rules are tested with explicit times.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

DEFAULT_HZ = 20.0
# An action may answer an observation up to two control periods old (100 ms at 20 Hz):
# one period for the policy and one for the network, a chunked policy's replanning step
# included on a fast machine.
DEFAULT_DEADLINE_PERIODS = 2.0


class RateLimiter:
    """Sleeps to the next tick of a `period_s` grid; never bursts to catch up."""

    def __init__(
        self,
        period_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0; got {period_s!r}")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self._next: float | None = None

    def restart(self) -> None:
        """The next tick is one period from now (after a reset or a pause)."""
        self._next = self._clock() + self.period_s

    def wait(self) -> float:
        """Sleep until the next tick and schedule the one after; returns the seconds slept.

        When the caller is already past the tick (a slow policy), nothing is slept and the
        grid restarts from now, so late steps are not followed by a burst of fast ones.
        """
        if self._next is None:
            self.restart()
        assert self._next is not None
        now = self._clock()
        delay = self._next - now
        if delay > 0:
            self._sleep(delay)
            self._next += self.period_s
            return delay
        self._next = now + self.period_s
        return 0.0


@dataclass(frozen=True)
class Verdict:
    """How an action's arrival was judged: the age of the observation it answers (seconds;
    inf when that observation is unknown) and whether it is dropped."""

    age_s: float
    late: bool
    stale: bool  # answers an observation other than the latest one sent

    @property
    def dropped(self) -> bool:
        return self.late or self.stale


class ActionDeadline:
    """Observation stamps and the deadline rule for the actions that answer them."""

    def __init__(self, deadline_s: float, *, keep: int = 16) -> None:
        if not deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0; got {deadline_s!r}")
        self.deadline_s = float(deadline_s)
        self._keep = keep
        self._stamps: OrderedDict[int, float] = OrderedDict()
        self._next_id = 0

    def stamp(self, captured_s: float) -> int:
        """Record an observation captured at `captured_s`; returns its id."""
        obs_id = self._next_id
        self._next_id += 1
        self._stamps[obs_id] = float(captured_s)
        while len(self._stamps) > self._keep:
            self._stamps.popitem(last=False)
        return obs_id

    @property
    def latest(self) -> int | None:
        return next(reversed(self._stamps)) if self._stamps else None

    def judge(self, obs_id: int, arrival_s: float) -> Verdict:
        captured = self._stamps.get(obs_id)
        age = float("inf") if captured is None else float(arrival_s) - captured
        return Verdict(age_s=age, late=age > self.deadline_s, stale=obs_id != self.latest)
