"""The models of the server's other resources: health, tasks, checkpoints, the demo offer,
comparisons and the live viewer; and the error body of every refused request."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from dexdash.api.schemas.jobs import MAX_INTEGER
from dexdash.stats.compare import PairTest

__all__ = [
    "SUBMIT_ERRORS",
    "ActionSlicePublic",
    "CheckpointPublic",
    "CheckpointsPublic",
    "ComparePublic",
    "ComparedJobPublic",
    "DemoOfferPublic",
    "DiskPublic",
    "ErrorPublic",
    "HealthPublic",
    "SupervisorPublic",
    "TaskPublic",
    "TasksPublic",
    "TrackerPublic",
    "ViewerPublic",
    "ViewerShow",
    "ViewerTargetPublic",
    "WorkerPublic",
    "error_responses",
]


class TaskPublic(BaseModel):
    name: str
    description: str
    default_horizon: int
    object_sets: list[str] = Field(
        description="the object sets `env_kwargs.objects` may name (`train` alone for a task "
        "with one set of objects)"
    )
    failure_tags: list[str] = Field(
        default_factory=list, description="the failure tags its operator's labels offer"
    )


class ActionSlicePublic(BaseModel):
    """Action dims [start, stop) of one part of the 46-dim action."""

    name: str
    start: int
    stop: int


class TasksPublic(BaseModel):
    tasks: list[TaskPublic]
    cameras: list[str]
    action_dim: int
    action_layout: list[ActionSlicePublic]
    hand_conventions: list[str]
    control_hz: float


class WorkerPublic(BaseModel):
    slot: int
    name: str
    pid: int | None
    alive: bool
    job_id: str | None
    episode_index: int | None
    restarts: int
    episodes: int = 0  # episodes it runs now (a batch runs several in lockstep)


class DiskPublic(BaseModel):
    """Free space in the runs directory against the server's `--min_free_mb`; `reason` says
    why nothing is written now (null when the disk is fine)."""

    free_mb: float
    min_free_mb: float
    ok: bool
    reason: str | None


class SupervisorPublic(BaseModel):
    """The worker pool's supervisor: whether it runs, seconds since its loop last went round
    (it goes round ten times a second), its errors, store writes it still owes."""

    alive: bool
    heartbeat_age_s: float | None
    errors: int
    last_error: str | None
    owed_writes: int


class TrackerPublic(BaseModel):
    """An experiment tracker jobs are logged to (`dexdash serve --log_to`): its destination
    (with the token; else its kind), jobs logged there and waiting for it, and its last
    error while it fails (with the token)."""

    destination: str
    ok: bool
    logged: int
    pending: int
    last_error: str | None = None


class HealthPublic(BaseModel):
    """`status` is "ok", or what is wrong: "disk_full" (below `--min_free_mb`: nothing is
    claimed, new jobs get 507), "read_only" (started on a full disk: past results readable,
    new work refused; `read_only` says why), "supervisor_stalled"."""

    status: str
    version: str
    backend: str
    workers: list[WorkerPublic]
    jobs: dict[str, int]
    event_clients: int
    disk: DiskPublic
    supervisor: SupervisorPublic
    read_only: str | None = None
    trackers: list[TrackerPublic] = []


class ErrorPublic(BaseModel):
    """A refused request: what was wrong and what is allowed; `error` names its kind."""

    detail: str
    error: str


def error_responses(described: Mapping[int, str]) -> dict[int | str, dict[str, Any]]:
    """A route's OpenAPI `responses`: an `ErrorPublic` body for each status code, with what
    that code means there."""
    return {code: {"model": ErrorPublic, "description": text} for code, text in described.items()}


# What refuses a request that queues work (a job, a sweep's jobs) besides its own fields.
SUBMIT_ERRORS = {
    403: "names what this server does not allow",
    504: "a download or robot agent took too long",
    507: "no space for new work (the disk)",
}


class CheckpointPublic(BaseModel):
    """An agent a job can run: `agent` is the value for a job's `agent` field. Uploads carry
    their size, hash and what the checkpoint is; built-in agents a description."""

    id: str
    name: str
    agent: str
    builtin: bool
    description: str | None
    size_bytes: int | None = None
    sha256: str | None = None
    algo_name: str | None = None
    env_name: str | None = None
    horizon: int | None = None
    uploaded_at: float | None = None


class CheckpointsPublic(BaseModel):
    data: list[CheckpointPublic]


class DemoOfferPublic(BaseModel):
    """The bundled demo policy as a ready job body; `offer`: the store is empty."""

    offer: bool
    job: dict[str, Any]


class ComparedJobPublic(BaseModel):
    """One job of a comparison: `n` completed episodes, `successes` of them."""

    id: str
    status: str
    agent: str
    env_name: str | None
    dp_eval_steps: int | None
    n: int
    successes: int
    success_rate: float | None
    ci95: tuple[float, float] | None


class ComparePublic(BaseModel):
    """The jobs compared and every pair of them tested (`PairTest`: the statistics' result
    as `dexdash.stats.compare_jobs` gives it)."""

    jobs: list[ComparedJobPublic]
    pairs: list[PairTest]
    alpha: float
    alpha_bonferroni: float


class ViewerShow(BaseModel):
    """Which episode the viewer should show."""

    model_config = ConfigDict(extra="forbid")

    job_id: str = Field(min_length=1, max_length=100)
    episode_index: int = Field(ge=0, le=MAX_INTEGER)


class ViewerTargetPublic(BaseModel):
    """An episode the viewer shows: `live` (its newest frames) or `replay` (its states)."""

    kind: str
    job_id: str
    episode_index: int


class ViewerPublic(BaseModel):
    enabled: bool
    loopback_only: bool = False
    url: str | None = None
    port: int | None = None
    clients: int = 0
    running: list[dict[str, Any]] = Field(default_factory=list)
    showing: ViewerTargetPublic | None = None
    frames_received: int = 0
