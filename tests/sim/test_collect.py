"""`dexdash collect`: expert demos in robomimic's HDF5 layout, replayable from their states."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from dexdash.env import make_env_from_args
from dexdash.io.hdf5 import DatasetReader
from dexdash.seeding import derive_seed
from dexdash.sim.collect import collect_demos
from dexdash.sim.tasks import task_names, task_types


def test_collect_cli_writes_a_robomimic_file(tmp_path):
    out = tmp_path / "demos.hdf5"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dexdash",
            "collect",
            "--task",
            "lift_box",
            "--n",
            "3",
            "--seed",
            "0",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "3/3 episodes successful" in proc.stdout
    assert "collect lift_box" in proc.stderr  # the progress bar
    with h5py.File(out, "r") as f:
        data = f["data"]
        assert sorted(data.keys()) == ["demo_0", "demo_1", "demo_2"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "lift_box"
        total = 0
        for name in data:
            demo = data[name]
            n = int(demo.attrs["num_samples"])
            total += n
            assert demo["actions"].shape == (n, 46)
            assert demo["rewards"].shape == (n,)
            assert demo["dones"][-1] == 1
            assert demo["rewards"][-1] == 1.0  # expert demos end in success
            assert demo.attrs["model_file"].startswith("<mujoco")
            for group in ("obs", "next_obs"):
                assert demo[group]["robot0_eef_pos"].shape == (n, 6)
                assert demo[group]["robot0_eef_hand"].shape == (n, 32)
            # next_obs[t] is obs[t + 1].
            np.testing.assert_array_equal(
                demo["next_obs/object_pos"][:-1], demo["obs/object_pos"][1:]
            )
        assert data.attrs["total"] == total
        assert [m.decode() for m in f["mask/train"][:]] == ["demo_0", "demo_1", "demo_2"]


def test_collect_refuses_to_overwrite(tmp_path):
    out = tmp_path / "demos.hdf5"
    collect_demos(task="lift_box", n=1, seed=0, out=out, progress=False)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dexdash",
            "collect",
            "--task",
            "lift_box",
            "--n",
            "1",
            "--seed",
            "0",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "already exists" in proc.stderr
    assert "Traceback" not in proc.stderr
    with DatasetReader(out) as reader:
        assert len(reader) == 1  # the recorded demo survived


def test_collect_unknown_task_is_a_clear_error(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dexdash",
            "collect",
            "--task",
            "nope",
            "--n",
            "1",
            "--seed",
            "0",
            "--out",
            str(tmp_path / "x.hdf5"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert f"unknown task 'nope'; valid: {', '.join(task_names())}" in proc.stderr


@pytest.mark.parametrize("task", [n for n, cls in task_types().items() if cls.has_expert()])
def test_demo_states_replay_exactly(tmp_path, task):
    out = tmp_path / f"{task}.hdf5"
    result = collect_demos(task=task, n=1, seed=3, out=out, progress=False)
    assert result.n_success == 1
    with DatasetReader(out) as reader:
        demo = reader.episode(0)
        env = make_env_from_args(reader.env_args)
    assert demo.attrs["seed"] == derive_seed(3, 0)
    env.reset_to({"states": demo.states[0], "model": demo.model_file})
    for t in range(len(demo)):
        np.testing.assert_array_equal(env.get_state()["states"], demo.states[t])
        obs, reward, _, _ = env.step(demo.actions[t])
        np.testing.assert_array_equal(obs["object_pos"], demo.next_obs["object_pos"][t])
    assert reward == 1.0


def test_collect_with_images_and_without_obs(tmp_path):
    with_images = collect_demos(
        task="lift_box",
        n=1,
        seed=0,
        out=tmp_path / "img.hdf5",
        camera_names=["top"],
        progress=False,
    )
    with DatasetReader(with_images.path) as reader:
        image = reader.episode(0).obs["top_image"]
    assert image.dtype == np.uint8 and image.ndim == 4
    no_obs = collect_demos(
        task="lift_box", n=1, seed=0, out=tmp_path / "lean.hdf5", record_obs=False, progress=False
    )
    with h5py.File(no_obs.path, "r") as f:
        assert "obs" not in f["data/demo_0"]
        assert f["data/demo_0/actions"].shape[1] == 46
