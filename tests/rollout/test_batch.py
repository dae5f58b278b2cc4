"""Batched evaluation (`dexdash.rollout.batch`, `--batch_size`): real MuJoCo envs in
lockstep against the same episodes run one at a time, the rows refilled as episodes end,
and what the batch writes (HDF5 in index order, videos, stats)."""

from __future__ import annotations

import itertools

import h5py
import imageio
import numpy as np
import pytest

from dexdash import evaluate
from dexdash.env import make_env
from dexdash.errors import SpecError
from dexdash.policy import open_agent
from dexdash.policy.base import bind_policy
from dexdash.rollout.batch import BatchEpisode, run_batch
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.runner import run_episode
from dexdash.seeding import derive_seed
from tests.helpers.policies import make_obs, write_bc_checkpoint

HORIZON = 80


def _serial(agent: str, seeds: list[int]):
    env = make_env("lift_box")
    policy = bind_policy(open_agent(agent).policy(), env)
    try:
        return [
            run_episode(env, policy, horizon=HORIZON, seed=s, index=i) for i, s in enumerate(seeds)
        ]
    finally:
        env.close()


def _batched(agent: str, seeds: list[int], rows: int, hooks=lambda env: (), sim_threads=1):
    envs = [make_env("lift_box") for _ in range(rows)]
    policy = bind_policy(open_agent(agent).policy(), envs)
    episodes = [BatchEpisode(index=i, seed=s, hooks=hooks) for i, s in enumerate(seeds)]
    try:
        results = list(run_batch(envs, policy, episodes, horizon=HORIZON, sim_threads=sim_threads))
    finally:
        for env in envs:
            env.close()
    return sorted(results, key=lambda r: r.stats.index)


SEEDS = [derive_seed(0, i) for i in range(6)]


def test_the_demo_traced_or_not_runs_the_same_episodes_bit_for_bit(monkeypatch):
    """The diffusion policy's UNet as a TorchScript trace (from its first chunk) and as the
    module itself: the same batched episodes, bit for bit."""
    from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy

    monkeypatch.setattr(DiffusionPolicy, "trace_after_chunks", 0)
    traced = _batched("demo", SEEDS, rows=4)
    monkeypatch.setattr(DiffusionPolicy, "trace_unet", False)
    eager = _batched("demo", SEEDS, rows=4)
    for a, b in zip(traced, eager, strict=True):
        np.testing.assert_array_equal(a.trajectory.states, b.trajectory.states)
        np.testing.assert_array_equal(a.trajectory.actions, b.trajectory.actions)
        assert a.stats.success == b.stats.success and a.stats.horizon == b.stats.horizon


def test_the_expert_acts_identically_in_a_batch():
    serial, batched = _serial("expert", SEEDS), _batched("expert", SEEDS, rows=4)
    for one, many in zip(serial, batched, strict=True):
        assert one.stats.seed == many.stats.seed
        np.testing.assert_array_equal(one.trajectory.states, many.trajectory.states)
        np.testing.assert_array_equal(one.trajectory.actions, many.trajectory.actions)
        assert one.stats.success == many.stats.success and one.stats.horizon == many.stats.horizon


def test_a_diffusion_policy_batch_starts_alike_and_acts_within_float_tolerance():
    serial, batched = _serial("demo", SEEDS), _batched("demo", SEEDS, rows=4)
    for one, many in zip(serial, batched, strict=True):
        first_state = one.trajectory.initial_state["states"]
        np.testing.assert_array_equal(first_state, many.trajectory.initial_state["states"])
        np.testing.assert_array_equal(one.trajectory.states[0], many.trajectory.states[0])
        # The first chunk of actions (the same observations, the same noise): float tolerance.
        np.testing.assert_allclose(
            one.trajectory.actions[:8], many.trajectory.actions[:8], atol=1e-5
        )
    assert [r.stats.success for r in serial] == [r.stats.success for r in batched]


