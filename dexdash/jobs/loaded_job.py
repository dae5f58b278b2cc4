"""A job as a worker keeps it between its episodes: the plan it runs there, its files, the
runner of its episodes (here or on a Ray actor) and, for a real robot, its operator."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from dexdash.jobs.artifacts import JobFiles
from dexdash.jobs.episode_runner import LoadRunner
from dexdash.jobs.store_operator import StoreOperator
from dexdash.rollout.local_runner import EpisodeRunner, RunContext
from dexdash.rollout.operator import OperatorAbort
from dexdash.rollout.plan import RunPlan

__all__ = ["LoadedJob", "load_job", "worker_plan"]


def worker_plan(plan: RunPlan, *, device: str | None, pool_size: int) -> RunPlan:
    """The job's plan as one of `pool_size` workers runs it: on `device` when given (the
    server's --device), with a batch no larger than its share of the job's episodes, so
    that the other workers get theirs (a 10-episode job on 2 workers: 5 rows each)."""
    if device is not None:
        plan = dataclasses.replace(plan, device=device)
    share = -(-plan.n_rollouts // pool_size)
    return dataclasses.replace(plan, batch_size=max(1, min(plan.batch_size, share)))


@dataclass(eq=False)
class LoadedJob:
    """A job's plan and the runner of its episodes (its env and policy, here or in a Ray
    actor), as one worker keeps them between the job's episodes."""

    plan: RunPlan
    files: JobFiles
    runner: EpisodeRunner
    operator: StoreOperator | None = None  # real-robot jobs

    def close(self) -> None:
        self.runner.close()


def load_job(
    plan: RunPlan,
    files: JobFiles,
    context: RunContext,
    load_runner: LoadRunner,
    make_operator: Callable[[], StoreOperator],
) -> LoadedJob:
    runner = load_runner(plan, context)
    try:
        operator = None
        if plan.real:
            operator = make_operator()
            if plan.env_mismatch is not None and not operator.confirm_env_mismatch(
                *plan.env_mismatch
            ):
                expected, got = plan.env_mismatch
                raise OperatorAbort(
                    f"the operator stopped the job: the checkpoint was trained for env "
                    f"{got!r}, not {expected!r}"
                )
    except BaseException:
        runner.close()
        raise
    return LoadedJob(plan, files, runner, operator)
