"""`/api/leaderboard`: every agent evaluated on a task, its best interval, and a
Bradley-Terry ranking from the episodes agents ran on the same seeds (the statistics are
`dexdash.stats.leaderboard`'s).

An entry is an agent as its jobs named it; jobs of one agent with other settings (the
horizon, diffusion steps, env kwargs) are separate entries, labelled by what differs. Each
entry shows its best job (the highest lower bound of the Wilson 95% interval) and all its
completed episodes pooled. Two entries meet wherever a job of each ran the same seed at the
same episode index (`derive_seed(seed, i)`: the same initial state); the episodes where one
succeeded and the other failed are its wins, and `dexdash.stats.ranking.bradley_terry`
ranks the largest group of entries linked by them. This module groups the jobs into
entries.
"""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Query

from dexdash import stats
from dexdash.api.deps import StoreDep, TrustedDep
from dexdash.api.redact import redact_text
from dexdash.api.schemas.rankings import (
    BradleyTerryPublic,
    LeaderboardAgentPublic,
    LeaderboardPublic,
    PairCountPublic,
    RatePublic,
)
from dexdash.errors import SpecError
from dexdash.jobs.records import JobRow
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
    board = stats.leaderboard(
        {label: [store.run(job) for job in group] for label, group in entries.items()}
    )
    name = (lambda label: label) if trusted else redact_text
    return LeaderboardPublic(
        task=task,
        tasks=tasks,
        agents=[
            LeaderboardAgentPublic(
                agent=name(entry.label),
                jobs=list(entry.jobs),
                best=RatePublic(job_id=entry.best_job, **entry.best.as_json()),
                pooled=RatePublic(**entry.pooled.as_json()),
                bt=None
                if entry.strength is None
                else BradleyTerryPublic(
                    score=entry.strength.score, ci95=entry.strength.ci95, rank=entry.strength.rank
                ),
            )
            for entry in board.entries
        ],
        n_pairs=board.n_pairs,
        comparisons=[
            PairCountPublic(a=name(c.a), b=name(c.b), wins_a=c.wins_a, wins_b=c.wins_b)
            for c in board.comparisons
        ],
    )