def test_env_steps_on_threads_give_the_same_episodes_bit_for_bit():
    seen: list[tuple[int, int]] = []

    class Order(EpisodeHook):
        def __init__(self, env):
            self.env = env

        def after_step(self, env, step, reward, info):
            seen.append((id(env), step))

    one = _batched("demo", SEEDS, rows=4)
    threaded = _batched("demo", SEEDS, rows=4, hooks=lambda env: (Order(env),), sim_threads=3)
    for a, b in zip(one, threaded, strict=True):
        np.testing.assert_array_equal(a.trajectory.states, b.trajectory.states)
        np.testing.assert_array_equal(a.trajectory.actions, b.trajectory.actions)
        assert a.stats.success == b.stats.success and a.stats.horizon == b.stats.horizon
    # Hooks still see each row's steps in order (a row's next episode starts at 0 again).
    for env_id in {e for e, _ in seen}:
        steps = [s for e, s in seen if e == env_id]
        assert all(b in (a + 1, 0) for a, b in itertools.pairwise(steps)), steps
    env = make_env("lift_box")
    policy = bind_policy(open_agent("demo").policy(), [env])
    with pytest.raises(ValueError, match="sim_threads must be an int >= 1"):
        next(run_batch([env], policy, [], horizon=1, sim_threads=0))
    env.close()


def test_rows_are_refilled_the_moment_an_episode_ends():
    started: list[int] = []
    running: list[int] = []
    seen: list[tuple[int, int]] = []  # (episodes started so far, episodes running) per row step

    class Count(EpisodeHook):
        def after_reset(self, env):
            started.append(1)
            running.append(1)

        def before_step(self, env, step):
            seen.append((len(started), len(running)))

        def after_episode(self, env):
            running.pop()

    seeds = [derive_seed(1, i) for i in range(10)]
    results = _batched("expert", seeds, rows=4, hooks=lambda env: (Count(),))
    assert [r.stats.index for r in results] == list(range(10))
    # Until the last episode has started, every row runs one; then the batch drains.
    assert {n for s, n in seen if s < 10} == {4}
    assert 1 in {n for s, n in seen if s == 10} <= {1, 2, 3, 4}
    assert not running


def test_evaluate_in_batches_writes_what_a_serial_run_writes(tmp_path):
    outputs = {}
    for b in (1, 3):
        out = tmp_path / f"b{b}"
        out.mkdir()
        outputs[b] = evaluate(
            "expert", n_rollouts=5, seed=0, env="lift_box", horizon=HORIZON, batch_size=b,
            dataset_path=out / "rollouts.hdf5", video_path=out / "all.mp4",
            per_episode_video=out / "videos", json_path=out / "stats.json", camera_height=64,
            camera_width=64, progress=False,
        )  # fmt: skip
    one, many = outputs[1], outputs[3]
    assert one.plan.batch_size == 1 and many.plan.batch_size == 3
    assert one.stats["Success_Rate"] == many.stats["Success_Rate"]
    assert [e.row() | {"seconds": 0} for e in one.episodes] == [
        e.row() | {"seconds": 0} for e in many.episodes
    ]
    with (
        h5py.File(tmp_path / "b1" / "rollouts.hdf5") as a,
        h5py.File(tmp_path / "b3" / "rollouts.hdf5") as b,
    ):
        assert list(a["data"]) == list(b["data"]) == [f"demo_{i}" for i in range(5)]
        for name in a["data"]:
            np.testing.assert_array_equal(a["data"][name]["actions"], b["data"][name]["actions"])
            assert a["data"][name].attrs["seed"] == b["data"][name].attrs["seed"]
    frames = {}
    for b in (1, 3):
        with imageio.get_reader(tmp_path / f"b{b}" / "all.mp4", format="FFMPEG") as reader:
            frames[b] = np.stack([np.asarray(frame) for frame in reader])
    assert frames[1].shape == frames[3].shape  # every episode's frames, in index order
    assert np.abs(frames[1].astype(int) - frames[3].astype(int)).mean() < 1.0
    assert len(list((tmp_path / "b3" / "videos").glob("episode_*.mp4"))) == 5


