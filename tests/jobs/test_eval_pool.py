"""`dexdash.jobs.eval_pool.EvalPool`, the pool of `dexdash eval --workers N`: real spawned
workers, real MuJoCo. A worker killed mid-episode is replaced and its episode retried, as
the server's pool does, with the same result."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from dexdash.jobs.eval_pool import EvalPool, MemorySource, WorkerError
from dexdash.rollout.local_runner import RUN_NAME, LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan
from tests.helpers.jobs import ENV_ARGS
from tests.helpers.waiting import wait_for

HORIZON = 1500  # steps of an episode that holds still: long enough to kill its worker


def _plan(agent: str) -> RunPlan:
    return RunPlan(
        agent=agent, algo_name="replay", env_args=ENV_ARGS, horizon=HORIZON, seed=3, n_rollouts=1
    )


def _run_killing_the_worker(pool: EvalPool, plan: RunPlan) -> tuple[list, BaseException | None]:
    """Run episode 0 on the pool, SIGKILL the worker that runs it once."""
    outcomes: list = []
    failure: list[BaseException] = []

    def consume() -> None:
        try:
            outcomes.extend(pool.run([0]))
        except BaseException as exc:
            failure.append(exc)

    pool.load(plan)
    thread = threading.Thread(target=consume, daemon=True)
    thread.start()
    (worker,) = wait_for(
        lambda: [w for w in pool.workers() if w.episode_index == 0], 60, "a worker to claim it"
    )
    os.kill(worker.pid, signal.SIGKILL)
    thread.join(120)
    assert not thread.is_alive()
    return outcomes, failure[0] if failure else None


def test_a_killed_worker_is_replaced_and_its_episode_retried(hold_dataset):
    plan = _plan(f"replay:{hold_dataset}")
    with EvalPool(1, agent=plan.agent) as pool:
        killed = wait_for(lambda: pool.workers()[0].pid, 30, "the worker to start")
        outcomes, failure = _run_killing_the_worker(pool, plan)
        assert failure is None
        (worker,) = pool.workers()
        assert worker.restarts == 1 and worker.pid != killed
    (outcome,) = outcomes
    assert outcome.worker_pid not in (killed, os.getpid())
    runner = LocalRunner(plan, RunContext("eval"))
    (reference,) = runner.run([0])
    runner.close()
    got, expected = outcome.result.stats, reference.result.stats
    for name in ("index", "seed", "return_", "horizon", "success", "exception", "error"):
        assert getattr(got, name) == getattr(expected, name), name
    np.testing.assert_array_equal(
        outcome.result.trajectory.actions, reference.result.trajectory.actions
    )


def test_an_episode_whose_worker_dies_at_every_attempt_ends_the_run(hold_dataset):
    plan = _plan(f"replay:{hold_dataset}")
    with EvalPool(1, agent=plan.agent, max_attempts=1) as pool:
        outcomes, failure = _run_killing_the_worker(pool, plan)
    assert outcomes == []
    assert isinstance(failure, WorkerError)
    assert "worker died: exit code -9 (SIGKILL)" in str(failure)
    assert "while running episode 0; it had 1 of 1 attempts" in str(failure)


def test_a_pool_refuses_a_second_start():
    with EvalPool(1, agent="expert") as pool, pytest.raises(RuntimeError, match="already"):
        pool.start()


def test_the_memory_source_retries_up_to_max_attempts_and_gives_back_uncounted():
    failures: list[WorkerError] = []
    source = MemorySource(failed=failures.append)
    assert source.claim("w0") is None and not source.opened  # nothing added yet
    source.add([0, 1, 2])
    assert [source.claim("w0"), source.claim("w1")] == [0, 1]
    source.retry("w0", RUN_NAME, 0, error="worker died", max_attempts=2)
    assert source.claim("w1") == 0  # a retried episode runs next
    source.done(1)
    source.retry("w1", RUN_NAME, 1, error="worker died", max_attempts=2)  # recorded: no retry
    source.retry("w1", RUN_NAME, 0, error="worker died", max_attempts=2)
    assert [str(f) for f in failures] == ["worker died; it had 2 of 2 attempts"]
    assert source.claim("w2") == 2
    source.give_back("w2", {(RUN_NAME, 2): "no space"})
    assert source.claim("w3") == 2 and source.attempts(2) == 1  # the first did not count
    assert source.drop_queued() == [] and source.claim("w3") is None
