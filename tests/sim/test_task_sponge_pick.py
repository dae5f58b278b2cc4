"""`sponge_pick`: its expert on 50 evaluation seeds, its success rule on set states, one
episode per seed, its cameras."""

from __future__ import annotations

import mujoco
import pytest

from dexdash.env import make_env
from tests.helpers.tasks import (
    assert_cameras_see_the_object,
    assert_same_episode_for_one_seed,
    expert_failures,
)


def test_the_expert_lifts_the_sponge_on_at_least_90_percent_of_50_seeds():
    assert len(expert_failures("sponge_pick")) <= 5


@pytest.mark.parametrize(("lift_m", "success"), [(0.09, False), (0.099, False), (0.11, True)])
def test_success_is_the_sponge_10_cm_up(lift_m, success):
    env = make_env("sponge_pick", seed=0)
    task = env.task
    sponge = env.model.joint("sponge_joint").qposadr[0]
    assert not task.is_success(env.data)  # it starts on the table
    env.data.qpos[sponge + 2] = task.sponge.rest_z_m + lift_m
    mujoco.mj_forward(env.model, env.data)
    assert task.is_success(env.data) is success


def test_a_seed_gives_one_scene_and_one_expert_episode():
    assert_same_episode_for_one_seed("sponge_pick", seed=7)


def test_the_cameras_and_the_point_cloud_see_the_sponge():
    assert_cameras_see_the_object("sponge_pick")
