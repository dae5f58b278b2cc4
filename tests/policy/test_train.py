"""Training on a small synthetic robomimic HDF5."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dexdash.errors import DatasetError, UnknownNameError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy import load_agent
from dexdash.policy.train import TrainResult, sequence_index, train
from tests.helpers.policies import ENV_ARGS, OBS_DIMS, SMALL_BC, SMALL_DP, make_obs, write_dataset


def test_sequence_windows_pad_like_robomimic():
    obs_rows, action_rows = sequence_index([3, 2], observation_horizon=2, prediction_horizon=4)
    np.testing.assert_array_equal(obs_rows, [[0, 0], [0, 1], [1, 2], [3, 3], [3, 4]])
    np.testing.assert_array_equal(
        action_rows,
        [[0, 0, 1, 2], [0, 1, 2, 2], [1, 2, 2, 2], [3, 3, 4, 4], [3, 4, 4, 4]],
    )


def test_diffusion_training_lowers_the_loss_and_writes_loadable_checkpoints(dataset, tmp_path):
    out = tmp_path / "runs" / "dp.pth"
    result = train(
        dataset=dataset,
        algo="diffusion_policy",
        out=out,
        epochs=6,
        batch_size=16,
        lr=3e-3,
        checkpoint_every=3,
        progress=False,
        config_overrides=SMALL_DP,
    )
    assert isinstance(result, TrainResult)
    assert result.path == out and len(result.losses) == 6
    assert result.final_loss == result.losses[-1] < result.losses[0]
    assert result.epoch_paths == (out.with_name("dp_epoch3.pth"), out.with_name("dp_epoch6.pth"))

    raw = torch.load(out, map_location="cpu", weights_only=True)
    config = json.loads(raw["config"])
    assert raw["algo_name"] == config["algo_name"] == "diffusion_policy"
    assert raw["env_metadata"] == ENV_ARGS
    assert config["train"]["num_epochs"] == 6 and config["train"]["seed"] == 0
    assert config["train"]["frame_stack"] == 2 and config["train"]["seq_length"] == 8
    assert config["algo"]["unet"]["down_dims"] == [16, 32]
    assert config["algo"]["optim_params"]["policy"]["learning_rate"]["initial"] == 3e-3
    assert config["observation"]["modalities"]["obs"]["low_dim"] == list(OBS_DIMS)
    assert raw["shape_metadata"]["ac_dim"] == 46
    assert raw["shape_metadata"]["all_shapes"]["robot0_eef_hand"] == [32]
    assert isinstance(raw["obs_normalization_stats"]["object_pos"]["mean"], list)
    assert raw["model"]["ema"] is not None
    assert raw["variable_state"]["epoch"] == 6

    for path in (out, *result.epoch_paths):
        policy, info = load_agent(path, device="cpu", dp_eval_steps=2)
        assert info.env_metadata == ENV_ARGS and info.horizon == 400
        policy.start_episode()
        action = policy(make_obs())
        assert action.shape == (46,) and np.all(np.isfinite(action))


def test_ddim_override_disables_ddpm(dataset, tmp_path):
    overrides = {"algo": {**SMALL_DP["algo"], "ddim": {"enabled": True, "num_train_timesteps": 20}}}
    result = train(
        dataset=dataset,
        algo="diffusion_policy",
        out=tmp_path / "ddim.pth",
        epochs=1,
        batch_size=32,
        progress=False,
        config_overrides=overrides,
    )
    policy, info = load_agent(result.path, device="cpu")
    assert info.config["algo"]["ddpm"]["enabled"] is False
    assert policy.settings.scheduler == "ddim"


def test_bc_training_fits_the_demos(dataset, tmp_path):
    result = train(
        dataset=dataset,
        algo="bc",
        out=tmp_path / "bc.pth",
        epochs=30,
        batch_size=16,
        lr=3e-3,
        progress=False,
        config_overrides=SMALL_BC,
    )
    assert result.final_loss < 0.3 * result.losses[0]
    policy, info = load_agent(result.path, device="cpu")
    assert info.algo_name == "bc"
    with DatasetReader(dataset) as reader:
        demo = reader.episode(0, obs_keys=list(OBS_DIMS))
    policy.start_episode(len(demo))
    predicted = policy.act_batch([{k: v[t] for k, v in demo.obs.items()} for t in range(len(demo))])
    baseline = np.abs(demo.actions - demo.actions.mean(axis=0)).mean()
    assert np.abs(predicted - demo.actions).mean() < 0.5 * baseline


def test_training_is_seeded(dataset, tmp_path):
    def run(seed, name):
        return train(
            dataset=dataset,
            algo="bc",
            out=tmp_path / name,
            epochs=2,
            batch_size=32,
            seed=seed,
            progress=False,
            config_overrides=SMALL_BC,
        ).losses

    assert run(1, "a.pth") == run(1, "b.pth")
    assert run(1, "c.pth") != run(2, "d.pth")


def test_training_errors(tmp_path, dataset):
    with pytest.raises(UnknownNameError, match="valid: bc, diffusion_policy"):
        train(dataset=dataset, algo="bc_rnn", out=tmp_path / "x.pth", epochs=1)
    with pytest.raises(ValueError, match="epochs must be an int >= 1"):
        train(dataset=dataset, algo="bc", out=tmp_path / "x.pth", epochs=0)
    no_obs = write_dataset(tmp_path / "no_obs.hdf5", with_obs=False)
    with pytest.raises(DatasetError, match="none of the low-dim obs keys"):
        train(dataset=no_obs, algo="bc", out=tmp_path / "x.pth", epochs=1, progress=False)
    seven = write_dataset(tmp_path / "seven.hdf5", action_dim=7)
    with pytest.raises(DatasetError, match="actions have 7 dims"):
        train(dataset=seven, algo="bc", out=tmp_path / "x.pth", epochs=1, progress=False)
    with pytest.raises(DatasetError, match="no such file"):
        train(dataset=tmp_path / "missing.hdf5", algo="bc", out=tmp_path / "x.pth", epochs=1)
    assert not (tmp_path / "x.pth").exists()
