"""Safe loading, saving and validation of robomimic checkpoint dicts."""

from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.errors import CheckpointError
from dexdash.policy import load_agent, policy_from_checkpoint, validate_for_env
from dexdash.policy.algos import SUPPORTED_ALGOS
from dexdash.policy.checkpoint.file import REQUIRED_KEYS, load_checkpoint, save_checkpoint
from tests.helpers.policies import ENV_ARGS, OBS_DIMS, dp_checkpoint_dict, write_dp_checkpoint


class _WritesMarker:
    """Unpickling this object would create `path` (it is never allowed to)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


def _raw(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def test_round_trip(dp_path):
    raw = _raw(dp_path)
    assert set(REQUIRED_KEYS) <= set(raw)
    assert isinstance(raw["config"], str)
    assert isinstance(raw["obs_normalization_stats"]["robot0_eef_pos"]["mean"], list)
    ckpt = load_checkpoint(dp_path)
    expected = dp_checkpoint_dict()
    assert ckpt.algo_name == "diffusion_policy"
    assert ckpt.config == json.loads(json.dumps(expected["config"]))
    assert ckpt.env_metadata == ENV_ARGS
    assert ckpt.action_dim == 46
    assert ckpt.obs_keys == tuple(OBS_DIMS)
    assert ckpt.horizon == 400
    for key, value in expected["model"]["nets"].items():
        torch.testing.assert_close(ckpt.model["nets"][key], value)
    info = ckpt.info()
    assert info.path == dp_path and info.source == str(dp_path)
    assert info.obs_keys == tuple(OBS_DIMS) and info.horizon == 400


def test_saved_file_opens_weights_only_and_leaves_no_temp_files(tmp_path):
    path = write_dp_checkpoint(tmp_path / "sub" / "dp.pth")
    assert set(_raw(path)) >= set(REQUIRED_KEYS)
    assert sorted(p.name for p in path.parent.iterdir()) == ["dp.pth"]


def test_numpy_stats_are_saved_as_lists(tmp_path):
    kwargs = dp_checkpoint_dict()
    kwargs["obs_normalization_stats"] = {
        k: {"mean": np.zeros((1, d)), "std": np.ones((1, d))} for k, d in OBS_DIMS.items()
    }
    path = save_checkpoint(tmp_path / "np.pth", **kwargs)
    raw = _raw(path)
    assert raw["obs_normalization_stats"]["object_pos"]["std"] == [[1.0, 1.0, 1.0]]


def test_pickled_object_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "marker"
    data = {"model": {}, "algo_name": "bc", "payload": _WritesMarker(marker)}
    path = tmp_path / "evil.pth"
    torch.save(data, path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    message = str(err.value)
    assert str(path) in message
    assert "unsafe unpickling" in message and "trust_checkpoint=True" in message
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_agent(path)
    assert not marker.exists()


def test_legacy_format_pickled_object_is_refused(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "legacy.pth"
    torch.save({"payload": _WritesMarker(marker)}, path, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_checkpoint(path)
    assert not marker.exists()


def test_plain_pickle_is_not_a_torch_file(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "plain.pth"
    path.write_bytes(pickle.dumps({"payload": _WritesMarker(marker)}))
    with pytest.raises(CheckpointError, match="not a torch checkpoint file"):
        load_checkpoint(path)
    assert not marker.exists()


def test_trust_checkpoint_loads_a_file_with_pickled_arrays(tmp_path):
    data = dp_checkpoint_dict()
    data["config"] = json.dumps(data["config"])
    data["obs_normalization_stats"] = {
        k: {"mean": np.zeros((1, d)), "std": np.ones((1, d))} for k, d in OBS_DIMS.items()
    }
    path = tmp_path / "arrays.pth"
    torch.save(data, path)
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_checkpoint(path)
    ckpt = load_checkpoint(path, trust_checkpoint=True)
    assert ckpt.algo_name == "diffusion_policy"
    policy, _ = policy_from_checkpoint(path, trust_checkpoint=True)
    assert policy is not None


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(CheckpointError, match="no such file") as err:
        load_checkpoint(tmp_path / "nope.pth")
    assert "nope.pth" in str(err.value)
    with pytest.raises(CheckpointError, match="is a directory"):
        load_checkpoint(tmp_path)


@pytest.mark.skipif(
    os.name != "posix" or os.geteuid() == 0, reason="root (or non-POSIX) can read any file"
)
def test_unreadable_file(dp_path):
    dp_path.chmod(0)
    try:
        with pytest.raises(CheckpointError, match="cannot read"):
            load_checkpoint(dp_path)
    finally:
        dp_path.chmod(0o644)


def test_not_a_torch_file(tmp_path, dp_path):
    text = tmp_path / "notes.pth"
    text.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a torch checkpoint file") as err:
        load_checkpoint(text)
    assert str(text) in str(err.value)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(dp_path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a torch checkpoint file"):
        load_checkpoint(truncated)
    listed = tmp_path / "list.pth"
    torch.save([1, 2, 3], listed)
    with pytest.raises(CheckpointError, match="expected a robomimic checkpoint dict"):
        load_checkpoint(listed)


def test_missing_keys_are_listed(tmp_path):
    path = tmp_path / "partial.pth"
    torch.save({"model": {}, "algo_name": "bc", "env_metadata": {}}, path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert "missing key(s) config, shape_metadata" in str(err.value)
    assert str(path) in str(err.value)


def _resaved(tmp_path: Path, **changes) -> Path:
    data = dp_checkpoint_dict()
    data["config"] = json.dumps(data["config"])
    data.update(changes)
    path = tmp_path / "changed.pth"
    torch.save(data, path)
    return path


def test_unsupported_algo_lists_supported(tmp_path):
    path = _resaved(tmp_path, algo_name="bc_rnn")
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert "unsupported algo_name 'bc_rnn'" in str(err.value)
    assert f"supported: {', '.join(SUPPORTED_ALGOS)}" in str(err.value)


def test_action_dim_must_be_46(tmp_path):
    meta = dp_checkpoint_dict()["shape_metadata"] | {"ac_dim": 7}
    with pytest.raises(CheckpointError, match="action dim is 7; dexdash envs take 46"):
        load_checkpoint(_resaved(tmp_path, shape_metadata=meta))


def test_config_must_be_json(tmp_path):
    with pytest.raises(CheckpointError, match="'config' is not valid JSON"):
        load_checkpoint(_resaved(tmp_path, config="{not json"))


def test_weights_that_do_not_fit_the_config(tmp_path):
    data = dp_checkpoint_dict(ema=False)
    name = "policy.noise_pred_net.final_conv.1.weight"
    del data["model"]["nets"][name]
    path = save_checkpoint(tmp_path / "broken.pth", **data)
    with pytest.raises(CheckpointError, match=re.escape(f"missing {name}")):
        policy_from_checkpoint(path)


def test_depth_observations_are_refused(tmp_path):
    data = dp_checkpoint_dict()
    data["config"]["observation"]["modalities"]["obs"]["depth"] = ["agentview_depth"]
    path = save_checkpoint(tmp_path / "depth.pth", **data)
    with pytest.raises(CheckpointError, match="depth observations \\(agentview_depth\\)"):
        policy_from_checkpoint(path)


def test_an_image_key_without_a_shape_is_refused(tmp_path):
    data = dp_checkpoint_dict()
    data["config"]["observation"]["modalities"]["obs"]["rgb"] = ["agentview_image"]
    path = save_checkpoint(tmp_path / "rgb.pth", **data)
    with pytest.raises(
        CheckpointError, match="all_shapes has no entry for obs key 'agentview_image'"
    ):
        policy_from_checkpoint(path)


def test_validate_for_env_lists_missing_keys(dp_path):
    ckpt = load_checkpoint(dp_path)
    validate_for_env(ckpt, [*OBS_DIMS, "agentview_image"])
    with pytest.raises(CheckpointError) as err:
        validate_for_env(ckpt.info(), ["robot0_eef_pos", "robot0_eef_quat", "robot0_eef_hand"])
    message = str(err.value)
    assert "does not provide: object_pos, object_quat" in message
    assert "provides: robot0_eef_hand, robot0_eef_pos, robot0_eef_quat" in message
    assert str(dp_path) in message


def test_validate_for_env_checks_shapes_given_a_mapping(dp_path):
    ckpt = load_checkpoint(dp_path)
    validate_for_env(ckpt, {k: (d,) for k, d in OBS_DIMS.items()})
    observation = {k: np.zeros(d) for k, d in OBS_DIMS.items()}
    validate_for_env(ckpt, observation)
    observation["robot0_eef_hand"] = np.zeros(16)
    with pytest.raises(CheckpointError, match="robot0_eef_hand has 16 values in the env, 32"):
        validate_for_env(ckpt, observation)
