"""`/api/compare`: success rates of several jobs side by side, and whether they differ.

Each job's rate is over its completed episodes (their verdicts: an operator's label counts
over the env's judgement), with the Wilson 95% interval. Every pair of jobs gets a
two-sided exact test (`dexdash.stats.compare.compare_jobs`): the exact McNemar test on
their paired episodes when the two jobs ran the same task from the same base seed, Fisher's
exact test otherwise; `alpha_bonferroni` is the per-pair threshold that keeps the
family-wise error at 5%.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from dexdash.api.deps import StoreDep
from dexdash.api.schemas import ComparedJobPublic, ComparePublic, ErrorPublic
from dexdash.errors import SpecError
from dexdash.stats import Rate, compare_jobs

router = APIRouter(tags=["jobs"])

MAX_JOBS = 20


@router.get(
    "/compare",
    responses={404: {"model": ErrorPublic}, 422: {"model": ErrorPublic}},
)
def compare(
    store: StoreDep,
    job: Annotated[list[str], Query(description="two or more job ids (repeat the parameter)")],
) -> ComparePublic:
    """Success rates with 95% intervals and pairwise exact tests (paired when they can be)."""
    ids = list(dict.fromkeys(job))
    if not 2 <= len(ids) <= MAX_JOBS:
        raise SpecError(f"job: give 2 to {MAX_JOBS} different job ids to compare; got {len(ids)}")
    rows = [store.get_job(job_id) for job_id in ids]  # 404 for an unknown id
    jobs, runs = [], []
    for row in rows:
        progress = store.job_progress(row.id)
        rate = Rate(n=progress.completed, successes=progress.successes)
        runs.append(store.run(row, completed=rate))
        jobs.append(
            ComparedJobPublic(
                id=row.id,
                status=row.status,
                agent=row.plan.agent_name,
                env_name=row.plan.task,
                dp_eval_steps=row.plan.dp_eval_steps,
                n=rate.n,
                successes=rate.successes,
                success_rate=rate.success_rate if rate.n else None,
                ci95=rate.ci95 if rate.n else None,
            )
        )
    result = compare_jobs(runs)
    return ComparePublic(
        jobs=jobs,
        pairs=list(result.pairs),
        alpha=result.alpha,
        alpha_bonferroni=result.alpha_bonferroni,
    )
