"""`ball_collect`: its expert on 50 evaluation seeds, its success rule on set states (in,
just outside, above the rim, in a turned basket), one episode per seed, its cameras."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.env import make_env
from dexdash.sim.rotations import yaw_quat
from tests.helpers.tasks import (
    assert_cameras_see_the_object,
    assert_same_episode_for_one_seed,
    expert_failures,
)


def test_the_expert_puts_the_ball_in_on_at_least_90_percent_of_50_seeds():
    assert len(expert_failures("ball_collect")) <= 5


def ball_at(local_xyz, *, basket_yaw_rad: float) -> bool:
    """Whether the task calls the ball a success at `local_xyz` in the basket's frame."""
    env = make_env("ball_collect", seed=0)
    task = env.task
    basket = env.model.body("basket").mocapid[0]
    env.data.mocap_pos[basket] = (0.5, 0.05, 0.75)
    env.data.mocap_quat[basket] = yaw_quat(basket_yaw_rad)
    c, s = np.cos(basket_yaw_rad), np.sin(basket_yaw_rad)
    x, y, z = local_xyz
    ball = env.model.joint("ball_joint").qposadr[0]
    env.data.qpos[ball : ball + 3] = env.data.mocap_pos[basket] + (c * x - s * y, s * x + c * y, z)
    mujoco.mj_forward(env.model, env.data)
    return task.is_success(env.data)


@pytest.mark.parametrize("yaw", [0.0, 0.4])
def test_success_is_the_ball_inside_the_walls_below_the_rim(yaw):
    env = make_env("ball_collect", seed=0)
    task = env.task
    assert not task.is_success(env.data)  # it starts on the table, beside the basket
    resting = task.ball.radius_m + 0.008  # on the basket's floor
    limit = task.basket_inner_half_m - task.ball.radius_m
    assert ball_at((0.0, 0.0, resting), basket_yaw_rad=yaw)
    assert ball_at((limit, -limit, resting), basket_yaw_rad=yaw)  # in a corner, touching
    assert not ball_at((limit + 0.004, 0.0, resting), basket_yaw_rad=yaw)  # over the wall
    assert not ball_at((0.0, -limit - 0.004, resting), basket_yaw_rad=yaw)
    rim = task.basket_wall_height_m
    assert ball_at((0.0, 0.0, rim - 0.001), basket_yaw_rad=yaw)
    assert not ball_at((0.0, 0.0, rim + 0.001), basket_yaw_rad=yaw)  # still in the hand


def test_a_seed_gives_one_scene_and_one_expert_episode():
    assert_same_episode_for_one_seed("ball_collect", seed=7)


def test_the_cameras_and_the_point_cloud_see_the_ball():
    assert_cameras_see_the_object("ball_collect")
