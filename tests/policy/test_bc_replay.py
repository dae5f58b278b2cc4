"""The BC policy and the replay agent."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.errors import DatasetError, UnknownNameError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy import load_agent
from dexdash.policy.agents.replay import ReplayPolicy
from dexdash.policy.algos.bc.policy import BCPolicy
from dexdash.policy.checkpoint.file import load_checkpoint
from tests.helpers.policies import ENV_ARGS, make_obs, write_dataset


def test_bc_acts_in_batches(bc_path):
    policy, info = load_agent(bc_path, device="cpu")
    assert isinstance(policy, BCPolicy) and info.algo_name == "bc"
    policy.start_episode(3)
    actions = policy.act_batch([make_obs(i) for i in range(3)])
    assert actions.shape == (3, 46) and np.all(np.isfinite(actions))
    policy.start_episode()
    np.testing.assert_allclose(policy(make_obs(1)), actions[1], rtol=1e-6, atol=1e-6)


def test_bc_state_dict_uses_robomimic_names(bc_path):
    keys = set(load_checkpoint(bc_path).model)
    assert keys == {
        "policy.nets.mlp._model.0.weight",
        "policy.nets.mlp._model.0.bias",
        "policy.nets.mlp._model.2.weight",
        "policy.nets.mlp._model.2.bias",
        "policy.nets.decoder.nets.action.weight",
        "policy.nets.decoder.nets.action.bias",
    }


def test_bc_unnormalizes_within_the_action_range(bc_path):
    policy, _ = load_agent(bc_path, device="cpu")
    stats = load_checkpoint(bc_path).action_normalization_stats["actions"]
    offset, scale = np.asarray(stats["offset"][0]), np.asarray(stats["scale"][0])
    action = policy(make_obs())
    assert np.all(action >= offset - scale - 1e-6) and np.all(action <= offset + scale + 1e-6)


def _demo_actions(path):
    with DatasetReader(path) as reader:
        return [reader.episode(name, obs_keys=[]).actions for name in reader.demo_names]


def test_replay_plays_demo_i_in_episode_i_then_holds(tmp_path):
    path = write_dataset(tmp_path / "demos.hdf5", demos=3, steps=5)
    demos = _demo_actions(path)
    policy, info = load_agent(f"replay:{path}")
    assert isinstance(policy, ReplayPolicy)
    assert info.algo_name == "replay" and info.env_metadata == ENV_ARGS and info.path == path
    for i in range(2):
        policy.start_episode()
        assert policy.current_demos == (f"demo_{i}",)
        got = np.stack([policy(make_obs()) for _ in range(7)])
        np.testing.assert_allclose(got[:5], demos[i])
        np.testing.assert_allclose(got[5:], np.stack([demos[i][-1]] * 2))
    with pytest.raises(DatasetError, match="out of demos"):
        policy.start_episode(2)
    policy.start_episode()
    np.testing.assert_allclose(policy(make_obs()), demos[2][0])


def test_replay_batches_take_consecutive_demos(tmp_path):
    path = write_dataset(tmp_path / "demos.hdf5", demos=3, steps=4)
    demos = _demo_actions(path)
    policy = ReplayPolicy(path)
    policy.start_episode(2)
    assert policy.current_demos == ("demo_0", "demo_1")
    np.testing.assert_allclose(
        policy.act_batch([make_obs(), make_obs()]), [demos[0][0], demos[1][0]]
    )
    assert policy.next_episode == 2


def test_replay_can_refuse_to_run_past_the_end(tmp_path):
    path = write_dataset(tmp_path / "demos.hdf5", demos=1, steps=3)
    policy = ReplayPolicy(path, on_end="error")
    with pytest.raises(DatasetError, match="call start_episode"):
        policy(make_obs())
    policy.start_episode()
    for _ in range(3):
        policy(make_obs())
    with pytest.raises(DatasetError, match="step 3 is past the end of the demo \\(3 actions\\)"):
        policy(make_obs())
    with pytest.raises(UnknownNameError, match="valid: hold, error"):
        ReplayPolicy(path, on_end="loop")


def test_replay_of_a_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_agent(f"replay:{tmp_path / 'missing.hdf5'}")
