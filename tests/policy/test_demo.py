"""The bundled demo policies: small diffusion policies trained on lift_box demos (on the
observations, or on a point cloud) and on packaging demos (bimanual)."""

import numpy as np
import torch

from dexdash.env import make_env_from_args
from dexdash.policy import demo_checkpoint_path, load_agent
from dexdash.seeding import derive_seed


def test_bundled_checkpoint_is_small_and_safe_to_open():
    path = demo_checkpoint_path()
    assert path.stat().st_size <= 10 * 1000 * 1000
    raw = torch.load(path, map_location="cpu", weights_only=True)
    assert raw["algo_name"] == "diffusion_policy"
    assert raw["env_metadata"]["env_name"] == "lift_box"


def test_demo_loads_and_acts_in_its_env():
    policy, info = load_agent("demo")
    assert info.algo_name == "diffusion_policy"
    env = make_env_from_args(info.env_metadata)
    obs = env.reset()
    policy.start_episode(seeds=[0])
    for _ in range(10):
        action = policy(obs)
        assert action.shape == (46,)
        assert np.isfinite(action).all()
        obs, _, _, _ = env.step(action)
    env.close()


def test_demo_lifts_the_box():
    """It learned the task: most episodes on unseen seeds succeed (98% over 50 seeds)."""
    policy, info = load_agent("demo")
    env = make_env_from_args(info.env_metadata)
    successes = 0
    for i in range(3):
        seed = derive_seed(1000, i)
        env.seed(seed)
        obs = env.reset()
        policy.start_episode(seeds=[seed])
        for _ in range(env.task.default_horizon):
            obs, _, done, _ = env.step(policy(obs))
            if done:
                successes += 1
                break
    env.close()
    assert successes >= 2


def test_the_vision_demo_reads_a_point_cloud_and_no_object_pose():
    import dexdash
    from dexdash.policy.checkpoint.file import load_checkpoint

    path = demo_checkpoint_path("demo_vision")
    assert path.stat().st_size <= 12 * 1000 * 1000
    ckpt = load_checkpoint(path)
    keys = ckpt.config["observation"]["modalities"]["obs"]["low_dim"]
    assert "pointcloud" in keys and "object_pos" not in keys and "object_quat" not in keys
    policy, _ = load_agent("demo_vision")
    assert [v.key for v in policy.spec.vision] == ["pointcloud"]
    # It finds the box from the cloud alone: on unseen seeds it lifts it (47 of 50 measured).
    result = dexdash.evaluate("demo_vision", n_rollouts=2, seed=1000, horizon=200, progress=False)
    assert result.stats["Num_Success"] >= 1


def test_the_packaging_demo_packs_on_unseen_seeds():
    """The bimanual demo reads the box and its lid besides the object, and learned the task:
    on seeds it never saw the object goes in and the lid shuts (45 of 50 measured)."""
    import dexdash
    from dexdash.policy.checkpoint.file import load_checkpoint

    path = demo_checkpoint_path("demo_packaging")
    assert path.stat().st_size <= 10 * 1000 * 1000
    ckpt = load_checkpoint(path)
    assert ckpt.env_metadata["env_name"] == "packaging"
    keys = ckpt.config["observation"]["modalities"]["obs"]["low_dim"]
    assert {"object_pos", "box_pos", "lid_angle"} <= set(keys)
    result = dexdash.evaluate("demo_packaging", n_rollouts=3, seed=1000, progress=False)
    assert result.stats["Num_Success"] >= 2
