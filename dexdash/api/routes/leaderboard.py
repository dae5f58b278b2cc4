"""`/api/leaderboard`: every agent evaluated on a task, its best interval, and a
Bradley-Terry ranking from the episodes agents ran on the same seeds (the statistics are
`dexdash.stats.leaderboard`'s).

An entry is an agent as its jobs named it; jobs of one agent with other settings (the
horizon, diffusion steps, env kwargs) are separate entries, labelled by what differs. Each
entry shows its best job (the highest lower bound of the Wilson 95% interval) and all its
completed episodes pooled. Two entries meet wherever a job of each ran the same seed at the
same episode index (`derive_seed(seed, i)`: the same initial state); the episodes where one
succeeded and the other failed are its wins, and `dexdash.stats.ranking.bradley_terry`
ranks the largest group of entries linked by them. The preferences of the task's ended
duels are ranked the same way, apart (`bt_preference`): a pair whose episode of one entry
was preferred to the other's is a win. This module groups the jobs into entries.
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
from dexdash.jobs.duels import duel_pairs
from dexdash.jobs.records import JobRow
from dexdash.jobs.store import Store
from dexdash.spec import MAX_NAME_LENGTH
from dexdash.stats.duel import preference_wins
from dexdash.stats.ranking import Strength

router = APIRouter(tags=["jobs"])

MAX_DUELS = 2000  # the newest duels a leaderboard reads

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


def _strength(strength: Strength | None) -> BradleyTerryPublic | None:
    if strength is None:
        return None
    return BradleyTerryPublic(score=strength.score, ci95=strength.ci95, rank=strength.rank)


def _preferences(
    store: Store, task: str, entries: dict[str, list[JobRow]]
) -> tuple[dict[tuple[str, str], int], int]:
    """Wins by preference between entries over the task's ended duels, and how many of
    their pairs had a preference (`dexdash.stats.duel.preference_wins`)."""
    label_of = {job.id: label for label, group in entries.items() for job in group}
    duels = []
    for duel in store.duels.list(limit=MAX_DUELS):
        jobs = [store.get_job(job_id) for job_id in duel.job_ids]
        if any(not job.finished or job.plan.task != task for job in jobs):
            continue  # running (and perhaps blind), or another task
        label_a, label_b = (label_of.get(job.id) for job in jobs)
        if label_a is None or label_b is None or label_a == label_b:
            continue
        pairs = duel_pairs(duel, *(store.episodes(job.id) for job in jobs))
        duels.append((label_a, label_b, pairs))
    return preference_wins(duels)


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
    blind = store.duels.blind()  # a duel that runs blind shows nothing of its jobs yet
    entries = _entries([job for job in store.jobs_on_task(task) if job.id not in blind])
    preferences, n_preferences = _preferences(store, task, entries)
    board = stats.leaderboard(
        {label: [store.run(job) for job in group] for label, group in entries.items()},
        preferences=preferences,
        n_preferences=n_preferences,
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
                bt=_strength(entry.strength),
                bt_preference=_strength(entry.preference),
            )
            for entry in board.entries
        ],
        n_pairs=board.n_pairs,
        n_preferences=board.n_preferences,
        comparisons=[
            PairCountPublic(a=name(c.a), b=name(c.b), wins_a=c.wins_a, wins_b=c.wins_b)
            for c in board.comparisons
        ],
    )
