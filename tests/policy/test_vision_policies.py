"""Vision policies end to end: collected with images and clouds, trained, evaluated in sim.

The networks are tiny and trained for one epoch: what is checked is that each part reads
what the other wrote (keys, shapes, encoder settings, the env rendering what the checkpoint
reads), not that the policies succeed.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import dexdash
from dexdash.errors import SpecError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy import load_agent, read_agent_info
from dexdash.policy.checkpoint.file import load_checkpoint
from dexdash.policy.train import train
from dexdash.rollout.plan import plan_run
from dexdash.sim.collect import collect_demos
from dexdash.spec import EvalSpec

SMALL_UNET = {"algo": {"unet": {"down_dims": [16, 32], "diffusion_step_embed_dim": 16}}}


@pytest.fixture(scope="module")
def vision_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision") / "demos.hdf5"
    collect_demos(
        task="lift_box",
        n=1,
        seed=0,
        out=out,
        camera_names=["agentview"],
        pointcloud=True,
        pointcloud_points=1500,
        progress=False,
    )
    return out


def _train(dataset, algo: str, name: str, keys: list[str], **kwargs):
    """One epoch of `algo` on `keys`, batch 32: the checkpoint's path."""
    return train(
        dataset=dataset,
        algo=algo,
        out=dataset.with_name(name),
        epochs=1,
        batch_size=32,
        obs_keys=keys,
        progress=False,
        **kwargs,
    ).path


@pytest.fixture(scope="module")
def rgb_bc(vision_data):
    torch.set_num_threads(2)
    return _train(
        vision_data, "bc", "bc_rgb.pth", ["robot0_eef_pos", "robot0_eef_quat", "agentview_image"]
    )


@pytest.fixture(scope="module")
def cloud_dp(vision_data):
    keys = ["robot0_eef_pos", "robot0_eef_quat", "robot0_eef_hand", "pointcloud"]
    with pytest.warns(UserWarning, match="not robomimic's UNet"):
        return _train(
            vision_data, "diffusion_policy", "dp_pc.pth", keys, config_overrides=SMALL_UNET
        )


def test_collect_records_images_and_colored_clouds(vision_data):
    with DatasetReader(vision_data) as reader:
        obs = reader.episode(0).obs
    assert obs["agentview_image"].dtype == np.uint8
    assert obs["agentview_image"].shape[1:] == (84, 84, 3)
    assert obs["pointcloud"].shape[1:] == (1500, 6) and obs["pointcloud"].dtype == np.float32


def test_an_image_bc_checkpoint_is_robomimics_image_policy(rgb_bc):
    ckpt = load_checkpoint(rgb_bc)
    modalities = ckpt.config["observation"]["modalities"]["obs"]
    assert modalities["rgb"] == ["agentview_image"]
    assert modalities["low_dim"] == ["robot0_eef_pos", "robot0_eef_quat"]
    rgb = ckpt.config["observation"]["encoder"]["rgb"]
    assert rgb["core_class"] == "VisualCore" and rgb["obs_randomizer_class"] == "CropRandomizer"
    assert (
        rgb["obs_randomizer_kwargs"]["crop_height"],
        rgb["obs_randomizer_kwargs"]["crop_width"],
    ) == (76, 76)
    assert ckpt.shape_metadata["all_shapes"]["agentview_image"] == [3, 84, 84]
    assert ckpt.shape_metadata["use_images"] is True
    state = ckpt.model["nets"]
    prefix = "policy.nets.encoder.nets.obs.obs_nets.agentview_image."
    assert f"{prefix}backbone.nets.1.running_mean" in state  # BatchNorm for bc
    # Both names robomimic registers, one tensor: the file holds the backbone once.
    assert state[f"{prefix}backbone.nets.0.weight"] is state[f"{prefix}nets.0.nets.0.weight"]
    assert rgb_bc.stat().st_size < 60e6


def test_trained_vision_policies_act_on_env_observations(rgb_bc, cloud_dp, vision_data):
    with DatasetReader(vision_data) as reader:
        episode = reader.episode(0)
    for path in (rgb_bc, cloud_dp):
        policy, _ = load_agent(path, device="cpu")
        policy.start_episode(1, seeds=[0])
        for t in range(3):
            action = policy({k: v[t] for k, v in episode.obs.items()})
            assert action.shape == (46,) and np.isfinite(action).all()
    ckpt = load_checkpoint(cloud_dp)
    assert ckpt.flavor == "robomimic"  # dexdash's own: robomimic's window, not DexCap's
    assert "pointcloud" in ckpt.config["observation"]["modalities"]["obs"]["low_dim"]  # DexCap
    assert any("obs_nets.pointcloud.layers.0.weight" in k for k in ckpt.model["nets"])


