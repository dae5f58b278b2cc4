"""The timing model: the policy's thinking time costs simulated time.

Without one (a plain run) the world waits for every policy call. With a `TimingModel` the
episode loop (`dexdash.rollout.episode`) charges each request to the policy a latency: a
fixed `latency_ms` plus a jitter drawn uniformly from [0, `jitter_ms`] per request (from a
generator seeded by the episode's seed, so a run repeats exactly), or, `realtime`, the
request's measured wall time (which does not repeat). An answer of latency L is used from
step `t + ceil(L / control_dt)` on, `t` the step its request was issued at; meanwhile the
world advances in control steps, as it does on the robot:

- a row whose answer is on its way executes the rest of its current chunk (the actions it
  had queued when it asked), and once those run out holds its last command (the env's
  `hold_action` before the first answer of an episode): those steps are `stalled_steps`,
  and an answer the robot so waited for is a late chunk;
- a request is issued as soon as the previous answer has arrived: a policy of one action
  per call (BC, BC-RNN, a policy server without chunks) asks again at the step its answer
  arrived; a chunked policy (`ChunkedPolicy`: a diffusion policy's queue, a policy server's
  chunks) asks once its queue holds no more actions than the next request's latency in
  steps (drawn ahead; in realtime mode the last request's), so that a next chunk that takes
  no longer arrives as the current one runs out;
- an arriving chunk replaces what is left of the current one and runs from its first action.

`latency_ms` 0 without jitter makes every answer arrive at the step it was asked at: the
episodes are bit for bit those of a plain run. A real robot's latency is real: its episodes
take no model, and the robot agent reports the actions it dropped for being late.
"""

from __future__ import annotations

import math
import numbers
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.errors import SpecError
from dexdash.policy.base import ChunkedPolicy

__all__ = ["MAX_LATENCY_MS", "RowClock", "TimingModel", "TimingStats", "timed_actions"]

MAX_LATENCY_MS = 60_000.0  # a minute per request: far past any horizon's worth of steps
_KEYS = ("latency_ms", "jitter_ms", "realtime")
_EXAMPLE = '{"latency_ms": 100, "jitter_ms": 20} or {"realtime": true}'


