"""Two lanes (`dexdash.rollout.lanes`): the same episodes bit for bit as one lockstep batch,
with the forwards on the policy lane; when a run takes them, and what it refuses."""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dexdash.errors import SpecError
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.policy.agents.loader import policy_from_checkpoint
from dexdash.rollout.episode import BatchEpisode, Loop, run_rows
from dexdash.rollout.lanes import LANES, LANES_ENV, lanes_for
from dexdash.rollout.stepping import step_threads
from dexdash.rollout.timing import TimingModel
from dexdash.sim import BimanualEnv
from tests.helpers.golden import _episodes_of_file

DEMO = Path(__file__).parents[2] / "dexdash" / "assets" / "demo_lift_box.pth"
HORIZON = 48


@pytest.fixture(scope="module")
def demo():
    policy, _ = policy_from_checkpoint(DEMO, device="cpu")
    return policy


def _episodes(n: int, seed: int = 5) -> list[BatchEpisode]:
    return [BatchEpisode(i, seed * 1000 + i) for i in range(n)]


def _run(policy, n_envs: int, n: int, *, lanes: int, threads: int = 2, forwards=None):
    envs = [BimanualEnv("lift_box") for _ in range(n_envs)]
    try:
        with step_threads(envs, threads) as stepping:
            loop = Loop(horizon=HORIZON)
            run = run_rows(envs, policy, _episodes(n), loop, threads=stepping, lanes=lanes)
            results = list(run)
    finally:
        for env in envs:
            env.close()
    return {r.stats.index: r for r in results}


def _assert_same(a, b):
    assert sorted(a) == sorted(b)
    for i in a:
        x, y = a[i], b[i]
        assert (x.stats.seed, x.stats.success, len(x.trajectory)) == (
            y.stats.seed, y.stats.success, len(y.trajectory),
        ), i  # fmt: skip
        np.testing.assert_array_equal(x.trajectory.actions, y.trajectory.actions)
        np.testing.assert_array_equal(x.trajectory.states, y.trajectory.states)


def _forward_threads(policy, monkeypatch) -> list[tuple[str, int]]:
    """Record the thread and batch size of each of the policy's forwards."""
    seen: list[tuple[str, int]] = []
    inner = policy.sample_chunk

    def sample_chunk(history, **kwargs):
        out = inner(history, **kwargs)
        seen.append((threading.current_thread().name, len(out)))
        return out

    monkeypatch.setattr(policy, "sample_chunk", sample_chunk)
    return seen


@pytest.mark.parametrize("rows", [1, 3])
def test_two_lanes_run_the_episodes_of_one_batch_bit_for_bit(demo, rows, monkeypatch):
    n = 4 * rows + 1  # the lanes' groups refill, and a row runs out of episodes
    one = _run(demo, rows, n, lanes=1)
    seen = _forward_threads(demo, monkeypatch)
    two = _run(demo, LANES * rows, n, lanes=LANES)
    _assert_same(one, two)
    # Every forward ran on the policy lane, over one group's rows.
    assert seen and {name.split("_")[0] for name, _ in seen} == {"dexdash-policy"}
    assert {size for _, size in seen} == {rows}


def test_too_few_episodes_for_two_groups_run_as_one_batch(demo, monkeypatch):
    one = _run(demo, 3, 5, lanes=1)
    seen = _forward_threads(demo, monkeypatch)
    two = _run(demo, 6, 5, lanes=LANES)  # 5 < 6 envs: one group of 3 rows, as lanes=1
    _assert_same(one, two)
    assert {name for name, _ in seen} == {threading.current_thread().name}
    assert {size for _, size in seen} == {3}


