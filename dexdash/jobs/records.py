"""What the job store holds, as Python sees it: statuses, rows, the verdict rule, input checks.

`dexdash.jobs.store.Store` reads and writes them (`dexdash.jobs` re-exports the public
names). Every check here runs before a
transaction starts, so bad input never half-changes the store. The verdict of an episode
(the success that counts) is written here once, in its two forms: `verdict_of` for rows in
Python and `VERDICT_SQL` for SQL over the episodes table.
"""

from __future__ import annotations

import json
import operator
import secrets
import sqlite3
import string
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from functools import cached_property
from pathlib import PurePosixPath, PureWindowsPath
from typing import TYPE_CHECKING, Any, TypeVar, cast

from dexdash.errors import UnknownNameError
from dexdash.jobs.labels import LabelChange

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

    from dexdash.rollout.plan import RunPlan
    from dexdash.rollout.runner import EpisodeStats

Record = TypeVar("Record", bound="DataclassInstance")  # a row's frozen dataclass

JOB_STATUSES = ("queued", "running", "awaiting_operator", "completed", "failed", "cancelled")
JOB_ACTIVE = ("queued", "running", "awaiting_operator")
JOB_FINAL = ("completed", "failed", "cancelled")
EPISODE_STATUSES = ("queued", "running", "completed", "failed", "cancelled")
LABEL_SOURCES = ("auto", "operator")  # dexdash.rollout.runner.LABEL_AUTO / LABEL_OPERATOR
PROMPT_KINDS = ("ready", "stop", "label", "confirm")
# Prompts the episode waits on (the job is `awaiting_operator` while one is pending); a
# `stop` prompt is an offer the operator may take at any time.
BLOCKING_PROMPT_KINDS = ("ready", "label", "confirm")

JOB_TRANSITIONS = {
    "queued": ("running", "awaiting_operator", "completed", "failed", "cancelled"),
    "running": ("awaiting_operator", "completed", "failed", "cancelled"),
    "awaiting_operator": ("running", "completed", "failed", "cancelled"),
    "completed": (),
    "failed": (),
    "cancelled": (),
}
_ID_FIRST = string.ascii_lowercase
_ID_REST = string.ascii_lowercase + string.digits
_ID_LENGTH = 10


# --- the verdict ---------------------------------------------------------------------------

# The success that counts: the latest label a person gave, else the episode's own success
# (the env's judgement, or a real robot's operator label when it ended).
VERDICT_SQL = "COALESCE(label, success)"


def verdict_of(label: bool | None, success: bool | None) -> bool | None:
    """The verdict of an episode from its `label` and `success` columns."""
    return label if label is not None else success


# --- rows --------------------------------------------------------------------------------


@dataclass(frozen=True)
class JobRow:
    """One evaluation job. `workers`: most episodes of it run at once (None: no limit)."""

    id: str
    spec: dict[str, Any]
    status: str
    priority: int
    real: bool
    n_episodes: int
    workers: int | None
    created_at: float
    started_at: float | None
    finished_at: float | None
    error: str | None
    # What an early-stopping rule decided, when it did (`dexdash.jobs.early_stop`).
    decision: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.status in JOB_FINAL

    @cached_property
    def plan(self) -> RunPlan:
        """The job's spec as the plan its workers run, read once (a `SpecError` when the
        spec is not a plan, `RunPlan.from_json`)."""
        from dexdash.rollout.plan import RunPlan

        return RunPlan.from_json(self.spec)


@dataclass(frozen=True)
class EpisodeRow:
    """One episode of a job.

    `success` is what the episode reported when it completed (the env's judgement, or for a
    real robot the operator's label then); it never changes. `label` is the latest label a
    person (or a later judge) gave, None if none; `label_source` is where the current verdict
    comes from. `label_history` holds every verdict in order, the first being the episode's
    own. `artifacts` maps names to paths relative to the job's folder.
    """

    job_id: str
    index: int
    seed: int
    status: str
    stats: dict[str, Any] | None
    success: bool | None
    label: bool | None
    label_source: str | None
    label_history: tuple[LabelChange, ...]
    worker: str | None
    artifacts: dict[str, str]
    error: str | None
    attempts: int
    started_at: float | None
    finished_at: float | None

    @property
    def verdict(self) -> bool | None:
        """The success that counts (`verdict_of`)."""
        return verdict_of(self.label, self.success)

    def to_episode_stats(self) -> EpisodeStats:
        """The stored stats (written by `stats_to_json`) as `EpisodeStats`, with the verdict
        as `success`, ready for `dexdash.rollout.averages.aggregate`."""
        from dexdash.rollout.runner import EpisodeStats
        from dexdash.rollout.timing import TimingStats

        if self.stats is None or self.verdict is None:
            raise ValueError(
                f"episode {self.index} of job {self.job_id!r} is {self.status} with no stats "
                "or verdict; only completed episodes with a success convert to EpisodeStats"
            )
        s = self.stats
        missing = [k for k in _STATS_KEYS if k not in s]
        if missing:
            raise ValueError(
                f"episode {self.index} of job {self.job_id!r}: stats lack {', '.join(missing)} "
                "(write them with dexdash.jobs.store.stats_to_json)"
            )
        return EpisodeStats(
            index=int(s["index"]),
            seed=int(s["seed"]),
            return_=float(s["return"]),
            horizon=int(s["steps"]),
            success=bool(self.verdict),
            exception=bool(s["exception"]),
            time_s=float(s["seconds"]),
            label_source=str(self.label_source),
            policy_latency_mean_s=float(s["policy_latency_mean_s"]),
            policy_latency_p95_s=float(s["policy_latency_p95_s"]),
            control_rate_hz=float(s["control_rate_hz"]),
            stopped_early=bool(s["stopped_early"]),
            error=s["error"],
            policy_latencies_s=tuple(float(x) for x in s["policy_latencies_s"]),
            policy_server_s=tuple(float(x) for x in s.get("policy_server_s", ())),
            timing=TimingStats.of_row(s),
        )


