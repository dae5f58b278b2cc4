"""`/api/duels`: blind A/B duels of two agents, pair by pair from the same start.

`POST /api/duels` checks both agents as jobs (`dexdash.api.submit.resolve_job`), draws each
pair's order (which agent runs first, as "policy 1") and stores the duel with its two jobs
in one transaction, or nothing. `GET /api/duels/{id}` reads the jobs as they are: each
pair's episodes in the order they run, the preference, and once the duel has ended its
result (`dexdash.stats.duel.tally`). In simulation nobody watches: a pair's preference is
`preference_from_success`'s and the duel shows its agents throughout. At a robot (the
jobs' env is a robot's, or its stand-in's) the duel is blind until it ends: no reply names
an agent or a job, the pairs' episodes are policy 1 and policy 2; the operator's questions
and answers are `dexdash.api.routes.duel_operator`'s.
"""

from __future__ import annotations

import secrets

from fastapi import APIRouter, status
from starlette.concurrency import run_in_threadpool

from dexdash.api.deps import CoreDep, SettingsDep
from dexdash.api.group_routes import GroupRoutes, add_group_routes, prepare_group
from dexdash.api.redact import redact_text
from dexdash.api.schemas import SUBMIT_ERRORS, error_responses
from dexdash.api.schemas.duels import (
    DuelCreate,
    DuelPairPublic,
    DuelPublic,
    DuelResultPublic,
    DuelSidePublic,
    DuelsPublic,
)
from dexdash.api.schemas.rankings import RatePublic
from dexdash.errors import SpecError
from dexdash.jobs.duels import DuelRow, duel_pairs, duel_status
from dexdash.jobs.records import JOB_FINAL, EpisodeRow
from dexdash.jobs.store import Store
from dexdash.stats.duel import ORDERS, tally

router = APIRouter(prefix="/duels", tags=["duels"])

SIM_RULE = "success, then fewer steps"  # `dexdash.stats.duel.preference_from_success`


def _side(
    policy: int, agent: str | None, job_id: str | None, episode: EpisodeRow
) -> DuelSidePublic:
    latest = episode.label_history[-1] if episode.label_history else None
    return DuelSidePublic(
        policy=policy,
        agent=agent,
        job_id=job_id,
        episode_index=episode.index,
        status=episode.status,
        success=episode.verdict,
        progress=None if latest is None else latest.progress,
        tags=[] if latest is None else list(latest.tags),
    )


def duel_public(store: Store, duel: DuelRow, *, trusted: bool) -> DuelPublic:
    """The duel as its readers see it: blind (no agent, no job) while one at a robot runs."""
    jobs = [store.get_job(job_id) for job_id in duel.job_ids]
    state = duel_status(duel, [job.status for job in jobs])
    ended = state in JOB_FINAL
    blind = duel.real and not ended
    name = (lambda agent: agent) if trusted else redact_text
    agents = [name(a) for a in duel.agents]
    episodes = [store.episodes(job.id) for job in jobs]
    pairs = []
    for index, order in enumerate(duel.orders):
        first = 0 if order == "ab" else 1
        sides = [
            _side(
                policy,
                None if blind else agents[k],
                None if blind else jobs[k].id,
                episodes[k][index],
            )
            for policy, k in ((1, first), (2, 1 - first))
        ]
        answer = duel.answers.get(index)
        pairs.append(
            DuelPairPublic(
                index=index,
                seed=episodes[0][index].seed,
                sides=sides,
                preference=None if answer is None else answer.preference,
                preference_by=None if answer is None else answer.by,
            )
        )
    result = None
    if ended:
        counted = tally(duel_pairs(duel, *episodes))
        result = DuelResultPublic(
            agents=agents,
            preference_rule="operator" if duel.real else SIM_RULE,
            n_pairs=counted.n_pairs,
            wins=[counted.wins_a, counted.wins_b],
            ties=counted.ties,
            sign_test_p=counted.sign_test_p,
            success=[
                RatePublic(job_id=job.id, **rate.as_json())
                for job, rate in zip(jobs, (counted.success_a, counted.success_b), strict=True)
            ],
            discordant=(counted.only_a, counted.only_b),
            mcnemar_p=counted.mcnemar_p,
            progress=[counted.progress_a, counted.progress_b],
        )
    plan = jobs[0].plan
    return DuelPublic(
        id=duel.id,
        created_at=duel.created_at,
        status=state,
        real=duel.real,
        robot_agent=bool(plan.robot),
        blind=blind,
        task=plan.task,
        seed=plan.seed,
        horizon=plan.horizon,
        n_pairs=duel.n_pairs,
        agents=None if blind else agents,
        job_ids=None if blind else [job.id for job in jobs],
        pairs=pairs,
        result=result,
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    responses=error_responses({**SUBMIT_ERRORS, 422: "a field or an agent is invalid"}),
)
async def create_duel(body: DuelCreate, core: CoreDep, settings: SettingsDep) -> DuelPublic:
    """Queue a duel: one job per agent on the same seeds, one episode per pair, each
    pair's order drawn now and recorded. Both agents are checked as jobs first; one that
    fails is a 422 naming it, and nothing is stored. A duel at a robot comes back blind."""
    prepared = await prepare_group(
        core, settings, body.seed, lambda seed: (body.job(agent, seed) for agent in body.agents)
    )
    real = [job.plan.real for job in prepared]
    if real[0] != real[1]:
        raise SpecError("a duel runs both agents at a robot or both in simulation, not one each")
    orders = [secrets.choice(ORDERS) for _ in range(body.n_pairs)]
    rows = [(job.new_job(), agent) for agent, job in zip(body.agents, prepared, strict=True)]
    duel = await run_in_threadpool(core.store.duels.create, rows, orders, real=real[0])
    return await run_in_threadpool(duel_public, core.store, duel, trusted=True)


_ROUTES = GroupRoutes("duel", "duels", "duel_id", DuelPublic, DuelsPublic)
add_group_routes(
    router,
    _ROUTES,
    table=lambda store: store.duels,
    public=duel_public,
    mark_cancelled=lambda store, duel_id: store.duels.cancel(duel_id),
)