@dataclass(frozen=True)
class TimingModel:
    """How long each request to the policy takes in simulated time (see the module
    docstring): `latency_ms` plus U(0, `jitter_ms`), or with `realtime` its wall time."""

    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    realtime: bool = False

    def __post_init__(self) -> None:
        for name in ("latency_ms", "jitter_ms"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise SpecError(f"timing {name} must be a number of milliseconds; got {value!r}")
            if not (math.isfinite(value) and 0 <= float(value) <= MAX_LATENCY_MS):
                raise SpecError(
                    f"timing {name} must be in [0, {MAX_LATENCY_MS:g}] ms; got {value!r}"
                )
            object.__setattr__(self, name, float(value))
        if not isinstance(self.realtime, bool):
            raise SpecError(f"timing realtime is true or false; got {self.realtime!r}")
        if self.realtime and (self.latency_ms or self.jitter_ms):
            raise SpecError(
                "timing: realtime charges the measured wall time; it takes no latency_ms or "
                "jitter_ms (give one or the other)"
            )

    @classmethod
    def parse(cls, value: Any, *, flag: str = "timing") -> TimingModel:
        """A model from its JSON object (`as_json`), or the model itself."""
        if isinstance(value, TimingModel):
            return value
        if not isinstance(value, Mapping):
            raise SpecError(f"{flag} must be a JSON object, e.g. {_EXAMPLE}; got {value!r}")
        unknown = sorted(str(k) for k in value if k not in _KEYS)
        if unknown:
            raise SpecError(
                f"{flag}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(_KEYS)}"
            )
        try:
            return cls(**value)
        except SpecError as exc:
            raise SpecError(f"{flag}: {str(exc).removeprefix('timing ')}") from None

    def as_json(self) -> dict[str, Any]:
        if self.realtime:
            return {"realtime": True}
        return {"latency_ms": self.latency_ms, "jitter_ms": self.jitter_ms}

    @property
    def waits(self) -> bool:
        """Whether an answer can arrive after the step it was asked at."""
        return self.realtime or self.latency_ms > 0 or self.jitter_ms > 0

    def describe(self) -> str:
        """The model in words (a run's `Latency_Model`)."""
        if self.realtime:
            return "realtime: each request's measured wall time (not reproducible)"
        jitter = f" + U(0, {self.jitter_ms:g}) ms per request" if self.jitter_ms else ""
        return f"latency {self.latency_ms:g} ms{jitter}"

    def delay_steps(self, latency_s: float, control_dt_s: float) -> int:
        """The control steps an answer of `latency_s` takes: the first step that starts
        after it arrives is the one that uses it."""
        return max(0, math.ceil(round(latency_s / control_dt_s, 9)))

    def draw_s(self, rng: np.random.Generator) -> float:
        """A request's latency in seconds (not for `realtime`, whose latency is measured)."""
        jitter = rng.uniform(0.0, self.jitter_ms) if self.jitter_ms else 0.0
        return (self.latency_ms + jitter) / 1000.0


@dataclass(frozen=True)
class TimingStats:
    """One episode under a timing model: the steps the robot held its last command for
    want of an action, the answers it so waited for, and the largest jump of the action
    (the largest change of one of its values) where one chunk's actions gave way to the
    next's (0.0 when there was no seam)."""

    stalled_steps: int = 0
    late_chunks: int = 0
    seam_jerk: float = 0.0
    model: str = ""

    def row(self) -> dict[str, Any]:
        """The figures in an episode's row of the per-episode table."""
        return {
            "stalled_steps": self.stalled_steps,
            "late_chunks": self.late_chunks,
            "seam_jerk": self.seam_jerk,
        }

    @classmethod
    def of_row(cls, row: Mapping[str, Any]) -> TimingStats | None:
        """The figures of a stored episode row (`row()`, and its model under
        `latency_model`); None for an episode run without a model."""
        if "stalled_steps" not in row:
            return None
        return cls(
            stalled_steps=int(row["stalled_steps"]),
            late_chunks=int(row["late_chunks"]),
            seam_jerk=float(row["seam_jerk"]),
            model=str(row.get("latency_model", "")),
        )


# What a row does with the policy this step.
POP = "pop"  # takes its next queued action (no latency: the chunk is here)
REQUEST = "request"  # asks for a new answer


@dataclass(eq=False)
class RowClock:
    """One row's timeline under a model: the answer on its way, the rest of the chunk that
    runs meanwhile, the command held, and what the episode measured."""

    model: TimingModel
    control_dt_s: float
    rng: np.random.Generator
    hold: Callable[[], np.ndarray]  # the env's command that holds the robot where it is
    held: np.ndarray | None = None  # the last command, which the robot holds
    step: int = 0
    asked: bool = False  # whether the row called the policy this step
    in_flight: np.ndarray | None = None
    arrives_at: int = 0
    waited: bool = False  # whether the robot held while the answer in flight was computed
    rest: deque[np.ndarray] = field(default_factory=deque)
    next_delay: int = 0  # the steps the next request takes (drawn ahead)
    fresh: bool = False  # whether this step's action is the first of an answer
    answers: int = 0
    stalled_steps: int = 0
    late_chunks: int = 0
    seam_jerk: float = 0.0

    def __post_init__(self) -> None:
        self._draw_next()

    def _draw_next(self) -> None:
        if not self.model.realtime:
            self.next_delay = self.model.delay_steps(self.model.draw_s(self.rng), self.control_dt_s)

    def arrived(self) -> np.ndarray | None:
        """The answer that arrives at this step, if one does (what is left of the current
        chunk gives way to it)."""
        if self.in_flight is None or self.step < self.arrives_at:
            return None
        answer, self.in_flight = self.in_flight, None
        self.rest.clear()
        self.late_chunks += self.waited
        self.fresh = True
        return answer

    def wants(self, queued: int | None, *, arrived: bool) -> str | None:
        """What the row asks of the policy this step: `REQUEST`, `POP` or nothing.
        `queued` is the policy's queue for the row (None: it keeps none)."""
        if self.in_flight is not None:
            return None
        if queued is None or queued <= self.next_delay:
            return REQUEST
        return None if arrived else POP

    def answered(self, answer: np.ndarray, *, measured_s: float) -> bool:
        """The answer of a request issued this step; whether it is used at once (else it
        arrives `delay` steps later)."""
        if self.model.realtime:
            delay = self.next_delay = self.model.delay_steps(measured_s, self.control_dt_s)
        else:
            delay = self.next_delay
            self._draw_next()
        if delay == 0:
            self.fresh = True
            return True
        self.in_flight, self.arrives_at, self.waited = answer, self.step + delay, False
        return False

    def execute(self, action: np.ndarray | None) -> np.ndarray:
        """The command of this step: `action` (arrived, popped or answered at once), else
        the next of the current chunk's rest, else the last command, held."""
        self.step += 1
        if action is None and self.rest:
            action = self.rest.popleft()
        if action is None:
            self.stalled_steps += 1
            self.waited = self.waited or self.in_flight is not None
            if self.held is None:
                self.held = np.asarray(self.hold(), dtype=np.float64)
            return self.held
        if self.fresh:
            if self.answers and self.held is not None:  # the first answer's start is no seam
                jump = float(np.max(np.abs(np.asarray(action) - self.held)))
                self.seam_jerk = max(self.seam_jerk, jump)
            self.answers += 1
            self.fresh = False
        self.held = np.asarray(action)
        return action

    def stats(self) -> TimingStats:
        return TimingStats(
            stalled_steps=self.stalled_steps,
            late_chunks=self.late_chunks,
            seam_jerk=self.seam_jerk,
            model=self.model.describe(),
        )


def timed_actions(
    clocks: Sequence[RowClock | None],
    policy: Any,
    ask: Callable[[Sequence[int]], tuple[Any, dict[int, str] | None]],
) -> tuple[dict[int, np.ndarray], float | None, dict[int, str] | None]:
    """One control step of the rows whose clock is given: what each executes, the time of
    the policy's call (None: no row asked), and the rows that end for the policy's fault.
    `ask(rows)` calls the policy for `rows` (their actions by row, and the failed rows)."""
    chunked = isinstance(policy, ChunkedPolicy)
    arrived: dict[int, np.ndarray | None] = {}
    wants: dict[int, str] = {}
    for i, clock in enumerate(clocks):
        if clock is None:
            continue
        arrived[i] = clock.arrived()
        queued = policy.queued_actions(i) if chunked else None
        want = clock.wants(queued, arrived=arrived[i] is not None)
        if want == REQUEST and queued:  # they run while the next chunk is computed
            clock.rest.extend(policy.take_queued(i))
        clock.asked = want is not None
        if want is not None:
            wants[i] = want
    answers: Any = None
    failed: dict[int, str] | None = None
    measured_s: float | None = None
    if wants:
        t0 = time.perf_counter()
        answers, failed = ask(list(wants))
        measured_s = time.perf_counter() - t0
    executed: dict[int, np.ndarray] = {}
    for i, action in arrived.items():
        clock = clocks[i]
        assert clock is not None
        if failed is not None and i in failed:
            continue
        want = wants.get(i)
        if want == POP or (
            want == REQUEST and clock.answered(answers[i], measured_s=measured_s or 0.0)
        ):
            action = answers[i]
        executed[i] = clock.execute(action)
    return executed, measured_s, failed