def verdicts_of(episodes: Sequence[EpisodeRow]) -> dict[int, tuple[int, bool]]:
    """Index -> (episode seed, verdict) of the completed episodes with a verdict: what pairs
    them with another run's (`dexdash.stats.pairing`)."""
    return {e.index: (e.seed, bool(e.verdict)) for e in episodes if e.verdict is not None}


@dataclass(frozen=True)
class PromptRow:
    """A question to the operator. `answer` is JSON (None until answered)."""

    id: int
    job_id: str
    episode_index: int | None
    kind: str
    created_at: float
    answer: Any
    answered_at: float | None
    answered_by: str | None
    withdrawn_at: float | None

    @property
    def pending(self) -> bool:
        return self.answered_at is None and self.withdrawn_at is None


@dataclass(frozen=True)
class JobProgress:
    """Episode counts of a job by status; `successes` counts completed ones whose verdict is
    a success."""

    n_episodes: int
    queued: int
    running: int
    completed: int
    failed: int
    cancelled: int
    successes: int

    @property
    def finished(self) -> int:
        return self.completed + self.failed + self.cancelled

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


ROBOT_STATS_KEY = "robot"  # an episode's robot-agent timing figures in its stored stats

_STATS_KEYS = (
    "index",
    "seed",
    "return",
    "steps",
    "exception",
    "seconds",
    "stopped_early",
    "error",
    "policy_latency_mean_s",
    "policy_latency_p95_s",
    "control_rate_hz",
    "policy_latencies_s",
)


def stats_to_json(stats: EpisodeStats) -> dict[str, Any]:
    """An episode's stats as stored: its table row, robomimic's numbers under `robomimic`, and
    the latency and rate figures (every latency sample, so aggregates stay exact)."""
    return {
        **stats.row(),
        "robomimic": stats.robomimic(),
        "policy_latency_mean_s": float(stats.policy_latency_mean_s),
        "policy_latency_p95_s": float(stats.policy_latency_p95_s),
        "control_rate_hz": float(stats.control_rate_hz),
        "policy_latencies_s": [float(x) for x in stats.policy_latencies_s],
        **({} if stats.timing is None else {"latency_model": stats.timing.model}),
        # A policy server's own time per reply: only for episodes whose server reports it.
        **(
            {
                "policy_server_s": [float(x) for x in stats.policy_server_s],
                "policy_server_mean_s": sum(stats.policy_server_s) / len(stats.policy_server_s),
            }
            if stats.policy_server_s
            else {}
        ),
    }


# --- input checks (all run before a transaction starts) ----------------------------------


