"""`dexdash.jobs.ray_actor.EpisodeActor` driven in this process, as the server drives it
through Ray: load a job, run a batch whose indices are handed out one by one."""

from __future__ import annotations

import concurrent.futures

import pytest

from dexdash.jobs.ray_actor import EpisodeActor
from dexdash.jobs.ray_wire import Finished, NeedIndex
from dexdash.rollout.batch import SIM_THREADS_ENV
from dexdash.rollout.plan import RunPlan
from tests.helpers.jobs import ENV_ARGS


@pytest.mark.parametrize("cpus", [1, 2.0, 3.5])
def test_a_batch_on_an_actor_steps_its_envs_on_the_cpus_it_was_given(monkeypatch, cpus):
    monkeypatch.delenv(SIM_THREADS_ENV, raising=False)
    pools: list[int] = []

    class CountingPool(concurrent.futures.ThreadPoolExecutor):
        def __init__(self, max_workers: int, **kwargs: object) -> None:
            pools.append(max_workers)
            super().__init__(max_workers, **kwargs)

    monkeypatch.setattr("dexdash.rollout.batch.ThreadPoolExecutor", CountingPool)
    plan = RunPlan(
        agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=5, seed=3,
        n_rollouts=4, batch_size=4,
    )  # fmt: skip
    actor = EpisodeActor("w0", cpus=cpus)
    actor.load("job", plan, None)
    handed = iter(range(4))
    finished = []
    for message in actor.run(1, "job", None):
        if isinstance(message, NeedIndex):
            actor.reply(1, next(handed, None))
        elif isinstance(message, Finished):
            finished.append(message.outcome.result.stats.index)
    actor.drop("job")
    assert sorted(finished) == [0, 1, 2, 3]
    # One thread is no pool: the rows are stepped on the episode thread.
    assert pools == ([] if int(cpus) == 1 else [int(cpus)])