def test_the_env_renders_what_the_checkpoint_reads(rgb_bc, cloud_dp):
    plan = plan_run(EvalSpec(agent=str(rgb_bc), n_rollouts=1), read_agent_info(rgb_bc))
    kwargs = plan.env_args["env_kwargs"]
    assert kwargs["camera_names"] == ["agentview"] and not kwargs["pointcloud"]
    assert (kwargs["camera_height"], kwargs["camera_width"]) == (84, 84)
    plan = plan_run(EvalSpec(agent=str(cloud_dp), n_rollouts=1), read_agent_info(cloud_dp))
    kwargs = plan.env_args["env_kwargs"]
    assert kwargs["camera_names"] == [] and kwargs["pointcloud"]
    assert kwargs["pointcloud_points"] == 1500


def test_env_kwargs_that_take_away_what_the_policy_reads_are_refused(rgb_bc, cloud_dp):
    info = read_agent_info(rgb_bc)
    with pytest.raises(SpecError, match="camera_height 64: the policy reads 84x84 images"):
        plan_run(EvalSpec(agent=str(rgb_bc), env_kwargs={"camera_height": 64}), info)
    with pytest.raises(SpecError, match="reads images of agentview too"):
        plan_run(EvalSpec(agent=str(rgb_bc), env_kwargs={"camera_names": ["top"]}), info)
    with pytest.raises(SpecError, match="pointcloud false"):
        plan_run(
            EvalSpec(agent=str(cloud_dp), env_kwargs={"pointcloud": False}),
            read_agent_info(cloud_dp),
        )


def test_a_camera_the_env_lacks_is_named_with_those_it_has(rgb_bc, tmp_path):
    raw = torch.load(rgb_bc, weights_only=False)
    raw["config"] = raw["config"].replace("agentview_image", "chest_image")
    shapes = raw["shape_metadata"]["all_shapes"]
    shapes["chest_image"] = shapes.pop("agentview_image")
    path = tmp_path / "chest.pth"
    torch.save(raw, path)
    with pytest.raises(
        SpecError,
        match=r"reads images 'chest_image'; the env's cameras give "
        r"agentview_image, top_image, right_wrist_image, left_wrist_image",
    ):
        plan_run(EvalSpec(agent=str(path), n_rollouts=1), read_agent_info(path))


def test_vision_policies_evaluate_in_sim_batched(rgb_bc, cloud_dp):
    for path in (rgb_bc, cloud_dp):
        result = dexdash.evaluate(
            path, n_rollouts=2, horizon=4, seed=0, batch_size=2, progress=False
        )
        assert result.stats["Num_Episode"] == 2


def test_images_and_a_cloud_train_together(vision_data):
    keys = ["robot0_eef_pos", "agentview_image", "pointcloud"]
    path = _train(vision_data, "bc", "bc_mixed.pth", keys)
    policy, _ = load_agent(path, device="cpu")
    # Feature order is robomimic's sorted key order: image (64), cloud (64), then eef pos (6).
    assert policy.spec.order == ("agentview_image", "pointcloud", "robot0_eef_pos")
    assert policy.spec.obs_dim == 64 + 64 + 6
    with DatasetReader(vision_data) as reader:
        obs = reader.episode(0).obs
    policy.start_episode(1, seeds=[0])
    assert np.isfinite(policy({k: v[0] for k, v in obs.items()})).all()


@pytest.mark.parametrize(
    ("algo", "how"), [("bc", "obs_keys"), ("bc", "config"), ("diffusion_policy", "obs_keys")]
)
def test_an_image_only_policy_trains_and_acts(vision_data, algo, how):
    """A policy that reads a camera alone (no low-dim part), chosen by `obs_keys` or by a
    config whose modalities list only rgb, as robomimic trains it."""
    kwargs: dict = {"config_overrides": SMALL_UNET} if algo == "diffusion_policy" else {}
    if how == "obs_keys":
        kwargs["obs_keys"] = ["agentview_image"]
    else:
        rgb_only = {"low_dim": [], "rgb": ["agentview_image"]}
        kwargs["config_overrides"] = {"observation": {"modalities": {"obs": rgb_only}}}
    result = train(
        dataset=vision_data, algo=algo, out=vision_data.with_name(f"{algo}_image_{how}.pth"),
        epochs=1, batch_size=32, progress=False, **kwargs,
    )  # fmt: skip
    modalities = load_checkpoint(result.path).config["observation"]["modalities"]["obs"]
    assert modalities["rgb"] == ["agentview_image"] and modalities["low_dim"] == []
    policy, _ = load_agent(result.path, device="cpu")
    assert policy.spec.obs_keys == () and policy.spec.order == ("agentview_image",)
    with DatasetReader(vision_data) as reader:
        obs = reader.episode(0).obs
    policy.start_episode(1, seeds=[0])
    action = policy({k: v[0] for k, v in obs.items()})
    assert action.shape == (46,) and np.isfinite(action).all()
    assert (
        dexdash.evaluate(
            result.path, n_rollouts=2, horizon=3, seed=0, batch_size=2, progress=False
        ).stats["Num_Episode"]
        == 2
    )
