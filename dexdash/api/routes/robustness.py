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
from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep, StoreDep, TrustedDep
from dexdash.api.job_record import robustness_table_of
from dexdash.api.redact import redact_text
from dexdash.api.routes.sweeps import cancel_unfinished
from dexdash.api.schemas import SUBMIT_ERRORS, ErrorPublic, error_responses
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

_ERRORS: dict[int | str, dict[str, object]] = {404: {"model": ErrorPublic}}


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


@router.get("")
def list_robustness(
    store: StoreDep,
    trusted: TrustedDep,
    limit: Annotated[int, Query(ge=1, le=200)] = 20,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> RobustnessRunsPublic:
    """Robustness runs, newest first."""
    runs = store.robustness.list(limit=limit, offset=offset)
    return RobustnessRunsPublic(
        data=[_public(store, r, trusted=trusted) for r in runs], count=store.robustness.count()
    )


@router.get("/{run_id}", responses=_ERRORS)
def get_robustness(run_id: str, store: StoreDep, trusted: TrustedDep) -> RobustnessPublic:
    """A robustness run now: the control, each level's rate so far and its paired test."""
    return _public(store, store.robustness.get(run_id), trusted=trusted)


@router.delete("/{run_id}", responses=_ERRORS)
def cancel_robustness(run_id: str, store: StoreDep) -> RobustnessPublic:
    """Cancel the run's unfinished jobs (what finished is kept)."""
    run = store.robustness.get(run_id)
    cancel_unfinished(store, [m.job_id for m in run.members])
    return _public(store, run, trusted=True)
