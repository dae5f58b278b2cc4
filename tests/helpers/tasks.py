"""What the tests of a task share: its expert's episodes on the seeds an evaluation uses, the
seed's initial state and episode, and a check that its cameras and point cloud see it."""

from __future__ import annotations

import numpy as np

from dexdash.contract import OBS_OBJECT_POS, OBS_POINTCLOUD, image_obs_key
from dexdash.env import make_env
from dexdash.seeding import derive_seed
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert


def expert_episode(env: BimanualEnv, seed: int) -> tuple[bool, list[np.ndarray]]:
    """One expert episode of `env` from `seed`, ended at its first success or its task's
    default horizon: whether it succeeded, and the states before each step and after the
    last."""
    expert = make_expert(env)
    env.seed(seed)
    obs = env.reset()
    expert.start_episode()
    states = [env.get_state()["states"]]
    done = False
    for _ in range(env.task.default_horizon):
        obs, _, done, _ = env.step(expert(obs))
        states.append(env.get_state()["states"])
        if done:
            break
    return done, states


def expert_failures(task: str, n: int = 50, base_seed: int = 0) -> list[int]:
    """The episode indices, of `dexdash eval --agent expert --env <task> --n_rollouts <n>
    --seed <base_seed>`'s, on which the expert does not succeed."""
    env = make_env(task)
    failed = [i for i in range(n) if not expert_episode(env, derive_seed(base_seed, i))[0]]
    env.close()
    return failed


def assert_same_episode_for_one_seed(task: str, seed: int) -> None:
    """Two envs of `task` on `seed` start from one state and run one expert episode."""
    a, b = make_env(task, seed=seed), make_env(task, seed=seed)
    np.testing.assert_array_equal(a.get_state()["states"], b.get_state()["states"])
    (a_done, a_states), (b_done, b_states) = expert_episode(a, seed), expert_episode(b, seed)
    assert a_done and b_done and len(a_states) == len(b_states)
    for x, y in zip(a_states, b_states, strict=True):
        np.testing.assert_array_equal(x, y)
    other = expert_episode(a, seed + 1)[1][0]
    assert not np.array_equal(other, a_states[0])  # another seed, another scene


def assert_cameras_see_the_object(task: str) -> None:
    """An env of `task` with a camera and a point cloud: the image is an image and points of
    the cloud lie on the task's object."""
    env = make_env(
        task,
        seed=0,
        camera_names=["agentview"],
        camera_height=96,
        camera_width=96,
        pointcloud=True,
        pointcloud_points=2048,
    )
    obs = env.reset()
    image = obs[image_obs_key("agentview")]
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8 and image.std() > 10
    cloud = obs[OBS_POINTCLOUD]
    assert cloud.shape == (2048, 6) and np.isfinite(cloud).all()
    near = np.linalg.norm(cloud[:, :3] - obs[OBS_OBJECT_POS], axis=1) < 0.08
    assert near.sum() >= 3
    env.close()