def test_a_cancel_in_one_group_ends_every_episode_and_waits_for_the_forward(demo):
    class Cancelled(Exception):
        pass

    ended: list[int] = []

    class CancelAtStep:
        def __init__(self, index: int) -> None:
            self.index = index

        def before_step(self, env, step):
            if self.index == 3 and step == 10:
                raise Cancelled

        def after_reset(self, env): ...
        def after_observation(self, env, step, obs): ...
        def after_step(self, env, step, reward, info): ...
        def after_episode(self, env):
            ended.append(self.index)

    episodes = [
        BatchEpisode(i, 50 + i, hooks=lambda env, i=i: (CancelAtStep(i),)) for i in range(8)
    ]
    envs = [BimanualEnv("lift_box") for _ in range(4)]
    with pytest.raises(Cancelled):
        list(run_rows(envs, demo, episodes, Loop(horizon=HORIZON), lanes=LANES))
    assert sorted(ended) == [0, 1, 2, 3]  # the four running episodes, each told once
    for env in envs:
        env.close()


def test_lanes_are_taken_where_wanted_and_the_same(demo, monkeypatch):
    base = {"rows": 16, "episodes": 64, "sim_threads": 2}
    assert lanes_for(demo, **base) == 1  # a CPU network competes with the physics: not by default
    gpu = SimpleNamespace(concurrent_rows=True, device=SimpleNamespace(type="cuda"))
    assert lanes_for(gpu, **base) == LANES  # a GPU network's forward is beside the physics
    monkeypatch.setenv(LANES_ENV, "2")
    assert lanes_for(demo, **base) == LANES
    assert lanes_for(demo, **{**base, "rows": 1, "episodes": 2}) == LANES
    assert lanes_for(ExpertAgent(), **base) == 1  # its rows share the envs it reads
    assert lanes_for(demo, **{**base, "sim_threads": 1}) == 1  # one core: nothing beside
    assert lanes_for(demo, **{**base, "episodes": 31}) == 1  # not enough for two groups
    assert lanes_for(demo, **base, timing=TimingModel(latency_ms=10.0)) == 1
    assert lanes_for(demo, **base, video=True) == 1
    monkeypatch.setenv(LANES_ENV, "1")
    assert lanes_for(gpu, **base) == 1
    monkeypatch.setenv(LANES_ENV, "3")
    with pytest.raises(SpecError, match="DEXDASH_LANES must be 1 or 2"):
        lanes_for(demo, **base)


def test_a_policy_whose_rows_are_not_independent_is_refused_two_lanes():
    envs = [BimanualEnv("lift_box") for _ in range(2)]
    expert = ExpertAgent().bind(envs)
    with pytest.raises(Exception, match="concurrent_rows"):
        list(run_rows(envs, expert, _episodes(2), Loop(horizon=5), lanes=LANES))
    for env in envs:
        env.close()


def test_evaluate_in_two_lanes_when_asked_gives_the_same_file(tmp_path, monkeypatch):
    import dexdash
    from dexdash.rollout import evaluation

    taken: list[int] = []
    inner = evaluation.plan_lanes

    def plan_lanes(*args, **kwargs):
        taken.append(inner(*args, **kwargs))
        return taken[-1]

    monkeypatch.setattr(evaluation, "plan_lanes", plan_lanes)
    monkeypatch.setenv(LANES_ENV, "2")
    files = {}
    for threads in ("1", "2"):
        monkeypatch.setenv("DEXDASH_SIM_THREADS", threads)
        path = files[threads] = tmp_path / f"threads{threads}.hdf5"
        dexdash.evaluate(agent="demo", n_rollouts=6, horizon=HORIZON, batch_size=3, seed=1,
                         device="cpu", dataset_path=path, progress=False)  # fmt: skip
    assert taken == [1, LANES]
    one, two = (_episodes_of_file(files[t]) for t in ("1", "2"))
    assert [e["demo"] for e in one] == [e["demo"] for e in two]
    for a, b in zip(one, two, strict=True):
        assert (a["seed"], a["success"]) == (b["seed"], b["success"])
        np.testing.assert_array_equal(a["actions"], b["actions"])
        np.testing.assert_array_equal(a["states"], b["states"])
