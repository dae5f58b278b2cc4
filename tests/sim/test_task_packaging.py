"""`packaging`: the expert packs both object sets, success needs the object in the box and
the lid shut, scenes follow the seed, and `objects` picks the set (or is refused)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.contract import OBS_OBJECT_POS
from dexdash.env import check_env_args, make_env_from_args
from dexdash.errors import SpecError, UnknownNameError
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_task
from dexdash.sim.tasks.packaging import ITEMS, OBS_BOX_POS, OBS_LID_ANGLE, Packaging
from tests.helpers.tasks import (
    assert_cameras_see_the_object,
    assert_same_episode_for_one_seed,
    expert_episode,
)


def test_the_expert_packs_at_least_90_percent_of_50_seeds_of_both_sets():
    # 25 seeds of each set keep the test in CI's time; docs/tasks/packaging.md has 50 each.
    for objects, seeds in (("train", range(25)), ("unseen", range(25, 50))):
        env = BimanualEnv("packaging", objects=objects)
        assert sum(expert_episode(env, seed)[0] for seed in seeds) >= 23, objects
        env.close()


def place(env: BimanualEnv, offset: tuple[float, float, float], lid_rad: float) -> bool:
    """Whether the task judges success with the object at `offset` from the box's floor
    centre and the lid at `lid_rad`."""
    task = env.task
    assert isinstance(task, Packaging)
    box = task._box.pos(env.data)
    task.item_body(env.data).place(env.data, box + np.array(offset), yaw_rad=0.0)
    env.data.qpos[task._lid_adr] = lid_rad
    mujoco.mj_forward(env.model, env.data)
    return task.is_success(env.data)


def test_success_is_the_object_inside_with_the_lid_shut():
    env = BimanualEnv("packaging", seed=3)
    env.reset()
    z = env.task.item(env.data).half_height_m + 0.006
    assert place(env, (0.0, 0.0, z), 0.0)
    assert place(env, (0.05, -0.05, z), 0.09)  # in a corner, the lid all but shut
    assert not place(env, (0.0, 0.0, z), 0.3)  # the lid still open
    assert not place(env, (0.0, 0.0, z), 1.9)
    assert not place(env, (0.0, -0.2, z), 0.0)  # beside the box, lid shut
    assert not place(env, (0.0, 0.0, 0.12), 0.0)  # above the rim
    env.close()


def test_one_seed_is_one_episode_and_the_cameras_see_the_object():
    assert_same_episode_for_one_seed("packaging", 1)
    assert_cameras_see_the_object("packaging")


def test_the_seed_picks_the_scene_and_the_object():
    def scene(seed: int) -> tuple[str, np.ndarray]:
        env = BimanualEnv("packaging", seed=seed)
        obs = env.reset()
        name = env.task.item(env.data).name
        env.close()
        return name, np.concatenate([obs[OBS_OBJECT_POS], obs[OBS_BOX_POS], obs[OBS_LID_ANGLE]])

    first, again = scene(7), scene(7)
    assert first[0] == again[0]
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.array_equal(first[1], scene(8)[1])
    names = set()
    for seed in range(12):
        env = BimanualEnv("packaging", seed=seed)
        env.reset()
        names.add(env.task.item(env.data).name)
        env.close()
    assert names == {item.name for item in ITEMS["train"]}


def test_unseen_objects_are_other_shapes_and_sizes():
    train, unseen = make_task("packaging"), make_task("packaging", objects="unseen")
    assert isinstance(train, Packaging) and isinstance(unseen, Packaging)
    shapes = {(item.geom, item.size) for item in train.items}
    assert not shapes & {(item.geom, item.size) for item in unseen.items}
    env = BimanualEnv("packaging", objects="unseen", seed=0)
    env.reset()
    assert env.task.item(env.data) in ITEMS["unseen"]
    assert env.serialize()["env_kwargs"]["objects"] == "unseen"
    rebuilt = make_env_from_args(env.serialize())
    assert rebuilt.task.objects == "unseen"
    env.close()
    rebuilt.close()


def test_the_objects_option_is_checked_before_an_env_is_built():
    args = {"env_name": "packaging", "type": 10}
    check_env_args({**args, "env_kwargs": {"objects": "unseen"}})
    with pytest.raises(SpecError, match=r"objects: Input should be 'train' or 'unseen'"):
        check_env_args({**args, "env_kwargs": {"objects": "kitchen"}})
    with pytest.raises(SpecError, match=r"task 'lift_box' has one set.*sets: packaging"):
        check_env_args({**args, "env_name": "lift_box", "env_kwargs": {"objects": "unseen"}})
    with pytest.raises(ValueError, match=r"task 'pick_place' has one set of objects"):
        BimanualEnv("pick_place", objects="unseen")
    with pytest.raises(UnknownNameError, match=r"object set of task 'packaging' 'x'"):
        make_task("packaging", objects="x")
    BimanualEnv("lift_box", objects="train").close()
