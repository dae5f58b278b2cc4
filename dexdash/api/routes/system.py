"""`/api/health`, `/api/tasks` and `/api/demo`: what the server is and what it can run."""

from __future__ import annotations

from fastapi import APIRouter

from dexdash import __version__
from dexdash.api.deps import EventsDep, PoolDep, SettingsDep, StoreDep, TrustedDep
from dexdash.api.schemas import (
    ActionSlicePublic,
    DemoOfferPublic,
    HealthPublic,
    TaskPublic,
    TasksPublic,
    WorkerPublic,
)
from dexdash.jobs import JOB_STATUSES

router = APIRouter(tags=["system"])


@router.get("/health")
def health(
    store: StoreDep, pool: PoolDep, events: EventsDep, settings: SettingsDep, trusted: TrustedDep
) -> HealthPublic:
    """The server is up: its workers (the episode each runs; their PIDs with the token, when
    the server has one), job counts and how many clients follow the event stream."""
    workers = [WorkerPublic(**vars(w)) for w in pool.workers()]
    if not trusted:
        workers = [w.model_copy(update={"pid": None}) for w in workers]
    jobs = {status: store.count_jobs(status) for status in JOB_STATUSES}
    return HealthPublic(
        status="ok",
        version=__version__,
        backend=settings.backend,
        workers=workers,
        jobs=jobs,
        event_clients=events.n_subscribers,
    )


@router.get("/tasks")
def tasks() -> TasksPublic:
    """The tasks, cameras and the 46-dim action layout jobs can use."""
    from dexdash.sim.constants import (
        ACTION_DIM,
        ACTION_SLICES,
        CAMERAS,
        CONTROL_HZ,
        HAND_CONVENTIONS,
    )
    from dexdash.sim.scene import TASK_TYPES

    return TasksPublic(
        tasks=[
            TaskPublic(name=n, default_horizon=t.default_horizon) for n, t in TASK_TYPES.items()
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
