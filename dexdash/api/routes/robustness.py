"""`/api/robustness`: an agent unperturbed (the control) and under each factor level, each a
job on the same seeds, and the table of the levels against the control.

`POST /api/robustness` checks every run as a job (`dexdash.api.submit.resolve_job`) and
stores all the jobs and the run in one transaction, or nothing. `GET /api/robustness/{id}`
reads the jobs as they are: each run's rate over its completed episodes, and each level's
exact McNemar test against the control on their paired episodes, Holm-corrected across the
rows (`dexdash.stats.robustness.robustness_table`, the table `dexdash eval --robustness`
prints). Each job is an ordinary one: its batches and early stopping apply as usual.
"""

from __future__ import annotations

import secrets
from typing import Any

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.group_routes import GroupRoutes, add_group_routes
from dexdash.api.job_record import robustness_table_of
from dexdash.api.redact import redact_text
from dexdash.api.schemas import SUBMIT_ERRORS, error_responses
from dexdash.api.schemas.robustness import (
    RobustnessControlPublic,
    RobustnessCreate,
    RobustnessPublic,
    RobustnessRowPublic,
    RobustnessRunsPublic,
)
from dexdash.api.submit import resolve_job
from dexdash.jobs.records import NewJob, new_job
from dexdash.jobs.robustness import RobustnessRow
from dexdash.jobs.store import Store
from dexdash.jobs.sweeps import group_status
from dexdash.rollout.robustness import levels_of

router = APIRouter(prefix="/robustness", tags=["robustness"])


def _public(store: Store, run: RobustnessRow, *, trusted: bool) -> RobustnessPublic:
    jobs = {m.job_id: store.get_job(m.job_id) for m in run.members}
    control, *levels = run.members
    table = robustness_table_of(store, run).to_json()
    rows = [
        RobustnessRowPublic(job_id=m.job_id, status=jobs[m.job_id].status, **row)
        for m, row in zip(levels, table["rows"], strict=True)
    ]
    seeds = {job.plan.seed for job in jobs.values()}
    agent = jobs[control.job_id].plan.agent_name
    return RobustnessPublic(
        id=run.id,
        created_at=run.created_at,
        status=group_status([job.status for job in jobs.values()]),
        agent=agent if trusted else redact_text(agent),
        seed=seeds.pop() if len(seeds) == 1 else None,
        control=RobustnessControlPublic(
            job_id=control.job_id, status=jobs[control.job_id].status, **table["control"]
        ),
        rows=rows,
        test=table["test"],
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses=error_responses({**SUBMIT_ERRORS, 422: "a field, factor or level is invalid"}),
)
async def create_robustness(
    body: RobustnessCreate, core: CoreDep, settings: SettingsDep
) -> RobustnessPublic:
    """Queue a robustness run: the control's job and one job per factor level, the same
    spec and seeds. Every run is checked as a job first; one that fails is a 422, and
    nothing is stored."""
    core.check_takes_work()
    seed = body.seed if body.seed is not None else secrets.randbits(31)
    assert isinstance(body.factors, dict)  # "default" is expanded when the body is checked

    async def prepared(perturb: dict[str, Any]) -> NewJob:
        job = await resolve_job(
            core.store, body.job(perturb, seed), settings=settings, resolver=core.resolver
        )
        return new_job(job.spec, **job.store_fields())

    control = await prepared({})
    levels = [
        (await prepared({name: level}), name, level) for name, level in levels_of(body.factors)
    ]
    run = await run_in_threadpool(core.store.robustness.create, control, levels)
    return await run_in_threadpool(_public, core.store, run, trusted=True)


add_group_routes(
    router,
    GroupRoutes(
        noun="robustness",
        plural="robustness",
        id_name="run_id",
        table=lambda store: store.robustness,
        public=_public,
        model=RobustnessPublic,
        page=RobustnessRunsPublic,
        list_doc="Robustness runs, newest first.",
        get_doc="A robustness run now: the control, each level's rate so far and its paired test.",
        cancel_doc="Cancel the run's unfinished jobs (what finished is kept).",
    ),
)