def test_batch_size_is_chosen_from_the_agent_and_checked():
    expert = evaluate("expert", env="lift_box", n_rollouts=2, horizon=5, progress=False)
    assert expert.plan.batch_size == 1
    demo = evaluate("demo", n_rollouts=3, horizon=5, progress=False)
    assert demo.plan.batch_size == 3  # 16 for a network, never more than the episodes
    with pytest.raises(SpecError, match="--batch_size must be"):
        evaluate("expert", batch_size=0, progress=False)
    with pytest.raises(SpecError, match="a real robot runs one episode at a time"):
        evaluate("expert", env="lift_box", env_kwargs={"real": True}, batch_size=2, progress=False)
    with pytest.raises(SpecError, match="--device must be auto, cpu, cuda or cuda:N"):
        evaluate("expert", device="tpu", progress=False)


def test_a_bc_rnn_row_restarted_mid_batch_acts_as_a_fresh_episode(tmp_path):
    path = write_bc_checkpoint(
        tmp_path / "rnn.pth",
        overrides={"algo": {"rnn": {"enabled": True, "horizon": 4, "hidden_dim": 16}}},
    )
    obs = [make_obs(seed) for seed in range(12)]
    batch = open_agent(str(path)).policy(device="cpu")
    batch.start_episode(2, seeds=[1, 2])
    for t in range(3):
        batch.act_batch([obs[t], obs[t]])
    batch.restart_row(1, index=5, seed=7)  # row 1 starts afresh at step 3 of row 0
    got = [batch.act_batch([obs[t], obs[t - 3]])[1] for t in range(3, 12)]
    fresh = open_agent(str(path)).policy(device="cpu")
    fresh.start_episode(1, seeds=[7])
    want = [fresh(obs[t]) for t in range(9)]
    np.testing.assert_allclose(np.stack(got), np.stack(want), atol=1e-5)


def test_the_device_is_the_plans_and_the_servers():
    import pydantic

    from dexdash.api import Settings

    result = evaluate("demo", n_rollouts=2, horizon=5, device="cpu", progress=False)
    assert result.plan.device == "cpu" and result.plan.to_json()["device"] == "cpu"
    assert evaluate("demo", n_rollouts=1, horizon=3, progress=False).plan.device is None
    assert Settings(device="cuda:1").device == "cuda:1" and Settings(device="auto").device is None
    with pytest.raises(pydantic.ValidationError, match="--device must be auto, cpu, cuda"):
        Settings(device="gpu")


def test_batches_in_two_processes_give_the_serial_results(tmp_path):
    kwargs = dict(n_rollouts=7, seed=3, env="lift_box", horizon=HORIZON, progress=False)
    serial = evaluate("expert", batch_size=1, workers=1, **kwargs)
    both = evaluate("expert", batch_size=3, workers=2, dataset_path=tmp_path / "r.hdf5", **kwargs)
    assert [e.row() | {"seconds": 0} for e in serial.episodes] == [
        e.row() | {"seconds": 0} for e in both.episodes
    ]
    assert both.timing.workers == 2 and both.plan.batch_size == 3
    with h5py.File(tmp_path / "r.hdf5") as f:
        assert list(f["data"]) == [f"demo_{i}" for i in range(7)]


def test_the_ray_backend_refuses_a_device(tmp_path):
    from dexdash.api import Settings, create_app
    from dexdash.errors import DexdashError

    with pytest.raises(DexdashError, match="--device cuda applies to the local backend"):
        create_app(Settings(runs_dir=tmp_path, backend="ray", device="cuda"))


def test_each_process_gets_its_share_of_the_cores_unless_told(monkeypatch):
    import os

    from dexdash.rollout.batch import SIM_THREADS_ENV, sim_threads_for

    monkeypatch.delenv(SIM_THREADS_ENV, raising=False)
    cores = len(os.sched_getaffinity(0))
    assert sim_threads_for(1) == cores and sim_threads_for(cores * 4) == 1
    monkeypatch.setenv(SIM_THREADS_ENV, "3")
    assert sim_threads_for(1) == 3
    monkeypatch.setenv(SIM_THREADS_ENV, "many")
    with pytest.raises(SpecError, match=r"\$DEXDASH_SIM_THREADS must be an integer >= 1"):
        sim_threads_for(1)
