"""`/api/sweeps`: one spec over several agents, each a job on the same seeds, and the best.

`POST /api/sweeps` checks every agent as a job (`dexdash.api.submit.resolve_job`) and stores
all the jobs and the sweep in one transaction, or nothing. `GET /api/sweeps/{id}` reads the
jobs as they are: each agent's rate over its completed episodes, the best and runner-up
among those with episodes, and the exact McNemar test of the two on their paired episodes
(`dexdash.stats.sweep.judge`, the rule `dexdash eval --agent A B ...` uses).
"""

from __future__ import annotations

import secrets

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.group_routes import GroupRoutes, add_group_routes
from dexdash.api.redact import redact_text
from dexdash.api.schemas import SUBMIT_ERRORS, error_responses
from dexdash.api.schemas.rankings import (
    SweepComparisonPublic,
    SweepCreate,
    SweepPointPublic,
    SweepPublic,
    SweepsPublic,
)
from dexdash.api.submit import resolve_job
from dexdash.jobs.records import new_job
from dexdash.jobs.store import Store
from dexdash.jobs.sweeps import SweepRow, group_status
from dexdash.rollout.sweep import checkpoint_epoch, epoch_order
from dexdash.stats import Standing, judge

router = APIRouter(prefix="/sweeps", tags=["sweeps"])


def _public(store: Store, sweep: SweepRow, *, trusted: bool) -> SweepPublic:
    jobs = {m.job_id: store.get_job(m.job_id) for m in sweep.members}
    name = (lambda agent: agent) if trusted else redact_text
    standings = []
    points = {}
    for member in sweep.members:
        verdicts = store.verdicts(member.job_id)
        standing = Standing(member.agent, member.epoch, verdicts)
        standings.append(standing)
        row = standing.row()
        points[member.agent] = SweepPointPublic(
            job_id=member.job_id,
            agent=name(member.agent),
            epoch=member.epoch,
            status=jobs[member.job_id].status,
            n=row["n"],
            successes=row["successes"],
            success_rate=row["success_rate"],
            ci95=row["ci95"],
        )
    verdict = judge(standings)
    comparison = None if verdict is None else verdict.comparison()
    seeds = {job.plan.seed for job in jobs.values()}
    return SweepPublic(
        id=sweep.id,
        created_at=sweep.created_at,
        status=group_status([job.status for job in jobs.values()]),
        seed=seeds.pop() if len(seeds) == 1 else None,
        job_ids=list(sweep.job_ids),
        points=list(points.values()),
        best=None if verdict is None else points[verdict.best.agent],
        runner_up=None
        if verdict is None or verdict.runner_up is None
        else points[verdict.runner_up.agent],
        comparison=None if comparison is None else SweepComparisonPublic(**comparison),
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses=error_responses({**SUBMIT_ERRORS, 422: "a field or an agent is invalid"}),
)
async def create_sweep(body: SweepCreate, core: CoreDep, settings: SettingsDep) -> SweepPublic:
    """Queue a sweep: one job per agent, the same spec and seeds. Every agent is checked
    as a job first; one that fails is a 422 naming it, and nothing is stored."""
    core.check_takes_work()
    seed = body.seed if body.seed is not None else secrets.randbits(31)
    prepared = []
    for agent in body.agents:
        job = await resolve_job(
            core.store, body.job(agent, seed), settings=settings, resolver=core.resolver
        )
        prepared.append((agent, job))
    epochs = {agent: checkpoint_epoch(job.plan.agent) for agent, job in prepared}
    by_agent = dict(prepared)
    rows = [
        (new_job(by_agent[a].spec, **by_agent[a].store_fields()), a, epochs[a])
        for a in epoch_order([a for a, _ in prepared], epochs)
    ]
    sweep = await run_in_threadpool(core.store.sweeps.create, rows)
    return await run_in_threadpool(_public, core.store, sweep, trusted=True)


add_group_routes(
    router,
    GroupRoutes(
        noun="sweep",
        plural="sweeps",
        id_name="sweep_id",
        table=lambda store: store.sweeps,
        public=_public,
        model=SweepPublic,
        page=SweepsPublic,
        list_doc="Sweeps, newest first.",
        get_doc="A sweep now: every agent's rate so far, the best, and the paired test.",
        cancel_doc="Cancel the sweep's unfinished jobs (what finished is kept).",
    ),
)
