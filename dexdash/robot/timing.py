"""The agent's clock discipline: a fixed control rate and a deadline on every action.

`RateLimiter` keeps commands on a grid of `period_s` (20 Hz by default): after applying a
command the agent waits for the next tick before it reads the observation it sends back.
`ActionDeadline` stamps each observation the agent sends with its capture time (the agent's
monotonic clock) and judges each action by how old its observation is when the action
arrives: older than `deadline_s`, or answering an observation that is not the latest, and
the action is dropped (the robot holds the previous command). The same bound applies to
camera frames: a frame captured more than `deadline_s` before its observation is sent makes
a late frame (`late_keys`), and the observation is stamped with its oldest capture, so the
action that answers it is dropped as late. Both take the clock as an argument so their
rules are tested with explicit times.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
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
    # Its observation held a camera frame already past the deadline when it was sent (the
    # age counts from that frame, so such an action is late too).
    late_frame: bool = False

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
        self._stamps: OrderedDict[int, tuple[float, bool]] = OrderedDict()
        self._next_id = 0

    def is_late(self, captured_s: float, at_s: float) -> bool:
        """Whether something captured at `captured_s` is past the deadline at `at_s`."""
        return float(at_s) - float(captured_s) > self.deadline_s

    def late_keys(self, captured_s: Mapping[str, float], sent_s: float) -> tuple[str, ...]:
        """The keys (camera frames) captured more than `deadline_s` before `sent_s`."""
        return tuple(key for key, t in captured_s.items() if self.is_late(t, sent_s))

    def stamp(self, captured_s: float, *, late_frame: bool = False) -> int:
        """Record an observation captured at `captured_s` (its oldest reading), sent with a
        late camera frame or not; returns its id."""
        obs_id = self._next_id
        self._next_id += 1
        self._stamps[obs_id] = (float(captured_s), bool(late_frame))
        while len(self._stamps) > self._keep:
            self._stamps.popitem(last=False)
        return obs_id

    @property
    def latest(self) -> int | None:
        return next(reversed(self._stamps)) if self._stamps else None

    def judge(self, obs_id: int, arrival_s: float) -> Verdict:
        stamp = self._stamps.get(obs_id)
        if stamp is None:
            return Verdict(age_s=float("inf"), late=True, stale=obs_id != self.latest)
        captured, late_frame = stamp
        return Verdict(
            age_s=float(arrival_s) - captured,
            late=self.is_late(captured, arrival_s),
            stale=obs_id != self.latest,
            late_frame=late_frame,
        )
