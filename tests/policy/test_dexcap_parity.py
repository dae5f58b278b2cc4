"""DexCap's point-cloud diffusion policies act in dexdash as in DexCap's robomimic fork.

The fixtures under tests/fixtures/dexcap were made by the fork's own training and rollout
code (`make_dexcap_fixtures.py` there; its README has the source commit and the rules).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.policy import load_agent, read_agent_info
from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy
from dexdash.policy.algos.step_inputs import StepInputs
from tests.helpers.robomimic import dexdash_actions, load_fixture

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "dexcap"
MODEL = FIXTURES / "pcd_ddim" / "model.pth"


def _fixture(case: str) -> tuple[dict, dict[str, np.ndarray], dict[str, np.ndarray]]:
    return load_fixture(FIXTURES / case)


def test_a_dexcap_checkpoint_is_read_as_dexcaps():
    policy, info = load_agent(MODEL, device="cpu")
    assert isinstance(policy, DiffusionPolicy)
    settings = policy.settings
    assert settings.flavor == "dexcap"
    # DexCap queues window[3:13] of the To-1 .. To-1+Ta window: 7 actions from index To+2.
    to, ta = settings.observation_horizon, settings.action_horizon
    assert (to, ta) == (3, 10)
    assert (settings.execute_start, settings.execute_stop) == (5, 12)
    assert [v.key for v in policy.spec.vision] == ["pointcloud"]
    assert info.env_metadata == {}


def test_dexcap_point_cloud_policy_acts_as_in_dexcap():
    torch.set_num_threads(1)  # as the fixture was made
    meta, obs, expected = _fixture("pcd_ddim")
    seeds = [ep["torch_seed"] for ep in meta["rollout"]["episodes"]]
    actions = dexdash_actions(MODEL, obs, seeds)
    assert actions.shape == expected["actions"].shape == (2, 20, 46)
    np.testing.assert_allclose(actions, expected["actions"], rtol=0, atol=1e-5)
    # Inference ran at steps 0, 7 and 14, as in DexCap.
    assert expected["dp/inference_steps"].tolist() == [[0, 7, 14], [0, 7, 14]]


def test_dexcap_encoder_on_the_points_dexcap_drew():
    """With more than 1000 points DexCap keeps a random 1000 (an unseeded randperm): dexdash
    draws its own, seeded, so the actions differ by design; on the points DexCap drew the
    encoder computes what DexCap's computed."""
    torch.set_num_threads(1)
    _, obs, expected = _fixture("pcd_subsample")
    policy, _ = load_agent(MODEL, device="cpu")
    encoder = policy.nets["policy"]["obs_encoder"]
    indices = expected["pointnet/randperm_indices"]  # (E, I, 1000)
    for e in range(2):
        for i, step in enumerate(expected["dp/inference_steps"][e]):
            frames = obs["stacked_frame_index"][e, step]  # the To frames of this inference
            lowdim = np.stack(
                [
                    policy.spec.features({k: obs[k][e, f] for k in policy.spec.obs_keys})
                    for f in frames
                ]
            )
            cloud = obs["pointcloud"][e, frames][:, indices[e, i]]
            inputs = StepInputs(lowdim[None], {"pointcloud": cloud[None]})
            with torch.no_grad():
                out = encoder(*inputs.tensors("cpu"))[0].numpy()
            np.testing.assert_allclose(out, expected["obs_encoder/output"][e, i], atol=1e-5)


def test_dexdash_subsample_is_seeded_per_episode():
    _, obs, _ = _fixture("pcd_subsample")
    short = {k: v[:, :8] for k, v in obs.items()}
    first = dexdash_actions(MODEL, short, [3, 4])
    np.testing.assert_array_equal(first, dexdash_actions(MODEL, short, [3, 4]))
    assert not np.array_equal(first[0], dexdash_actions(MODEL, short, [5, 4])[0])


def test_a_dexcap_checkpoint_names_the_env_it_needs():
    info = read_agent_info(MODEL)
    from dexdash.policy.checkpoint.obs_spec import env_kwargs_for_obs

    kwargs = env_kwargs_for_obs(info.config, info.shape_metadata)
    assert kwargs == {"camera_names": [], "pointcloud": True, "pointcloud_points": 1000}


@pytest.mark.parametrize("ta", [3, 2])
def test_a_dexcap_window_needs_four_actions(tmp_path, ta):
    from dexdash.errors import CheckpointError
    from dexdash.policy.checkpoint.file import load_checkpoint

    ckpt = load_checkpoint(MODEL)
    config = json.loads(json.dumps(ckpt.config))
    config["algo"]["horizon"]["action_horizon"] = ta
    raw = dict(ckpt.raw)
    raw["config"] = json.dumps(config)
    path = tmp_path / "short.pth"
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match="needs an action_horizon of at least 4"):
        read_agent_info(path)


def test_a_dexcap_checkpoint_evaluates_in_the_env_it_is_given():
    import dexdash
    from dexdash.errors import SpecError

    with pytest.raises(SpecError, match="does not say which env it acts in; give --env"):
        dexdash.evaluate(MODEL, n_rollouts=1, horizon=2, progress=False)
    result = dexdash.evaluate(MODEL, env="lift_box", n_rollouts=2, horizon=8, progress=False)
    assert result.stats["Num_Episode"] == 2
