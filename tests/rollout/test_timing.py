"""The timing model (`dexdash.rollout.timing`) in the one episode loop: which action runs at
which step while a scripted policy of known latency thinks, chunk seams, determinism, the
batch engine, a ws:// server that answers late, realtime mode, and latency 0 as a plain run.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np
import pytest

from dexdash import evaluate
from dexdash.env import make_env
from dexdash.errors import SpecError
from dexdash.policy import open_agent
from dexdash.policy.base import bind_policy
from dexdash.rollout.batch import BatchEpisode, run_batch
from dexdash.rollout.timing import TimingModel
from dexdash.seeding import derive_seed
from dexdash.spec import EvalSpec
from tests.helpers.policy_server import BadServer

TAG_DIM = 45  # a hand joint: the scripted actions carry their tag there
TAG_SCALE = 0.001


class Scripted:
    """A policy whose actions hold the pose of `base` and carry a tag: chunk `k`'s action
    `j` is tagged 100 * k + j + 1 (counted per row); with `chunk` None it keeps no queue
    (one action per call, tags 1, 2, ...)."""

    def __init__(self, base: np.ndarray, chunk: int | None) -> None:
        self.base, self.chunk = base, chunk
        self.start_episode(1)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        self._calls = [0] * n
        self._queues: list[deque[np.ndarray]] = [deque() for _ in range(n)]

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        self._calls[row], self._queues[row] = 0, deque()

    def _action(self, tag: int) -> np.ndarray:
        action = self.base.copy()
        action[TAG_DIM] += tag * TAG_SCALE
        return action

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[object]) -> np.ndarray:
        out = []
        for row in rows:
            queue = self._queues[row]
            if not queue:
                k = self._calls[row]
                self._calls[row] += 1
                n = 1 if self.chunk is None else self.chunk
                tags = [k + 1] if self.chunk is None else [100 * k + j + 1 for j in range(n)]
                queue.extend(self._action(t) for t in tags)
            out.append(queue.popleft())
        return np.stack(out)

    def act_batch(self, obs_list: Sequence[object]) -> np.ndarray:
        return self.act_rows(range(len(self._queues)), obs_list)

    def __call__(self, obs: object) -> np.ndarray:
        return self.act_batch([obs])[0]


class ChunkedScripted(Scripted):
    def queued_actions(self, row: int) -> int:
        return len(self._queues[row])

    def take_queued(self, row: int) -> list[np.ndarray]:
        taken = list(self._queues[row])
        self._queues[row].clear()
        return taken


def _policy(env, chunk: int | None) -> Scripted:
    base = env.hold_action()
    return Scripted(base, None) if chunk is None else ChunkedScripted(base, chunk)


def _tags(result, base: np.ndarray) -> list[int | str]:
    """Each step's tag, or "h" for the env's own hold command (before the first answer)."""
    tags: list[int | str] = []
    for action in result.trajectory.actions:
        tag = (action[TAG_DIM] - base[TAG_DIM]) / TAG_SCALE
        tags.append(round(tag) if abs(tag - round(tag)) < 1e-6 and round(tag) > 0 else "h")
    return tags


def _run(chunk: int | None, timing: TimingModel | None, *, horizon: int, rows: int = 1, n=1):
    envs = [make_env("lift_box") for _ in range(rows)]
    try:
        envs[0].seed(derive_seed(0, 0))
        envs[0].reset()
        policy = _policy(envs[0], chunk)
        episodes = [BatchEpisode(index=i, seed=derive_seed(0, 0)) for i in range(n)]
        results = list(run_batch(envs, policy, episodes, horizon=horizon, timing=timing))
    finally:
        for env in envs:
            env.close()
    return sorted(results, key=lambda r: r.stats.index), policy.base


def test_a_chunk_runs_out_while_the_next_is_computed():
    # 60 ms is 2 control steps (50 ms each): the first chunk stalls 2 steps; later requests
    # go out when 2 actions are left, so the next chunk arrives as the current one ends.
    (result,), base = _run(4, TimingModel(latency_ms=60), horizon=12)
    assert _tags(result, base) == ["h", "h", 1, 2, 3, 4, 101, 102, 103, 104, 201, 202]
    timing = result.stats.timing
    assert (timing.stalled_steps, timing.late_chunks) == (2, 1)
    assert timing.seam_jerk == pytest.approx(97 * TAG_SCALE)  # 4 -> 101 and 104 -> 201
    assert result.stats.row()["stalled_steps"] == 2


def test_a_chunk_slower_than_its_length_holds_the_last_command():
    # 400 ms is 8 steps, a chunk 4: the robot holds for 4 steps after each chunk
    (result,), base = _run(4, TimingModel(latency_ms=400), horizon=20)
    assert _tags(result, base) == ["h"] * 8 + [1, 2, 3, 4] + [4] * 4 + [101, 102, 103, 104]
    assert (result.stats.timing.stalled_steps, result.stats.timing.late_chunks) == (12, 2)


def test_a_policy_of_one_action_asks_again_when_its_answer_arrives():
    (result,), base = _run(None, TimingModel(latency_ms=100), horizon=9)
    assert _tags(result, base) == ["h", "h", 1, 1, 2, 2, 3, 3, 4]
    assert result.stats.timing.stalled_steps == 5
    # 10 ms is one step: each answer runs one step after its observation, never a stall after
    (result,), base = _run(None, TimingModel(latency_ms=10), horizon=5)
    assert _tags(result, base) == ["h", 1, 2, 3, 4]


def test_latency_zero_is_the_plain_timeline():
    (timed,), base = _run(4, TimingModel(latency_ms=0), horizon=10)
    (plain,), _ = _run(4, None, horizon=10)
    assert _tags(timed, base) == [1, 2, 3, 4, 101, 102, 103, 104, 201, 202]
    np.testing.assert_array_equal(timed.trajectory.actions, plain.trajectory.actions)
    np.testing.assert_array_equal(timed.trajectory.states, plain.trajectory.states)
    assert timed.stats.timing.stalled_steps == 0 and plain.stats.timing is None


def test_jitter_is_drawn_per_episode_from_its_seed():
    model = TimingModel(latency_ms=40, jitter_ms=120)
    first, base = _run(4, model, horizon=30)
    again, _ = _run(4, model, horizon=30)
    assert _tags(first[0], base) == _tags(again[0], base)
    np.testing.assert_array_equal(first[0].trajectory.states, again[0].trajectory.states)
    assert first[0].stats.timing == again[0].stats.timing


def test_the_batch_engine_runs_each_row_on_its_own_timeline():
    # three rows, jittered latencies: each episode's timeline is the one it has alone
    model = TimingModel(latency_ms=30, jitter_ms=150)
    envs = [make_env("lift_box") for _ in range(3)]
    try:
        base = envs[0].hold_action()
        seeds = [derive_seed(7, i) for i in range(5)]

        def run(rows: int):
            policy = ChunkedScripted(base, 5)
            episodes = [BatchEpisode(index=i, seed=s) for i, s in enumerate(seeds)]
            out = run_batch(envs[:rows], policy, episodes, horizon=25, timing=model)
            return sorted(out, key=lambda r: r.stats.index)

        alone, batched = run(1), run(3)
    finally:
        for env in envs:
            env.close()
    for one, many in zip(alone, batched, strict=True):
        assert _tags(one, base) == _tags(many, base)
        np.testing.assert_array_equal(one.trajectory.actions, many.trajectory.actions)
        assert one.stats.timing == many.stats.timing
    assert len({r.stats.timing.stalled_steps for r in alone}) > 1  # the seeds' jitters differ


def test_a_batch_under_a_timing_model_needs_a_policy_that_acts_for_some_rows():
    envs = [make_env("lift_box") for _ in range(2)]
    try:
        policy = bind_policy(open_agent("expert").policy(), envs)
        episodes = [BatchEpisode(index=i, seed=i) for i in range(2)]
        with pytest.raises(SpecError, match="--batch_size 1"):
            list(run_batch(envs, policy, episodes, horizon=3, timing=TimingModel(latency_ms=50)))
    finally:
        for env in envs:
            env.close()


def test_a_policy_server_that_answers_late_stalls_the_robot():
    # a chunk of 4 every reply, each 0.2 s late: realtime mode charges the wall time
    with BadServer(chunk=4, delay_s=0.2) as server:
        result = evaluate(
            server.url, env="lift_box", n_rollouts=1, seed=0, horizon=16, batch_size=1,
            timing={"realtime": True},
        )  # fmt: skip
        requests = len(server.requests)
    episode = result.stats["episodes"][0]
    assert episode["steps"] == 16
    # 0.2 s is at least 5 steps, a chunk 4: the first waits 5 steps, each next one asks
    # with 3 actions left and arrives a step after they ran out
    assert episode["late_chunks"] >= 3 and episode["stalled_steps"] >= 5 + 1 + 1
    assert requests < 16 // 4 + 1
    assert "not reproducible" in result.stats["Latency_Model"]


def _demo(timing: TimingModel | None, rows: int):
    envs = [make_env("lift_box") for _ in range(rows)]
    try:
        policy = bind_policy(open_agent("demo").policy(device="cpu"), envs)
        episodes = [BatchEpisode(index=i, seed=derive_seed(3, i)) for i in range(3)]
        results = list(run_batch(envs, policy, episodes, horizon=30, timing=timing))
    finally:
        for env in envs:
            env.close()
    return sorted(results, key=lambda r: r.stats.index)


@pytest.mark.parametrize("rows", [1, 2])
def test_latency_zero_runs_the_demo_bit_for_bit(rows):
    plain, timed = _demo(None, rows), _demo(TimingModel(latency_ms=0), rows)
    for one, other in zip(plain, timed, strict=True):
        np.testing.assert_array_equal(one.trajectory.actions, other.trajectory.actions)
        np.testing.assert_array_equal(one.trajectory.states, other.trajectory.states)
        assert other.stats.timing.stalled_steps == 0


def test_the_demo_under_latency_stalls_and_repeats():
    first = _demo(TimingModel(latency_ms=200, jitter_ms=50), 2)
    again = _demo(TimingModel(latency_ms=200, jitter_ms=50), 2)
    for one, other in zip(first, again, strict=True):
        np.testing.assert_array_equal(one.trajectory.actions, other.trajectory.actions)
        assert one.stats.timing == other.stats.timing
        assert one.stats.timing.stalled_steps >= 4  # the first chunk waits 200 ms at least


def test_the_timing_option_reads_alike_everywhere():
    assert EvalSpec(agent="demo", timing='{"latency_ms": 50}').timing == TimingModel(50.0)
    with pytest.raises(SpecError, match="unknown key"):
        EvalSpec(agent="demo", timing={"latency": 50})
    with pytest.raises(SpecError, match="realtime"):
        EvalSpec(agent="demo", timing={"realtime": True, "latency_ms": 5})
    with pytest.raises(SpecError, match=r"\[0, 60000\]"):
        EvalSpec(agent="demo", timing={"latency_ms": -1})
    with pytest.raises(SpecError, match="real robot"):
        EvalSpec(agent="demo", timing={"latency_ms": 5}, env_kwargs={"real": True})