def check_choice(kind: str, value: object, valid: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise UnknownNameError(kind, value, valid)
    return value


def check_int(name: str, value: object, *, low: int | None = None, high: int | None = None) -> int:
    try:
        if isinstance(value, bool):
            raise TypeError
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{name} must be an int; got {value!r}") from None
    if (low is not None and number < low) or (high is not None and number > high):
        bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be an int {bounds}; got {number}")
    return number


def check_text(name: str, value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{name} must be a non-empty string; got {value!r}")
    return value


def check_flag(name: str, value: object, *, optional: bool = False) -> bool | None:
    if value is None and optional:
        return None
    if not isinstance(value, bool):
        allowed = "True, False or None" if optional else "True or False"
        raise ValueError(f"{name} must be {allowed}; got {value!r}")
    return value


def to_json_text(name: str, value: object) -> str:
    try:
        return json.dumps(value, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-serialisable (no NaN or infinity): {exc}") from None


def json_object_text(name: str, value: object) -> str:
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be a JSON object (a dict); got {type(value).__name__}")
    return to_json_text(name, dict(value))


def artifacts_text(value: Mapping[str, str] | None) -> str:
    if value is None:
        return "{}"
    if not isinstance(value, Mapping):
        raise ValueError(f"artifacts must be a dict of name -> relative path; got {value!r}")
    for name, rel in value.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"artifact names must be non-empty strings; got {name!r}")
        if not isinstance(rel, str) or not rel:
            raise ValueError(f"artifact {name!r}: path must be a non-empty string; got {rel!r}")
        posix, windows = PurePosixPath(rel), PureWindowsPath(rel)
        if posix.is_absolute() or windows.is_absolute() or windows.drive or ".." in windows.parts:
            raise ValueError(
                f"artifact {name!r}: path must be relative to the job's folder, without '..'; "
                f"got {rel!r}"
            )
    return to_json_text("artifacts", dict(value))


@dataclass(frozen=True)
class NewJob:
    """A job checked and ready to insert (`new_job`; `dexdash.jobs.rules.insert_job`)."""

    spec_json: str
    n_episodes: int
    seeds: tuple[int, ...]
    priority: int
    real: bool
    workers: int | None


def new_job(
    spec: Mapping[str, Any],
    *,
    n_episodes: int,
    seeds: Sequence[int],
    priority: int = 0,
    real: bool = False,
    workers: int | None = None,
) -> NewJob:
    """A job to store (`Store.create_job`, or a group's `create`), its fields checked: a
    ValueError names the one at fault. Its `n_episodes` queued episodes run with `seeds`
    (episode i with `seeds[i]`). Higher `priority` runs first. A `real` job holds the
    robot: its episodes run one at a time, in order. `workers` caps how many episodes of
    the job run at once (None: as many as the pool has; a real job runs one)."""
    from dexdash.sim.options import MAX_SEED

    spec_json = json_object_text("spec", spec)
    n_episodes = check_int("n_episodes", n_episodes, low=1)
    if isinstance(seeds, str | bytes | Mapping) or not isinstance(seeds, Iterable):
        raise ValueError(f"seeds must be a sequence of ints, one per episode; got {seeds!r}")
    seed_list = [check_int(f"seeds[{i}]", s, low=0, high=MAX_SEED) for i, s in enumerate(seeds)]
    if len(seed_list) != n_episodes:
        raise ValueError(
            f"seeds has {len(seed_list)} entries but n_episodes is {n_episodes}; "
            "give one seed per episode"
        )
    priority = check_int("priority", priority)
    real = bool(check_flag("real", real))
    if workers is not None:
        workers = check_int("workers", workers, low=1)
        if real and workers != 1:
            raise ValueError(
                f"workers must be 1 or None for a real-robot job (it holds the robot and "
                f"runs one episode at a time); got {workers}"
            )
    return NewJob(spec_json, n_episodes, tuple(seed_list), priority, real, workers)


def new_job_id() -> str:
    # Lowercase letters and digits, starting with a letter: safe in URLs, on the command line
    # (never starts with '-') and on case-insensitive file systems (runs/<job_id>/).
    rest = "".join(secrets.choice(_ID_REST) for _ in range(_ID_LENGTH - 1))
    return secrets.choice(_ID_FIRST) + rest


def last_line(text: str | None) -> str:
    lines = [line.strip() for line in (text or "").splitlines() if line.strip()]
    return lines[-1] if lines else "(no error text)"


# --- row decoding ------------------------------------------------------------------------


def _bool(value: int | None) -> bool | None:
    return None if value is None else bool(value)


def _decoded(record: type[Record], row: sqlite3.Row, **decoded: Any) -> Record:
    """A `record` of a row: each field is the column of its name, but for those `decoded`
    gives (a column of another name, JSON text, a flag)."""
    as_stored = {f.name: row[f.name] for f in fields(record) if f.name not in decoded}
    return cast(Any, record)(**as_stored, **decoded)


def _json(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def job_row(row: sqlite3.Row) -> JobRow:
    return _decoded(
        JobRow,
        row,
        spec=json.loads(row["spec"]),
        real=bool(row["real"]),
        # A store of schema version 1 opened read-only has no decisions.
        decision=json.loads(row["decision"]) if _has(row, "decision") else None,
    )


def _has(row: sqlite3.Row, column: str) -> bool:
    return column in row.keys() and row[column] is not None  # noqa: SIM118 (`in row`: values)


def episode_row(row: sqlite3.Row) -> EpisodeRow:
    return _decoded(
        EpisodeRow,
        row,
        index=row["episode_index"],
        stats=_json(row["stats"]),
        success=_bool(row["success"]),
        label=_bool(row["label"]),
        label_history=tuple(LabelChange.from_json(c) for c in json.loads(row["label_history"])),
        artifacts=json.loads(row["artifacts"]),
    )


def prompt_row(row: sqlite3.Row) -> PromptRow:
    return _decoded(PromptRow, row, answer=_json(row["answer"]))
