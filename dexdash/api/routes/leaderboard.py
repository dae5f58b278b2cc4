"""`/api/leaderboard`: every agent evaluated on a task, its best interval, and a
Bradley-Terry ranking from the episodes agents ran on the same seeds.

An entry is an agent as its jobs named it; jobs of one agent with other settings (the
horizon, diffusion steps, env kwargs) are separate entries, labelled by what differs. Each
entry shows its best job (the highest lower bound of the Wilson 95% interval) and all its
completed episodes pooled. Two entries meet wherever a job of each ran the same seed at the
same episode index (`derive_seed(seed, i)`: the same initial state); the episodes where one
succeeded and the other failed are its wins, and `dexdash.rollout.ranking.bradley_terry`
ranks the largest group of entries linked by them.
"""

from __future__ import annotations

import json
from itertools import combinations
from typing import Annotated, Any

from fastapi import APIRouter, Query

from dexdash.api.deps import StoreDep, TrustedDep
from dexdash.api.redact import redact_text
from dexdash.api.routes.compare import verdicts_of
from dexdash.api.schemas.rankings import (
    BradleyTerryPublic,
    LeaderboardAgentPublic,
    LeaderboardPublic,
    PairCountPublic,
    RatePublic,
)
from dexdash.errors import SpecError
from dexdash.jobs.records import JobRow
from dexdash.rollout.ranking import bradley_terry
from dexdash.rollout.stats import discordant_pairs, wilson_interval
from dexdash.spec import MAX_NAME_LENGTH

router = APIRouter(tags=["jobs"])

# The job settings that make an agent's runs another entry, with how a label says them.
_SETTINGS = {"horizon": "horizon", "dp_eval_steps": "dp_eval_steps", "env_kwargs": "env_kwargs"}


def _settings(job: JobRow) -> tuple[Any, ...]:
    plan = job.plan
    return (
        plan.horizon,
        plan.dp_eval_steps,
        json.dumps(plan.env_args.get("env_kwargs") or {}, sort_keys=True),
    )


def _entries(jobs: list[JobRow]) -> dict[str, list[JobRow]]:
    """Jobs by entry label: the agent's name, plus the settings that differ between the
    agent's runs when they do."""
    by_agent: dict[str, dict[tuple[Any, ...], list[JobRow]]] = {}
    for job in jobs:
        name = job.plan.agent_name
        by_agent.setdefault(name, {}).setdefault(_settings(job), []).append(job)
    out: dict[str, list[JobRow]] = {}
    for name, runs in by_agent.items():
        if len(runs) == 1:
            out[name] = next(iter(runs.values()))
            continue
        differ = [i for i in range(3) if len({key[i] for key in runs}) > 1]
        for key, group in runs.items():
            said = ", ".join(f"{list(_SETTINGS.values())[i]} {key[i]}" for i in differ)
            out[f"{name} · {said}"] = group
    return out


def _rate(job_id: str | None, outcomes: list[bool]) -> RatePublic:
    n = len(outcomes)
    k = sum(outcomes)
    return RatePublic(
        job_id=job_id,
        n=n,
        successes=k,
        success_rate=k / n if n else 0.0,
        ci95=wilson_interval(k, n),
    )


@router.get("/leaderboard")
def leaderboard(
    store: StoreDep,
    trusted: TrustedDep,
    task: Annotated[
        str | None,
        Query(
            min_length=1,
            max_length=MAX_NAME_LENGTH,
            description="the task (default: the most used)",
        ),
    ] = None,
) -> LeaderboardPublic:
    """The agents evaluated on `task`, ranked (Bradley-Terry on paired episodes, then the
    pooled success rate); a task no job ran has no agents."""
    tasks = store.tasks()
    if task is None:
        if not tasks:
            return LeaderboardPublic(task=None, tasks=[], agents=[], n_pairs=0, comparisons=[])
        task = tasks[0]
    if not task.strip():
        raise SpecError(f"task: give a task's name; tasks with jobs: {', '.join(tasks) or 'none'}")
    entries = _entries(store.jobs_on_task(task))
    verdicts = {
        job.id: verdicts_of(store.episodes(job.id, status="completed"))
        for group in entries.values()
        for job in group
    }
    wins: dict[tuple[str, str], int] = {}
    total_pairs = 0
    comparisons = []
    for a, b in combinations(entries, 2):
        wins_a = wins_b = pairs_ab = 0
        for job_a in entries[a]:
            for job_b in entries[b]:
                if job_a.plan.seed != job_b.plan.seed:
                    continue
                pairs, only_a, only_b = discordant_pairs(verdicts[job_a.id], verdicts[job_b.id])
                pairs_ab, wins_a, wins_b = pairs_ab + pairs, wins_a + only_a, wins_b + only_b
        total_pairs += pairs_ab
        if pairs_ab:
            wins[(a, b)], wins[(b, a)] = wins_a, wins_b
            comparisons.append((a, b, wins_a, wins_b))
    strengths = bradley_terry(list(entries), wins)
    name = (lambda label: label) if trusted else redact_text
    agents = []
    for label, group in entries.items():
        outcomes = {job.id: [won for _, won in verdicts[job.id].values()] for job in group}
        pooled = [won for job in group for won in outcomes[job.id]]
        rated = [(_rate(job.id, outcomes[job.id]), job) for job in group if outcomes[job.id]]
        best = max(rated, key=lambda r: r[0].ci95[0], default=None)
        if best is None:
            continue  # no completed episode yet
        strength = strengths.get(label)
        agents.append(
            LeaderboardAgentPublic(
                agent=name(label),
                jobs=[job.id for job in group],
                best=best[0],
                pooled=_rate(None, pooled),
                bt=None
                if strength is None
                else BradleyTerryPublic(
                    score=strength.score, ci95=strength.ci95, rank=strength.rank
                ),
            )
        )
    agents.sort(key=lambda e: (e.bt is None, e.bt.rank if e.bt else 0, -e.pooled.success_rate))
    return LeaderboardPublic(
        task=task,
        tasks=tasks,
        agents=agents,
        n_pairs=total_pairs,
        comparisons=[
            PairCountPublic(a=name(a), b=name(b), wins_a=wa, wins_b=wb)
            for a, b, wa, wb in comparisons
        ],
    )
