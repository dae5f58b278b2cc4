"""Round trips and error cases of dexdash.io.hdf5 on real files."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from dexdash.errors import DatasetError, DexdashError
from dexdash.io.hdf5 import DatasetReader, DatasetWriter, EpisodeData, read_env_args

ENV_ARGS = {"env_name": "lift_box", "type": 10, "env_kwargs": {"hand_convention": "dexcap"}}
MJCF = '<mujoco model="tiny"><worldbody><body><geom size="0.1"/></body></worldbody></mujoco>'


def make_episode(n: int = 5, *, seed: int = 0, images: bool = True) -> EpisodeData:
    rng = np.random.default_rng(seed)
    obs = {
        "robot0_eef_pos": rng.normal(size=(n, 6)),
        "robot0_eef_hand": rng.normal(size=(n, 32)).astype(np.float32),
    }
    if images:
        obs["agentview_image"] = rng.integers(0, 256, size=(n, 8, 12, 3), dtype=np.uint8)
    next_obs = {k: np.roll(v, -1, axis=0) for k, v in obs.items()}
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1
    return EpisodeData(
        actions=rng.normal(size=(n, 46)).astype(np.float32),
        states=rng.normal(size=(n, 20)),
        rewards=rng.random(n),
        dones=dones,
        obs=obs,
        next_obs=next_obs,
        model_file=MJCF,
        attrs={"seed": seed, "success": True, "task": "lift_box", "time_s": 1.5},
    )


def assert_episodes_equal(a: EpisodeData, b: EpisodeData) -> None:
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.rewards, b.rewards)
    np.testing.assert_array_equal(a.dones, b.dones)
    assert a.obs.keys() == b.obs.keys()
    assert a.next_obs.keys() == b.next_obs.keys()
    for key in a.obs:
        np.testing.assert_array_equal(a.obs[key], b.obs[key])
        assert a.obs[key].dtype == b.obs[key].dtype
    for key in a.next_obs:
        np.testing.assert_array_equal(a.next_obs[key], b.next_obs[key])
    assert a.model_file == b.model_file
    assert a.attrs == b.attrs


def test_round_trip(tmp_path):
    path = tmp_path / "demos.hdf5"
    episodes = [make_episode(5, seed=0), make_episode(7, seed=1)]
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        names = [writer.write_episode(i, ep) for i, ep in enumerate(episodes)]
    assert names == ["demo_0", "demo_1"]

    with DatasetReader(path) as reader:
        assert reader.env_args == ENV_ARGS
        assert reader.demo_names == ["demo_0", "demo_1"]
        assert len(reader) == 2
        assert reader.total == 12
        for i, expected in enumerate(episodes):
            got = reader.episode(i)
            assert len(got) == len(expected)
            assert got.actions.dtype == np.float32
            assert got.states.dtype == np.float64
            assert_episodes_equal(got, expected)
        assert_episodes_equal(reader.episode("demo_1"), episodes[1])
    assert read_env_args(path) == ENV_ARGS


def test_layout_matches_robomimic(tmp_path):
    path = tmp_path / "demos.hdf5"
    episode = make_episode(4)
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(3, episode)
        writer.write_mask("train", ["demo_3"])

    with h5py.File(path, "r") as f:
        assert set(f.keys()) == {"data", "mask"}
        data = f["data"]
        assert int(data.attrs["total"]) == 4
        assert isinstance(data.attrs["env_args"], str)
        assert json.loads(data.attrs["env_args"]) == ENV_ARGS
        assert list(data.keys()) == ["demo_3"]
        demo = data["demo_3"]
        assert int(demo.attrs["num_samples"]) == 4
        assert demo.attrs["model_file"] == MJCF
        assert int(demo.attrs["seed"]) == 0
        assert bool(demo.attrs["success"]) is True
        assert set(demo.keys()) == {"actions", "states", "rewards", "dones", "obs", "next_obs"}
        assert demo["actions"].shape == (4, 46)
        assert demo["states"].shape == (4, 20)
        assert demo["rewards"].shape == (4,)
        assert demo["dones"].shape == (4,)
        np.testing.assert_array_equal(demo["dones"][()], [0, 0, 0, 1])
        assert set(demo["obs"].keys()) == set(episode.obs)
        assert set(demo["next_obs"].keys()) == set(episode.next_obs)
        assert demo["obs/agentview_image"].shape == (4, 8, 12, 3)
        assert demo["obs/agentview_image"].dtype == np.uint8
        assert demo["obs/agentview_image"].compression == "gzip"
        assert demo["obs/robot0_eef_pos"].compression is None
        mask = f["mask/train"][()]
        assert mask.dtype.kind == "S"
        assert list(mask) == [b"demo_3"]


def test_demo_names_sorted_numerically(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        for i in (10, 2, 0, 1):
            writer.write_episode(i, make_episode(2, seed=i, images=False))
    with DatasetReader(path) as reader:
        assert reader.demo_names == ["demo_0", "demo_1", "demo_2", "demo_10"]
        assert reader.episode(10).attrs["seed"] == 10


def test_refuses_existing_file_without_overwrite(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(0, make_episode(3))
    with pytest.raises(DatasetError, match=r"already exists.*overwrite"):
        DatasetWriter(path, env_args=ENV_ARGS)
    with DatasetReader(path) as reader:
        assert reader.demo_names == ["demo_0"]

    with DatasetWriter(path, env_args={"env_name": "pick_place"}, overwrite=True) as writer:
        pass
    with DatasetReader(path) as reader:
        assert reader.demo_names == []
        assert reader.total == 0
        assert reader.env_args == {"env_name": "pick_place"}


def test_writer_path_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        DatasetWriter(tmp_path / "missing" / "demos.hdf5", env_args=ENV_ARGS)
    with pytest.raises(DatasetError, match="is a directory"):
        DatasetWriter(tmp_path, env_args=ENV_ARGS, overwrite=True)
    with pytest.raises(DatasetError, match="JSON"):
        DatasetWriter(tmp_path / "a.hdf5", env_args={"bad": object()})
    assert not (tmp_path / "a.hdf5").exists()


def test_duplicate_index_and_bad_index(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(0, make_episode(3))
        with pytest.raises(DatasetError, match="demo_0 already written"):
            writer.write_episode(0, make_episode(4))
        with pytest.raises(DatasetError, match="int >= 0"):
            writer.write_episode(-1, make_episode(3))
        with pytest.raises(DatasetError, match="int >= 0"):
            writer.write_episode("1", make_episode(3))
    with DatasetReader(path) as reader:
        assert reader.total == 3
        assert len(reader.episode(0)) == 3


def test_masks(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        for i in range(3):
            writer.write_episode(i, make_episode(2, images=False))
        writer.write_mask("train", ["demo_0", "demo_2"])
        writer.write_mask("valid", ["demo_1"])
        writer.write_mask("empty", [])
        with pytest.raises(DatasetError, match=r"demo_7.*written: demo_0, demo_1, demo_2"):
            writer.write_mask("bad", ["demo_0", "demo_7"])
        with pytest.raises(DatasetError, match="already written"):
            writer.write_mask("train", ["demo_1"])
        with pytest.raises(DatasetError, match="not allowed"):
            writer.write_mask("a/b", ["demo_1"])
    with DatasetReader(path) as reader:
        assert reader.mask("train") == ["demo_0", "demo_2"]
        assert reader.mask("valid") == ["demo_1"]
        assert reader.mask("empty") == []
        with pytest.raises(DatasetError, match="unknown mask 'test'; valid: empty, train, valid"):
            reader.mask("test")


def test_mask_missing_group(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS):
        pass
    with DatasetReader(path) as reader, pytest.raises(DatasetError, match=r"valid: \(none\)"):
        reader.mask("train")


def test_shape_mismatch_names_field_and_shapes():
    n = 4
    good = {
        "actions": np.zeros((n, 46)),
        "states": np.zeros((n, 10)),
        "rewards": np.zeros(n),
        "dones": np.zeros(n, dtype=int),
    }
    with pytest.raises(DatasetError, match=r"rewards has shape \(3,\) but actions has shape"):
        EpisodeData(**{**good, "rewards": np.zeros(3)})
    with pytest.raises(DatasetError, match=r"obs\['agentview_image'\] has shape \(5, 2, 2, 3\)"):
        EpisodeData(**good, obs={"agentview_image": np.zeros((5, 2, 2, 3), np.uint8)})
    with pytest.raises(DatasetError, match=r"next_obs\['x'\] has shape \(2, 1\)"):
        EpisodeData(**good, next_obs={"x": np.zeros((2, 1))})
    with pytest.raises(DatasetError, match=r"actions must be 2-D; got shape \(4,\)"):
        EpisodeData(**{**good, "actions": np.zeros(n)})
    with pytest.raises(DatasetError, match="dones has dtype"):
        EpisodeData(**{**good, "dones": np.array(["a"] * n)})
    with pytest.raises(DatasetError, match="allowed: str, int, float, bool"):
        EpisodeData(**good, attrs={"seed": [1, 2]})
    with pytest.raises(DatasetError, match="num_samples"):
        EpisodeData(**good, attrs={"num_samples": 3})
    with pytest.raises(DatasetError, match="without '/'"):
        EpisodeData(**good, obs={"a/b": np.zeros((n, 1))})
    assert issubclass(DatasetError, DexdashError)


def test_episode_converts_dtypes():
    episode = EpisodeData(
        actions=[[0.0, 1.0]],
        states=np.zeros((1, 3), dtype=np.float32),
        rewards=[1],
        dones=[True],
        attrs={"seed": np.int64(3), "success": np.bool_(False)},
    )
    assert len(episode) == 1
    assert episode.states.dtype == np.float64
    assert episode.dones.dtype == np.int64
    assert episode.attrs == {"seed": 3, "success": False}
    assert type(episode.attrs["seed"]) is int


def test_unknown_demo_and_obs_key_list_valid_ones(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(0, make_episode(3))
        writer.write_episode(1, make_episode(3))
    with DatasetReader(path) as reader:
        with pytest.raises(DatasetError, match="unknown demo 'demo_5'; valid: demo_0, demo_1"):
            reader.episode("demo_5")
        with pytest.raises(DatasetError, match="unknown demo 9; valid: demo_0, demo_1"):
            reader.episode(9)
        with pytest.raises(
            DatasetError,
            match=r"unknown obs key.*'pointcloud'.*valid: agentview_image, robot0_eef_hand, "
            "robot0_eef_pos",
        ):
            reader.episode(0, obs_keys=["robot0_eef_pos", "pointcloud"])


def test_obs_keys_selects_subset(tmp_path):
    path = tmp_path / "demos.hdf5"
    episode = make_episode(3)
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(0, episode)
    with DatasetReader(path) as reader:
        got = reader.episode(0, obs_keys=["robot0_eef_pos"])
        assert list(got.obs) == ["robot0_eef_pos"]
        assert list(got.next_obs) == ["robot0_eef_pos"]
        np.testing.assert_array_equal(got.obs["robot0_eef_pos"], episode.obs["robot0_eef_pos"])
        none = reader.episode(0, obs_keys=[])
        assert none.obs == {} and none.next_obs == {}


def test_episode_without_obs_or_model_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    episode = EpisodeData(
        actions=np.ones((2, 46)), states=np.ones((2, 5)), rewards=np.zeros(2), dones=[0, 1]
    )
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        writer.write_episode(0, episode)
    with h5py.File(path, "r") as f:
        assert set(f["data/demo_0"].keys()) == {"actions", "states", "rewards", "dones"}
        assert "model_file" not in f["data/demo_0"].attrs
    with DatasetReader(path) as reader:
        got = reader.episode(0)
        assert got.model_file is None and got.obs == {} and got.attrs == {}
        assert_episodes_equal(got, episode)


def test_reads_foreign_file_without_states(tmp_path):
    path = tmp_path / "real.hdf5"
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(ENV_ARGS)
        demo = data.create_group("demo_0")
        demo.attrs["num_samples"] = 3
        demo.attrs["extents"] = np.array([1.0, 2.0])
        demo["actions"] = np.zeros((3, 46))
        demo["obs/robot0_eef_pos"] = np.zeros((3, 6))
    with DatasetReader(path) as reader:
        assert reader.total == 3
        got = reader.episode(0)
        assert got.states.shape == (3, 0)
        np.testing.assert_array_equal(got.rewards, np.zeros(3))
        np.testing.assert_array_equal(got.dones, np.zeros(3))
        assert got.attrs == {}


def test_missing_and_garbage_files(tmp_path):
    missing = tmp_path / "nope.hdf5"
    with pytest.raises(DatasetError, match=re.escape(f"{missing}: no such file")):
        DatasetReader(missing)
    with pytest.raises(DatasetError, match="no such file"):
        read_env_args(missing)

    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"this is not hdf5" * 64)
    with pytest.raises(DatasetError, match=re.escape(f"{garbage}: not an HDF5 file")):
        DatasetReader(garbage)

    with pytest.raises(DatasetError, match="not a file"):
        DatasetReader(tmp_path)

    no_data = tmp_path / "no_data.hdf5"
    with h5py.File(no_data, "w") as f:
        f.create_group("other")
    with pytest.raises(DatasetError, match=r"no 'data' group.*other"):
        DatasetReader(no_data)

    bad_json = tmp_path / "bad_json.hdf5"
    with h5py.File(bad_json, "w") as f:
        f.create_group("data").attrs["env_args"] = "{not json"
    with pytest.raises(DatasetError, match="not valid JSON"):
        DatasetReader(bad_json)


def test_closed_reader_and_writer(tmp_path):
    path = tmp_path / "demos.hdf5"
    writer = DatasetWriter(path, env_args=ENV_ARGS)
    writer.close()
    writer.close()
    with pytest.raises(DatasetError, match="writer is closed"):
        writer.write_episode(0, make_episode(2))
    reader = DatasetReader(path)
    reader.close()
    reader.close()
    with pytest.raises(DatasetError, match="reader is closed"):
        reader.episode(0)


def test_flushed_demos_survive_a_writer_that_never_closes(tmp_path):
    path = tmp_path / "crash.hdf5"
    script = textwrap.dedent(
        f"""
        import os, sys
        import numpy as np
        from dexdash.io.hdf5 import DatasetWriter, EpisodeData
        writer = DatasetWriter({str(path)!r}, env_args={{"env_name": "lift_box"}})
        for i in range(2):
            n = 3 + i
            writer.write_episode(i, EpisodeData(
                actions=np.full((n, 46), float(i)),
                states=np.zeros((n, 4)),
                rewards=np.zeros(n),
                dones=np.zeros(n, dtype=int),
                obs={{"agentview_image": np.full((n, 4, 4, 3), i, dtype=np.uint8)}},
            ))
        os._exit(0)
        """
    )
    repo_root = Path(__file__).resolve().parents[2]
    python_path = [str(repo_root), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(python_path)}
    subprocess.run([sys.executable, "-c", script], check=True, timeout=60, env=env)
    with DatasetReader(path) as reader:
        assert reader.demo_names == ["demo_0", "demo_1"]
        assert reader.total == 7
        np.testing.assert_array_equal(reader.episode(1).actions, np.ones((4, 46)))
        np.testing.assert_array_equal(
            reader.episode(1).obs["agentview_image"], np.ones((4, 4, 4, 3), np.uint8)
        )
