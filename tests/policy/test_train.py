"""Training on a small synthetic robomimic HDF5."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
import torch

from dexdash.errors import DatasetError, UnknownNameError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy import load_agent
from dexdash.policy.train import TrainResult, train
from dexdash.policy.train.data import sequence_index
from dexdash.policy.train.lr_schedule import lr_schedule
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
    with pytest.warns(UserWarning, match="robomimic builds its default UNet"):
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

    # What robomimic 0.5's train.py writes.
    raw = torch.load(out, map_location="cpu", weights_only=True)
    config = json.loads(raw["config"])
    assert raw["algo_name"] == config["algo_name"] == "diffusion_policy"
    assert raw["env_metadata"] == {**ENV_ARGS, "lang": None}
    assert config["train"]["num_epochs"] == 6 and config["train"]["seed"] == 0
    assert config["train"]["data"] == [{"path": str(dataset)}]
    assert config["train"]["frame_stack"] == 2 and config["train"]["seq_length"] == 8
    assert config["train"]["action_config"] == {"actions": {"normalization": "min_max"}}
    assert config["algo"]["unet"]["down_dims"] == [16, 32]
    optim = config["algo"]["optim_params"]["policy"]
    assert optim["learning_rate"]["initial"] == 3e-3
    assert optim["num_epochs"] == 6 and optim["num_train_batches"] >= 1
    assert config["observation"]["encoder"]["low_dim"]["core_class"] is None
    assert config["observation"]["modalities"]["obs"]["low_dim"] == list(OBS_DIMS)
    shapes = raw["shape_metadata"]
    assert shapes["ac_dim"] == 46 and shapes["use_depths"] is False
    assert list(shapes["all_shapes"]) == shapes["all_obs_keys"] == sorted(OBS_DIMS)
    assert shapes["all_shapes"]["robot0_eef_hand"] == [32]
    assert set(raw["obs_normalization_stats"]["object_pos"]) == {"offset", "scale"}
    assert set(raw["action_normalization_stats"]["actions"]) == {"offset", "scale"}
    assert set(raw["model"]) == {"nets", "optimizers", "lr_schedulers", "ema"}
    assert raw["model"]["ema"] is not None
    assert raw["variable_state"]["epoch"] == 6
    marker = raw["dexdash"]
    assert marker["robomimic_version"] == "0.5" and marker["robomimic_builds"] is False
    assert marker["unet"] == {"n_groups": 8} and len(marker["epoch_losses"]) == 6

    for path in (out, *result.epoch_paths):
        policy, info = load_agent(path, device="cpu", dp_eval_steps=2)
        assert info.env_metadata == {**ENV_ARGS, "lang": None} and info.horizon == 400
        policy.start_episode()
        action = policy(make_obs())
        assert action.shape == (46,) and np.all(np.isfinite(action))


@pytest.mark.parametrize("version", ["0.3", "0.4", "0.5"])
def test_bc_checkpoints_take_the_form_of_the_robomimic_version(dataset, tmp_path, version):
    # The dataset's actions reach 1.5, which an unnormalised policy's tanh cannot.
    warns = pytest.warns(UserWarning, match=rf"robomimic {version} does not normalise actions")
    with warns if version != "0.5" else contextlib.nullcontext():
        result = train(
            dataset=dataset,
            algo="bc",
            out=tmp_path / "bc.pth",
            epochs=1,
            batch_size=32,
            progress=False,
            config_overrides=SMALL_BC,
            robomimic_version=version,
        )
    raw = torch.load(result.path, map_location="cpu", weights_only=True)
    config = json.loads(raw["config"])
    stat_keys = set(raw["obs_normalization_stats"]["object_pos"])
    if version == "0.5":
        assert set(raw["model"]) == {"nets", "optimizers", "lr_schedulers"}
        assert stat_keys == {"offset", "scale"} and "action_normalization_stats" in raw
        assert config["train"]["data"] == [{"path": str(dataset)}]
    else:
        assert all(k.startswith("policy.nets.") for k in raw["model"])  # the bare state dict
        assert stat_keys == {"mean", "std"} and "action_normalization_stats" not in raw
        assert config["train"]["data"] == str(dataset)
        assert "action_keys" not in config["train"] and "variable_state" not in raw
    assert ("use_depths" in raw["shape_metadata"]) is (version != "0.3")
    assert ("lang" in raw["env_metadata"]) is (version == "0.5")
    assert raw["dexdash"]["robomimic_version"] == version
    policy, _ = load_agent(result.path, device="cpu")
    assert policy.spec.obs_normalizer.float64_first is (version == "0.3")
    policy.start_episode()
    assert policy(make_obs()).shape == (46,)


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
    with pytest.raises(ValueError, match=r"robomimic 0\.3 has no diffusion_policy"):
        train(
            dataset=dataset, algo="diffusion_policy", out=tmp_path / "x.pth", epochs=1,
            robomimic_version="0.3",
        )  # fmt: skip
    with pytest.raises(ValueError, match=r"allowed: 0\.3, 0\.4, 0\.5"):
        train(dataset=dataset, algo="bc", out=tmp_path / "x.pth", epochs=1, robomimic_version="1")
    with pytest.raises(ValueError, match="trains bc with an MLP"):
        train(
            dataset=dataset, algo="bc", out=tmp_path / "x.pth", epochs=1, progress=False,
            config_overrides={"algo": {"rnn": {"enabled": True}}},
        )  # fmt: skip
    assert not (tmp_path / "x.pth").exists()


def _rates(schedule_config: dict, *, epochs: int, batches: int) -> list[float]:
    """The learning rate after each epoch of `batches` batches under robomimic's schedule."""
    param = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.SGD([param], lr=1.0)
    config = {"algo": {"optim_params": {"policy": {"learning_rate": schedule_config}}}}
    schedule = lr_schedule(optimizer, config, total_steps=epochs * batches)
    rates = []
    for _ in range(epochs):
        for _ in range(batches):
            optimizer.step()
            schedule.after_batch()
        schedule.after_epoch()
        rates.append(optimizer.param_groups[0]["lr"])
    return rates


def test_learning_rate_schedules_are_robomimics():
    constant = {"scheduler_type": "multistep", "epoch_schedule": []}
    assert _rates(constant, epochs=3, batches=2) == [1.0, 1.0, 1.0]
    by_epoch = {"scheduler_type": "multistep", "epoch_schedule": [2], "decay_factor": 0.1}
    assert _rates(by_epoch, epochs=3, batches=2) == pytest.approx([1.0, 0.1, 0.1])
    by_batch = {**by_epoch, "step_every_batch": True}  # milestones count batches
    assert _rates(by_batch, epochs=3, batches=2) == pytest.approx([0.1, 0.1, 0.1])
    cosine = {"scheduler_type": "cosine", "step_every_batch": True, "warmup_steps": 0}
    rates = _rates(cosine, epochs=4, batches=2)
    assert rates[1] == pytest.approx(0.5) and rates[-1] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="allowed: multistep, linear, cosine"):
        _rates({"scheduler_type": "step"}, epochs=1, batches=1)
    with pytest.raises(ValueError, match="needs step_every_batch"):
        _rates({"scheduler_type": "cosine"}, epochs=1, batches=1)
