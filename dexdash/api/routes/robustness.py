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

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.group_routes import GroupJobs, GroupRoutes, add_group_routes, prepare_group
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
from dexdash.jobs.robustness import RobustnessRow
from dexdash.jobs.store import Store
from dexdash.rollout.robustness import levels_of

router = APIRouter(prefix="/robustness", tags=["robustness"])


def _public(store: Store, run: RobustnessRow, *, trusted: bool) -> RobustnessPublic:
    group = GroupJobs.read(store, run)
    jobs = group.jobs
    control, *levels = run.members
    table = robustness_table_of(store, run).to_json()
    rows = [
        RobustnessRowPublic(job_id=m.job_id, status=jobs[m.job_id].status, **row)
        for m, row in zip(levels, table["rows"], strict=True)
    ]
    agent = jobs[control.job_id].plan.agent_name
    return RobustnessPublic(
        id=run.id,
        created_at=run.created_at,
        status=group.status,
        agent=agent if trusted else redact_text(agent),
        seed=group.seed,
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
    assert isinstance(body.factors, dict)  # "default" is expanded when the body is checked
    levels = levels_of(body.factors)
    control, *runs = await prepare_group(
        core,
        settings,
        body.seed,
        lambda seed: (body.job(perturb, seed) for perturb in [{}, *({n: v} for n, v in levels)]),
    )
    members = [
        (job.new_job(), name, level) for job, (name, level) in zip(runs, levels, strict=True)
    ]
    run = await run_in_threadpool(core.store.robustness.create, control.new_job(), members)
    return await run_in_threadpool(_public, core.store, run, trusted=True)


_ROUTES = GroupRoutes("robustness", "robustness", "run_id", RobustnessPublic, RobustnessRunsPublic)
add_group_routes(router, _ROUTES, table=lambda store: store.robustness, public=_public)
