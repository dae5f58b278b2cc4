"""`dexdash.evaluate`: real env, real policies, real worker processes, real files."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import imageio
import numpy as np
import pytest

import dexdash
from dexdash.env import make_env_from_args
from dexdash.errors import CheckpointError, DexdashError, SpecError
from dexdash.io.hdf5 import read_env_args
from dexdash.jobs.eval_pool import EvalPool, WorkerError
from dexdash.policy import bind_policy, env_from_checkpoint, policy_from_checkpoint
from dexdash.policy.train import train
from dexdash.rollout import OperatorAbort, ScriptedOperator, SlowPolicyWarning, run_episode
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import EPISODE_TORCH_THREADS, torch_threads
from dexdash.seeding import derive_seed
from dexdash.sim.collect import collect_demos
from dexdash.stats.rates import wilson_interval

ROBOMIMIC_KEYS = ("Return", "Horizon", "Success_Rate", "Exception_Rate", "time")
DEXDASH_KEYS = ("Num_Success", "Time_Episode", "Num_Episode", "Success_Rate_CI95", "episodes")
TINY_DP = {
    "algo": {
        "unet": {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "kernel_size": 3},
        "horizon": {"observation_horizon": 2, "action_horizon": 4, "prediction_horizon": 8},
        "ddpm": {"num_train_timesteps": 20, "num_inference_timesteps": 6},
    },
    "experiment": {"rollout": {"horizon": 6}},
}


def decode(path: Path) -> list[np.ndarray]:
    with imageio.get_reader(path, format="FFMPEG") as reader:
        return [np.asarray(frame) for frame in reader]


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """One short expert demo of lift_box."""
    path = tmp_path_factory.mktemp("demos") / "demos.hdf5"
    collect_demos(
        task="lift_box", n=1, seed=0, out=path, horizon=16, keep_failed=True, progress=False
    )
    return path


@pytest.fixture(scope="module")
def dp_checkpoint(demos, tmp_path_factory) -> Path:
    """A diffusion policy trained for one epoch on one short expert demo of lift_box."""
    with torch_threads(1):  # tiny nets: one thread is much faster on a shared machine
        return train(
            dataset=demos,
            algo="diffusion_policy",
            out=tmp_path_factory.mktemp("dp") / "dp.pth",
            epochs=1,
            batch_size=16,
            progress=False,
            config_overrides=TINY_DP,
        ).path


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory):
    """Two full expert episodes of lift_box (both succeed) with every output switched on."""
    root = tmp_path_factory.mktemp("expert")
    result = dexdash.evaluate(
        "expert",
        env="lift_box",
        n_rollouts=2,
        seed=0,
        dataset_path=root / "rollouts.hdf5",
        dataset_obs=True,
        video_path=root / "all.mp4",
        per_episode_video=root / "episodes",
        camera_names=("agentview", "top"),
        camera_height=48,
        camera_width=64,
        video_skip=10,
        json_path=root / "stats.json",
        progress=False,
    )
    return result, root


def test_stats_of_a_deterministic_policy(expert_run):
    result, root = expert_run
    stats = result.stats
    for key in (*ROBOMIMIC_KEYS, *DEXDASH_KEYS):
        assert key in stats
    assert result.horizon == 200  # lift_box's own: the expert has no checkpoint horizon
    assert [e.seed for e in result.episodes] == [derive_seed(0, 0), derive_seed(0, 1)]
    assert all(e.success and e.label_source == "auto" for e in result.episodes)
    assert all(0 < e.horizon < 200 for e in result.episodes)  # ends at success
    assert stats["Success_Rate"] == 1.0 and stats["Num_Success"] == 2
    assert stats["Return"] == 1.0  # sparse reward: 1 on the success step
    assert stats["Exception_Rate"] == 0.0 and stats["Num_Episode"] == 2
    assert stats["Horizon"] == np.mean([e.horizon for e in result.episodes])
    assert stats["Success_Rate_CI95"] == list(wilson_interval(2, 2))
    assert stats["Time_Episode"] == pytest.approx(sum(e.time_s for e in result.episodes) / 60)
    assert [row["index"] for row in stats["episodes"]] == [0, 1]
    assert json.loads((root / "stats.json").read_text()) == stats
    timing = result.timing
    assert 0 < timing.inside_s < timing.wall_s
    assert timing.policy_s > 0


def test_hdf5_rereads_and_replays(expert_run):
    result, root = expert_run
    env = make_env_from_args(result.env_args)
    with h5py.File(root / "rollouts.hdf5", "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["env_args"]) == result.env_args
        assert sorted(data) == ["demo_0", "demo_1"]
        assert data.attrs["total"] == sum(e.horizon for e in result.episodes)
        for episode in result.episodes:
            demo = data[f"demo_{episode.index}"]
            assert demo.attrs["num_samples"] == episode.horizon
            assert demo.attrs["seed"] == episode.seed
            assert bool(demo.attrs["success"]) and demo.attrs["label_source"] == "auto"
            assert demo.attrs["model_file"] == env.model_xml
            actions, states = demo["actions"][()], demo["states"][()]
            assert actions.shape == (episode.horizon, 46)
            assert demo["rewards"][-1] == 1.0 and demo["dones"][-1] == 1
            np.testing.assert_array_equal(
                demo["obs/object_pos"][1:], demo["next_obs/object_pos"][:-1]
            )
            env.reset_to({"states": states[0]})
            for t in range(len(actions)):
                np.testing.assert_array_equal(env.get_state()["states"], states[t])
                env.step(actions[t])
            assert env.is_success()["task"]
    env.close()


def test_videos_decode_with_the_expected_frames(expert_run):
    result, root = expert_run
    # A frame after reset, then one every video_skip (10) steps.
    per_episode = [1 + e.horizon // 10 for e in result.episodes]
    frames = decode(root / "all.mp4")
    assert len(frames) == sum(per_episode)
    assert frames[0].shape == (48, 128, 3)
    assert result.episode_videos == (
        root / "episodes" / "episode_0000.mp4",
        root / "episodes" / "episode_0001.mp4",
    )
    for path, n in zip(result.episode_videos, per_episode, strict=True):
        assert len(decode(path)) == n


def test_two_workers_give_the_same_episodes_as_one(tmp_path):
    runs = {}
    for workers in (1, 2):
        runs[workers] = dexdash.evaluate(
            "expert",
            env="pick_place",
            n_rollouts=3,
            horizon=25,
            seed=7,
            workers=workers,
            dataset_path=tmp_path / f"w{workers}.hdf5",
            video_path=tmp_path / f"w{workers}.mp4",
            camera_height=32,
            camera_width=32,
            progress=False,
        )
    one, two = runs[1], runs[2]
    assert two.timing.workers == 2 and one.timing.workers == 1
    assert one.timing.local_episodes == 3
    assert two.timing.local_episodes <= 2  # at least one episode is left to the worker
    key = [(e.index, e.seed, e.success, e.return_, e.horizon) for e in one.episodes]
    assert key == [(e.index, e.seed, e.success, e.return_, e.horizon) for e in two.episodes]
    with h5py.File(tmp_path / "w1.hdf5", "r") as f1, h5py.File(tmp_path / "w2.hdf5", "r") as f2:
        assert list(f1["data"]) == list(f2["data"])
        for name in f1["data"]:
            for field in ("actions", "states", "rewards", "dones"):
                np.testing.assert_array_equal(
                    f1["data"][name][field][()], f2["data"][name][field][()]
                )
    frames1, frames2 = decode(tmp_path / "w1.mp4"), decode(tmp_path / "w2.mp4")
    assert len(frames1) == len(frames2) == 3 * (1 + 25 // 5)
    for a, b in zip(frames1, frames2, strict=True):
        np.testing.assert_array_equal(a, b)


def test_diffusion_policy_episodes_do_not_depend_on_the_worker_count(dp_checkpoint, tmp_path):
    import torch

    threads = torch.get_num_threads()
    for workers in (1, 2):
        dexdash.evaluate(  # one episode at a time: bit-identical (batches: float tolerance)
            dp_checkpoint,
            n_rollouts=3,
            workers=workers,
            batch_size=1,
            dataset_path=tmp_path / f"w{workers}.hdf5",
            progress=False,
        )
    assert torch.get_num_threads() == threads  # the caller's setting is restored
    with h5py.File(tmp_path / "w1.hdf5", "r") as f1, h5py.File(tmp_path / "w2.hdf5", "r") as f2:
        for name in ("demo_0", "demo_1", "demo_2"):
            np.testing.assert_array_equal(
                f1["data"][name]["actions"][()], f2["data"][name]["actions"][()]
            )


def test_dp_eval_steps_and_the_checkpoint_horizon(dp_checkpoint, tmp_path):
    fast = dexdash.evaluate(
        dp_checkpoint,
        n_rollouts=1,
        dp_eval_steps=2,
        dataset_path=tmp_path / "fast.hdf5",
        progress=False,
    )
    assert fast.info.algo_name == "diffusion_policy"
    assert fast.horizon == 6  # the checkpoint's experiment.rollout.horizon
    assert fast.episodes[0].horizon == 6

    # The same episode by hand, with a policy built for 2 denoising steps.
    policy, _ = policy_from_checkpoint(dp_checkpoint, dp_eval_steps=2)
    assert policy.num_inference_steps == 2
    env, _ = env_from_checkpoint(ckpt_path=dp_checkpoint)
    with torch_threads(EPISODE_TORCH_THREADS):  # as evaluate runs episodes
        reference = run_episode(env, bind_policy(policy, env), horizon=6, seed=derive_seed(0, 0))
    with h5py.File(tmp_path / "fast.hdf5", "r") as f:
        actions = f["data/demo_0/actions"][()]
    np.testing.assert_array_equal(actions, reference.trajectory.actions)

    default = dexdash.evaluate(
        dp_checkpoint, n_rollouts=1, dataset_path=tmp_path / "default.hdf5", progress=False
    )
    with h5py.File(tmp_path / "default.hdf5", "r") as f:
        assert not np.array_equal(f["data/demo_0/actions"][()], actions)
    assert default.horizon == 6


def test_a_failing_worker_ends_the_run_with_its_traceback(demos):
    # The dataset holds one demo: the worker has nothing to replay in episode 1.
    plan = _plan(f"replay:{demos}", demos)
    with EvalPool(1, agent=plan.agent) as pool:
        pool.load(plan)
        outcomes = pool.run([0, 1])
        first = next(outcomes)
        assert first.result.stats.index == 0 and first.worker_pid != os.getpid()
        assert first.sim_s > 0
        with pytest.raises(WorkerError, match="failed in episode 1") as excinfo:
            next(outcomes)
    assert "Traceback" in str(excinfo.value) and "DatasetError" in str(excinfo.value)


def _plan(agent: str, demos: Path) -> RunPlan:
    """A 3-step plan of `agent` in the env of `demos` (seed 0)."""
    return RunPlan(
        agent=agent,
        algo_name=agent.split(":")[0],
        env_args=read_env_args(demos),
        horizon=3,
        seed=0,
        n_rollouts=2,
    )


def _eval_workers() -> list[mp.process.BaseProcess]:
    return [p for p in mp.active_children() if p.name.startswith("dexdash-eval-worker")]


def test_workers_start_while_the_caller_loads_its_agent(monkeypatch):
    import dexdash.policy.agents.loader as loader_module

    alive_at_load = []
    load = loader_module.open_agent

    def watched_load(*args, **kwargs):
        alive_at_load.append([p.is_alive() for p in _eval_workers()])
        return load(*args, **kwargs)

    monkeypatch.setattr(loader_module, "open_agent", watched_load)
    result = dexdash.evaluate(
        "expert", env="lift_box", n_rollouts=3, horizon=4, workers=2, progress=False
    )
    assert alive_at_load == [[True]]  # one worker, already running when the agent loaded
    assert result.timing.workers == 2 and result.timing.local_episodes <= 2
    assert _eval_workers() == []


def test_workers_started_for_a_run_that_fails_to_load_are_stopped(tmp_path):
    broken = tmp_path / "broken.pth"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a torch checkpoint file"):
        dexdash.evaluate(broken, n_rollouts=4, workers=3, progress=False)
    assert _eval_workers() == []


def test_a_checkpoint_for_a_real_robot_runs_in_this_process(demos, tmp_path):
    # A replay agent's env is its dataset's: here a real-robot stand-in, known only once
    # the dataset is read, after the workers were started.
    real_demos = tmp_path / "real_demos.hdf5"
    shutil.copy(demos, real_demos)
    with h5py.File(real_demos, "r+") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        env_args["env_kwargs"]["real"] = True
        f["data"].attrs["env_args"] = json.dumps(env_args)
    with pytest.warns(UserWarning) as caught:  # the operator ends the run after one
        result = dexdash.evaluate(
            f"replay:{real_demos}",
            n_rollouts=2,
            horizon=3,
            workers=2,
            operator=ScriptedOperator(["", "y", "n"]),
            progress=False,
        )
    assert any("a real robot runs one episode at a time" in str(w.message) for w in caught)
    assert result.timing.workers == 1 and result.timing.local_episodes == 1
    assert [e.label_source for e in result.episodes] == ["operator"]
    assert _eval_workers() == []


def test_a_pool_runs_only_the_setup_it_was_started_for(demos):
    plan = _plan("expert", demos)
    with EvalPool(1, agent="expert") as pool:
        with pytest.raises(RuntimeError, match="before load"):
            next(pool.run([0]))
        with pytest.raises(ValueError, match="started for agent 'expert'"):
            pool.load(_plan(f"replay:{demos}", demos))
        pool.load(plan)
        with pytest.raises(RuntimeError, match="have their setup already"):
            pool.load(plan)
        (outcome,) = pool.run([0])
        assert outcome.worker_pid != os.getpid() and outcome.result.stats.horizon == 3
    assert _eval_workers() == []


def test_dp_eval_steps_is_refused_for_the_expert(tmp_path):
    error = tmp_path / "error.txt"
    with pytest.raises(SpecError, match="--dp_eval_steps only applies to diffusion_policy"):
        dexdash.evaluate("expert", env="lift_box", n_rollouts=1, dp_eval_steps=5, error_path=error)
    assert "SpecError" in error.read_text()


def test_hz_measures_the_rate_without_stepping(tmp_path):
    with pytest.warns(SlowPolicyWarning, match="below the 1e\\+06 Hz threshold"):
        slow = dexdash.evaluate(
            "expert", env="lift_box", horizon=20, hz=1e6, json_path=tmp_path / "rate.json"
        )
    assert slow.episodes == () and slow.rate.below_threshold
    assert slow.rate.n_steps == 20
    assert json.loads((tmp_path / "rate.json").read_text())["Below_Threshold"] is True
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fast = dexdash.evaluate("expert", env="lift_box", horizon=20, hz=0.01, progress=False)
    assert not fast.rate.below_threshold and fast.stats["Action_Rate_Hz"] > 0.01


def test_real_robot_episodes_take_the_operators_labels(tmp_path):
    operator = ScriptedOperator(["", "stop after 2", "y", "y", "n", "n"])
    with pytest.warns(UserWarning) as caught:
        result = dexdash.evaluate(
            "expert",
            env="lift_box",
            env_kwargs={"real": True},
            n_rollouts=3,
            horizon=5,
            workers=2,
            operator=operator,
            dataset_path=tmp_path / "real.hdf5",
            progress=False,
        )
    messages = [str(w.message) for w in caught]
    assert any("a real robot runs one episode at a time" in m for m in messages)
    assert any("ending the run after 2 of 3 episodes" in m for m in messages)
    assert result.ended_by_operator
    assert [(e.success, e.horizon, e.stopped_early) for e in result.episodes] == [
        (True, 2, True),
        (False, 5, False),
    ]
    assert all(e.label_source == "operator" for e in result.episodes)
    assert result.stats["Success_Rate"] == 0.5
    assert [row["label_source"] for row in result.stats["episodes"]] == ["operator"] * 2
    with h5py.File(tmp_path / "real.hdf5", "r") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1"]
        assert [bool(f["data"][f"demo_{i}"].attrs["success"]) for i in (0, 1)] == [True, False]
        assert f["data/demo_0"].attrs["label_source"] == "operator"
        assert f["data/demo_0"].attrs["num_samples"] == 2


def test_real_robot_env_mismatch_asks_to_continue(dp_checkpoint):
    operator = ScriptedOperator(["n"])
    with pytest.raises(OperatorAbort, match="trained for env 'lift_box', not 'pick_place'"):
        dexdash.evaluate(
            dp_checkpoint,
            env="pick_place",
            env_kwargs={"real": True},
            n_rollouts=1,
            operator=operator,
            progress=False,
        )
    assert operator.asked == ["continue? (y/n)"]


def test_real_robot_without_an_operator_fails_at_once():
    with pytest.raises(DexdashError, match="a real-robot run needs an operator"):
        dexdash.evaluate("expert", env="lift_box", env_kwargs='{"real": true}', progress=False)


def test_errors_are_written_to_error_path(tmp_path):
    broken = tmp_path / "broken.pth"
    broken.write_bytes(b"not a checkpoint")
    error = tmp_path / "error.txt"
    with pytest.raises(CheckpointError, match="not a torch checkpoint file"):
        dexdash.evaluate(broken, n_rollouts=1, error_path=error, progress=False)
    text = error.read_text()
    assert text.startswith("Traceback") and "CheckpointError" in text
    with pytest.raises(SpecError, match="does not say which env it acts in; give --env"):
        dexdash.evaluate("expert", n_rollouts=1, progress=False)


def _fresh_python(*statements: str) -> None:
    """Run `statements` in a new interpreter (its asserts fail the test)."""
    subprocess.run([sys.executable, "-c", "; ".join(statements)], check=True, timeout=120)


def test_an_expert_run_never_imports_torch():
    # torch's import is over a second of CPU per process: the main one and each worker.
    _fresh_python(
        "import sys, dexdash",
        "r = dexdash.evaluate('expert', env='lift_box', n_rollouts=2, horizon=3, workers=2, "
        "progress=False)",
        "assert r.timing.workers == 2 and 'torch' not in sys.modules, sorted(sys.modules)",
    )


def test_import_dexdash_is_light():
    _fresh_python(
        "import sys, dexdash",
        "heavy = [m for m in ('torch', 'mujoco') if m in sys.modules]",
        "assert not heavy, heavy",
        "assert {'evaluate', 'run_episode', 'EvalResult', 'policy_from_checkpoint', "
        "'env_from_checkpoint'} <= set(dir(dexdash))",
    )
