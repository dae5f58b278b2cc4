"""`/api/compare`: success rates of several jobs side by side, and whether they differ.

Each job's rate is over its completed episodes (their verdicts: an operator's label counts
over the env's judgement), with the Wilson 95% interval; every pair gets the two-sided
p-value of the pooled two-proportion z-test (`dexdash.rollout.stats`). With more than two
jobs the pairs are many tests: `alpha_bonferroni` is the per-pair threshold that keeps the
family-wise error at 5%.
"""

from __future__ import annotations

from itertools import combinations
from typing import Annotated

from fastapi import APIRouter, Query

from dexdash.api.deps import StoreDep
from dexdash.api.schemas import ComparedJobPublic, ComparePairPublic, ComparePublic, ErrorPublic
from dexdash.errors import SpecError
from dexdash.rollout.stats import two_proportion_p_value, wilson_interval

router = APIRouter(tags=["jobs"])

ALPHA = 0.05
MAX_JOBS = 20


@router.get(
    "/compare",
    responses={404: {"model": ErrorPublic}, 422: {"model": ErrorPublic}},
)
def compare(
    store: StoreDep,
    job: Annotated[list[str], Query(description="two or more job ids (repeat the parameter)")],
) -> ComparePublic:
    """Success rates with 95% intervals and pairwise two-proportion p-values."""
    ids = list(dict.fromkeys(job))
    if not 2 <= len(ids) <= MAX_JOBS:
        raise SpecError(f"job: give 2 to {MAX_JOBS} different job ids to compare; got {len(ids)}")
    jobs = []
    for job_id in ids:
        row = store.get_job(job_id)  # 404 for an unknown id
        progress = store.job_progress(row.id)
        n, k = progress.completed, progress.successes
        jobs.append(
            ComparedJobPublic(
                id=row.id,
                status=row.status,
                agent=str(row.spec.get("agent_name", row.spec.get("agent"))),
                env_name=row.spec.get("env_args", {}).get("env_name"),
                dp_eval_steps=row.spec.get("dp_eval_steps"),
                n=n,
                successes=k,
                success_rate=k / n if n else None,
                ci95=wilson_interval(k, n) if n else None,
            )
        )
    n_pairs = len(jobs) * (len(jobs) - 1) // 2
    alpha = ALPHA / n_pairs
    pairs = []
    for a, b in combinations(jobs, 2):
        p = two_proportion_p_value(a.successes, a.n, b.successes, b.n)
        pairs.append(
            ComparePairPublic(
                a=a.id, b=b.id, p_value=p, significant=bool(a.n and b.n and p < alpha)
            )
        )
    return ComparePublic(jobs=jobs, pairs=pairs, alpha=ALPHA, alpha_bonferroni=alpha)
