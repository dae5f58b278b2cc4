"""`/api/sweeps`: one spec over several agents, each a job on the same seeds, and the best.

`POST /api/sweeps` checks every agent as a job (`dexdash.api.submit.resolve_job`) and stores
all the jobs and the sweep in one transaction, or nothing. `GET /api/sweeps/{id}` reads the
jobs as they are: each agent's rate over its completed episodes, the best and runner-up
among those with episodes, and the exact McNemar test of the two on their paired episodes
(`dexdash.stats.sweep.judge`, the rule `dexdash eval --agent A B ...` uses).
"""

from __future__ import annotations

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.group_routes import GroupJobs, GroupRoutes, add_group_routes, prepare_group
from dexdash.api.redact import redact_text
from dexdash.api.schemas import SUBMIT_ERRORS, error_responses
from dexdash.api.schemas.rankings import (
    SweepComparisonPublic,
    SweepCreate,
    SweepPointPublic,
    SweepPublic,
    SweepsPublic,
)
from dexdash.jobs.store import Store
from dexdash.jobs.sweeps import SweepRow
from dexdash.rollout.sweep import checkpoint_epoch, epoch_order
from dexdash.stats import Standing, judge

router = APIRouter(prefix="/sweeps", tags=["sweeps"])


def _public(store: Store, sweep: SweepRow, *, trusted: bool) -> SweepPublic:
    group = GroupJobs.read(store, sweep)
    jobs = group.jobs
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
    return SweepPublic(
        id=sweep.id,
        created_at=sweep.created_at,
        status=group.status,
        seed=group.seed,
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
    prepared = await prepare_group(
        core, settings, body.seed, lambda seed: (body.job(agent, seed) for agent in body.agents)
    )
    by_agent = dict(zip(body.agents, prepared, strict=True))
    epochs = {agent: checkpoint_epoch(job.plan.agent) for agent, job in by_agent.items()}
    rows = [(by_agent[a].new_job(), a, epochs[a]) for a in epoch_order(list(body.agents), epochs)]
    sweep = await run_in_threadpool(core.store.sweeps.create, rows)
    return await run_in_threadpool(_public, core.store, sweep, trusted=True)


_ROUTES = GroupRoutes("sweep", "sweeps", "sweep_id", SweepPublic, SweepsPublic)
add_group_routes(router, _ROUTES, table=lambda store: store.sweeps, public=_public)
