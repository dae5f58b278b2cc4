"""`dexdash.jobs.worker_loop.WorkerLoop`, the one loop of every local worker: the server's
`Worker` is it over the store, and a `dexdash eval --workers N` worker runs it over its
pipe (`PipeSide`). Here over a real pipe to this process, with real MuJoCo episodes."""

from __future__ import annotations

import multiprocessing as mp
import threading
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest

from dexdash.jobs.eval_worker import IN_BATCH, LoadedRun, PipeSide
from dexdash.jobs.worker import Worker
from dexdash.jobs.worker_loop import WorkerLoop
from dexdash.rollout.local_runner import RUN_NAME, LocalRunner, RunContext
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import load_plan_rows
from tests.helpers.jobs import ENV_ARGS


def _plan(rows: int) -> RunPlan:
    return RunPlan(
        agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=12, seed=5,
        n_rollouts=3, batch_size=rows,
    )  # fmt: skip


class _BrokenPolicy:
    """A policy whose every action raises."""

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        return

    def __call__(self, obs: Any) -> np.ndarray:
        raise RuntimeError("the policy broke")

    def act_batch(self, obs_list: Any) -> np.ndarray:
        raise RuntimeError("the policy broke")


def _run_over_a_pipe(runner: LocalRunner, plan: RunPlan, indices: list[int]) -> list[tuple]:
    """Run the worker loop on `runner` over a real pipe whose other end (a thread of this
    process, as the calling process of `dexdash eval` is) answers its claims with
    `indices`, then None; what the worker sent besides its claims."""
    caller, worker = mp.Pipe(duplex=True)
    queued: Iterator[int] = iter(indices)
    sent: list[tuple] = []

    def answer() -> None:
        while True:
            try:
                message = caller.recv()
            except EOFError:
                return
            if message[0] == "claim":
                caller.send(next(queued, None))
            else:
                sent.append(message)

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    side = PipeSide(worker, LoadedRun(plan, runner))
    WorkerLoop(side, "w0", should_stop=lambda: side.ended, idle=lambda s: None).run()
    worker.close()
    thread.join(30)
    assert not thread.is_alive()
    return sent


@pytest.mark.parametrize("rows", [1, 2])
def test_an_eval_worker_runs_the_claimed_episodes_as_the_runner_does(rows):
    plan = _plan(rows)
    sent = _run_over_a_pipe(LocalRunner(plan, RunContext(RUN_NAME)), plan, [0, 1, 2])
    assert sorted(index for kind, index, _ in sent if kind == "done") == [0, 1, 2]
    by_index = {index: outcome.result.stats for _, index, outcome in sent}
    alone = LocalRunner(plan, RunContext(RUN_NAME))
    try:
        for outcome in alone.run([0, 1, 2]):
            stats = outcome.result.stats
            mine = by_index[stats.index]
            assert mine.seed == plan.episode_seed(stats.index) == stats.seed
            assert (mine.success, mine.horizon) == (stats.success, stats.horizon)
    finally:
        alone.close()


@pytest.mark.parametrize(("rows", "reported"), [(1, 0), (2, IN_BATCH)])
def test_a_failing_episode_is_sent_back_once_and_ends_the_worker(rows, reported):
    plan = _plan(rows)
    envs, _, _ = load_plan_rows(plan, rows=rows)
    runner = LocalRunner(plan, RunContext(RUN_NAME), loaded=(envs, _BrokenPolicy(), 1))
    sent = _run_over_a_pipe(runner, plan, [0, 1, 2])
    ((kind, index, error),) = sent
    assert (kind, index) == ("failed", reported)
    assert "Traceback" in error and "the policy broke" in error


def test_the_server_worker_is_the_same_loop_over_the_store():
    assert issubclass(Worker, WorkerLoop)
    assert Worker.run is WorkerLoop.run and Worker.run_claimed is WorkerLoop.run_claimed
