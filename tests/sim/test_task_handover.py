"""`handover`: its expert on 50 evaluation seeds, its success rule on states of an episode
(held by both hands, by the left only, lifted out of the hand, on the table, too low), one
episode per seed, its cameras."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.env import make_env
from dexdash.sim.tasks.handover import Handover
from dexdash.sim.workcell import TABLE_TOP_Z_M
from tests.helpers.tasks import (
    assert_cameras_see_the_object,
    assert_same_episode_for_one_seed,
    expert_episode,
    expert_failures,
)


def test_the_expert_hands_the_can_over_on_at_least_90_percent_of_50_seeds():
    assert len(expert_failures("handover")) <= 5


@pytest.fixture(scope="module")
def episode():
    """An env and the states of one successful expert episode."""
    env = make_env("handover", seed=0)
    done, states = expert_episode(env, seed=3)
    assert done
    return env, states


def at(env, state):
    env.reset_to({"states": state})
    return env.task, env.data


def touches(task: Handover, data, geoms) -> bool:
    return bool(task.can_contacts(data) & geoms)


def test_on_the_table_is_no_success(episode):
    env, states = episode
    task, data = at(env, states[10])  # settled on the table, the hand still above it
    assert touches(task, data, task.world_geoms) and not task.is_success(data)


def test_held_by_both_hands_is_no_success_held_by_the_left_alone_is(episode):
    env, states = episode
    # The last step before the right hand opens: both hands grip the can.
    task, data = at(env, states[30 + 20 + 15 + 25 + 40 + 20 + 15])
    assert touches(task, data, task.left_hand_geoms)
    assert touches(task, data, task.right_geoms)
    assert data.qpos[env.model.joint("can_joint").qposadr[0] + 2] > TABLE_TOP_Z_M + 0.15
    assert not task.is_success(data)
    task, data = at(env, states[-1])
    assert touches(task, data, task.left_hand_geoms)
    assert not touches(task, data, task.right_geoms | task.world_geoms)
    assert task.is_success(data)


def test_out_of_the_hand_or_held_too_low_is_no_success(episode):
    env, states = episode
    task, data = at(env, states[-1])
    can = env.model.joint("can_joint").qposadr[0]
    height = data.qpos[can + 2] - TABLE_TOP_Z_M
    low = Handover(held_height_m=height + 0.01)
    low.bind(env.model)
    assert not low.is_success(data)
    data.qpos[can + 2] += 0.3  # lifted out of the left hand: touching nothing
    mujoco.mj_forward(env.model, data)
    assert task.can_contacts(data) == frozenset() and not task.is_success(data)


def test_a_seed_gives_one_scene_and_one_expert_episode():
    assert_same_episode_for_one_seed("handover", seed=7)


def test_the_cameras_and_the_point_cloud_see_the_can():
    assert_cameras_see_the_object("handover")


def test_can_contacts_are_those_of_the_contact_list(episode):
    env, states = episode
    for state in states[::10]:
        task, data = at(env, state)
        got = task.can_contacts(data)  # runs the collision pass on the restored state
        pairs = np.column_stack([data.contact.geom1, data.contact.geom2])[: data.ncon]
        touching = pairs[(pairs == task._can_geom).any(axis=1)]
        assert got == frozenset(touching[touching != task._can_geom].tolist())
