"""`/api/health`, `/api/tasks` and `/api/demo`: what the server is and what it can run."""

from __future__ import annotations

import time

from fastapi import APIRouter

from dexdash import __version__
from dexdash.api.deps import CoreDep, SettingsDep, StoreDep, TrustedDep
from dexdash.api.redact import redact
from dexdash.api.schemas import (
    ActionSlicePublic,
    DemoOfferPublic,
    DiskPublic,
    HealthPublic,
    SupervisorPublic,
    TaskPublic,
    TasksPublic,
    TrackerPublic,
    WorkerPublic,
)
from dexdash.jobs import JOB_STATUSES

router = APIRouter(tags=["system"])


@router.get("/health")
def health(core: CoreDep, settings: SettingsDep, trusted: TrustedDep) -> HealthPublic:
    """The server is up (200 whatever its state): `status` ("ok", or what is wrong), the
    disk's free space, the supervisor's heartbeat, its workers (the episode each runs; their
    PIDs with the token, when the server has one), job counts and how many clients follow
    the event stream. Without the token, server paths and the supervisor's error text are
    left out."""
    workers = [WorkerPublic(**vars(w)) for w in core.pool.workers()]
    blind = core.store.duels.blind()  # a duel that runs blind at the robot: its job unnamed
    workers = [
        w.model_copy(update={"job_id": None, "episode_index": None}) if w.job_id in blind else w
        for w in workers
    ]
    if not trusted:
        workers = [w.model_copy(update={"pid": None, "name": redact(w.name)}) for w in workers]
    jobs = {status: core.store.count_jobs(status) for status in JOB_STATUSES}
    disk = core.disk_state()
    supervisor = core.pool.supervisor()
    beat = supervisor.heartbeat_at
    read_only, reason = core.read_only, disk.reason()
    if not trusted:
        read_only, reason = redact(read_only), redact(reason)
    return HealthPublic(
        status=core.status(disk),
        version=__version__,
        backend=settings.backend,
        workers=workers,
        jobs=jobs,
        event_clients=core.events.n_subscribers,
        disk=DiskPublic(
            free_mb=round(disk.free_mb, 1), min_free_mb=disk.min_free_mb, ok=disk.ok, reason=reason
        ),
        supervisor=SupervisorPublic(
            alive=supervisor.alive,
            heartbeat_age_s=None if beat is None else round(max(0.0, time.time() - beat), 3),
            errors=supervisor.errors,
            last_error=supervisor.last_error if trusted else None,
            owed_writes=supervisor.owed_writes,
        ),
        read_only=read_only,
        trackers=_trackers(core, trusted=trusted),
    )


def _trackers(core: CoreDep, *, trusted: bool) -> list[TrackerPublic]:
    """The trackers' states; a destination's target (a URI may hold a password) and errors
    only with the token."""
    if core.trackers is None:
        return []
    return [
        TrackerPublic(
            destination=s.destination if trusted else s.destination.partition(":")[0],
            ok=s.last_error is None,
            logged=s.logged,
            pending=s.pending,
            last_error=s.last_error if trusted else None,
        )
        for s in core.trackers.states()
    ]


@router.get("/tasks")
def tasks() -> TasksPublic:
    """The tasks, cameras and the 46-dim action layout jobs can use."""
    from dexdash.contract import ACTION_DIM, ACTION_SLICES, CAMERAS, CONTROL_HZ, HAND_CONVENTIONS
    from dexdash.sim.tasks import task_types

    return TasksPublic(
        tasks=[
            TaskPublic(
                name=n,
                description=t.description,
                default_horizon=t.default_horizon,
                object_sets=list(t.object_sets or ("train",)),
                failure_tags=list(t.failure_tags),
            )
            for n, t in task_types().items()
        ],
        cameras=list(CAMERAS),
        action_dim=ACTION_DIM,
        action_layout=[
            ActionSlicePublic(name=n, start=s.start, stop=s.stop) for n, s in ACTION_SLICES.items()
        ],
        hand_conventions=list(HAND_CONVENTIONS),
        control_hz=CONTROL_HZ,
    )


# The job a new user starts with one press: the bundled demo policy, with videos to watch.
DEMO_JOB = {
    "agent": "demo",
    "n_rollouts": 10,
    "seed": 0,
    "video": True,
    "camera_names": ["agentview"],
    "camera_height": 256,
    "camera_width": 256,
}


@router.get("/demo")
def demo_offer(store: StoreDep) -> DemoOfferPublic:
    """The demo job to offer: `offer` is true while the store holds no job at all (a first
    start); `POST /api/jobs` with `job` runs it."""
    return DemoOfferPublic(offer=store.count_jobs() == 0, job=DEMO_JOB)
