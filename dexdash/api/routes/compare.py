"""`/api/compare`: success rates of several jobs side by side, and whether they differ.

Each job's rate is over its completed episodes (their verdicts: an operator's label counts
over the env's judgement), with the Wilson 95% interval. Every pair of jobs gets a
two-sided exact test (`dexdash.rollout.stats`):

- the exact McNemar test when the two jobs ran the same task from the same base seed:
  episode i of one faced the same initial state as episode i of the other
  (`derive_seed(seed, i)`), so the episodes completed in both are pairs, and only the
  pairs where one succeeded and the other failed weigh (far more power than comparing
  two rates when the same seeds are easy or hard for both);
- Fisher's exact test otherwise (the runs are independent samples).

`test` says which, with the number of pairs and the discordant counts. With more than two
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
from dexdash.jobs.records import EpisodeRow, JobRow
from dexdash.rollout.stats import (
    discordant_pairs,
    fisher_exact_p_value,
    mcnemar_exact_p_value,
    wilson_interval,
)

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
    """Success rates with 95% intervals and pairwise exact tests (paired when they can be)."""
    ids = list(dict.fromkeys(job))
    if not 2 <= len(ids) <= MAX_JOBS:
        raise SpecError(f"job: give 2 to {MAX_JOBS} different job ids to compare; got {len(ids)}")
    jobs = []
    rows: dict[str, JobRow] = {}
    for job_id in ids:
        row = rows[job_id] = store.get_job(job_id)  # 404 for an unknown id
        progress = store.job_progress(row.id)
        n, k = progress.completed, progress.successes
        jobs.append(
            ComparedJobPublic(
                id=row.id,
                status=row.status,
                agent=row.plan.agent_name,
                env_name=row.plan.task,
                dp_eval_steps=row.plan.dp_eval_steps,
                n=n,
                successes=k,
                success_rate=k / n if n else None,
                ci95=wilson_interval(k, n) if n else None,
            )
        )
    n_pairs = len(jobs) * (len(jobs) - 1) // 2
    alpha = ALPHA / n_pairs
    pairs = []
    verdicts: dict[str, dict[int, tuple[int, bool]]] = {}
    for a, b in combinations(jobs, 2):
        pairing = _pairable(rows[a.id], rows[b.id])
        if pairing:
            for job_id in (a.id, b.id):
                if job_id not in verdicts:
                    verdicts[job_id] = verdicts_of(store.episodes(job_id, status="completed"))
            n_pairs, only_a, only_b = discordant_pairs(verdicts[a.id], verdicts[b.id])
            p = mcnemar_exact_p_value(only_a, only_b)
            pair = ComparePairPublic(
                a=a.id, b=b.id, test="mcnemar_exact", p_value=p,
                significant=bool(n_pairs and p < alpha), n_pairs=n_pairs,
                discordant=(only_a, only_b),
            )  # fmt: skip
        else:
            p = fisher_exact_p_value(a.successes, a.n, b.successes, b.n)
            pair = ComparePairPublic(
                a=a.id, b=b.id, test="fisher_exact", p_value=p,
                significant=bool(a.n and b.n and p < alpha),
            )  # fmt: skip
        pairs.append(pair)
    return ComparePublic(jobs=jobs, pairs=pairs, alpha=ALPHA, alpha_bonferroni=alpha)


def _pairable(a: JobRow, b: JobRow) -> bool:
    """Whether two jobs' episodes pair up: the same task from the same base seed."""
    return a.plan.seed == b.plan.seed and a.plan.task == b.plan.task


def verdicts_of(episodes: list[EpisodeRow]) -> dict[int, tuple[int, bool]]:
    """Index -> (episode seed, verdict) of completed episodes with a verdict: what pairs
    them with another run's (`dexdash.rollout.stats.discordant_pairs`)."""
    return {e.index: (e.seed, bool(e.verdict)) for e in episodes if e.verdict is not None}
