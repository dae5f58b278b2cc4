"""`wipe_plate`: the expert wipes the held plate, coverage counts the cells under the sponge
while it touches the plate, success needs the coverage and the plate held, and scenes
follow the seed."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.contract import OBS_OBJECT_POS
from dexdash.sim.bimanual_env import BimanualEnv
from dexdash.sim.tasks import make_expert
from dexdash.sim.tasks.wipe_plate import OBS_SPONGE_POS, OBS_WIPE_COVERAGE, WipePlate
from dexdash.sim.workcell import TABLE_TOP_Z_M
from tests.helpers.tasks import (
    assert_cameras_see_the_object,
    assert_same_episode_for_one_seed,
    expert_episode,
)

# The expert has lifted the plate clear of its rack by this step, and not wiped yet.
HELD_STEP = 124


def test_the_expert_wipes_at_least_90_percent_of_50_seeds():
    env = BimanualEnv("wipe_plate")
    assert sum(expert_episode(env, seed)[0] for seed in range(50)) >= 45
    env.close()


def test_one_seed_is_one_episode_and_the_cameras_see_the_plate():
    assert_same_episode_for_one_seed("wipe_plate", 1)
    assert_cameras_see_the_object("wipe_plate")


@pytest.fixture(scope="module")
def held() -> BimanualEnv:
    """An env whose expert holds the plate up, the sponge in the right hand, unwiped."""
    env = BimanualEnv("wipe_plate", seed=1)
    expert = make_expert(env)
    obs = env.reset()
    expert.start_episode()
    for _ in range(HELD_STEP):
        obs, _, _, _ = env.step(expert(obs))
    yield env
    env.close()


def wiped(env: BimanualEnv, n: int) -> None:
    env.data.userdata[:] = 0.0
    env.data.userdata[:n] = 1.0


def test_success_needs_the_coverage_goal_with_the_plate_held(held):
    task = held.task
    assert isinstance(task, WipePlate)
    data = held.data
    assert task.is_held(data) and task.coverage(data) == 0.0
    n_goal = int(np.ceil(task.coverage_goal * len(task.cells)))
    wiped(held, n_goal - 1)
    assert task.coverage(data) < task.coverage_goal and not task.is_success(data)
    wiped(held, n_goal)
    assert task.is_success(data)
    assert held.get_observation()[OBS_WIPE_COVERAGE][0] == pytest.approx(n_goal / len(task.cells))

    saved = held.get_state()
    wiped(held, 0)
    held.reset_to(saved)  # the wiped cells are part of the state
    assert task.is_success(data)

    # The plate set down on the table, all of it wiped: not held, no success.
    wiped(held, len(task.cells))
    plate = task._plate
    plate.place(data, (0.7, 0.3, TABLE_TOP_Z_M + task.plate_half_thickness_m), yaw_rad=0.0)
    mujoco.mj_forward(held.model, data)
    assert not task.is_held(data) and not task.is_success(data)
    held.reset_to(saved)


def test_a_cell_is_wiped_where_the_sponge_touches_the_plate():
    env = BimanualEnv("wipe_plate", seed=2)
    env.reset()
    task = env.task
    assert isinstance(task, WipePlate)
    plate = task._plate.pos(env.data).copy()
    face_z = plate[2] + task.plate_half_thickness_m
    above = plate + np.array([0.03, 0.0, task.plate_half_thickness_m + 0.05 + 0.01])
    task._sponge.place(env.data, above, yaw_rad=0.0)  # 1 cm above the face
    mujoco.mj_forward(env.model, env.data)
    task.after_step(env.data)
    assert task.coverage(env.data) == 0.0

    touching = above.copy()
    touching[2] = face_z + task.sponge_half_m[2] - 0.001
    task._sponge.place(env.data, touching, yaw_rad=0.0)
    mujoco.mj_forward(env.model, env.data)
    task.after_step(env.data)
    rot = env.data.xmat[task._plate_body].reshape(3, 3)
    centre = (rot.T @ (touching - plate))[:2]
    expected = np.linalg.norm(task.cells - centre, axis=1) <= task.footprint_m
    np.testing.assert_array_equal(env.data.userdata, expected.astype(float))
    assert 0 < task.coverage(env.data) < 0.2
    env.close()


def test_the_seed_picks_the_scene():
    def scene(seed: int) -> np.ndarray:
        env = BimanualEnv("wipe_plate", seed=seed)
        obs = env.reset()
        env.close()
        return np.concatenate([obs[OBS_OBJECT_POS], obs[OBS_SPONGE_POS], obs[OBS_WIPE_COVERAGE]])

    np.testing.assert_array_equal(scene(4), scene(4))
    assert not np.array_equal(scene(4), scene(5))
    assert scene(4)[-1] == 0.0


def test_touching_reads_the_contacts_as_a_loop_over_them_does():
    """`_touching` against the plain loop over `data.contact`, over an expert episode that
    holds the plate up and wipes it."""

    def loop(task: WipePlate, data: mujoco.MjData, geoms: np.ndarray) -> bool:
        for c in data.contact[: data.ncon]:
            pair = (int(c.geom1), int(c.geom2))
            if task._plate_geom in pair and (pair[0] in geoms or pair[1] in geoms):
                return True
        return False

    env = BimanualEnv("wipe_plate", seed=1)
    task = env.task
    assert isinstance(task, WipePlate)
    expert = make_expert(env)
    obs = env.reset()
    expert.start_episode()
    seen = set()
    for step in range(HELD_STEP + 40):
        obs, _, _, _ = env.step(expert(obs))
        for name, geoms in (("held", task._left_geoms), ("wiped", task._sponge_geoms)):
            touching = task._touching(env.data, geoms)
            assert touching == loop(task, env.data, geoms), f"{name} at step {step}"
            if touching:
                seen.add(name)
    assert seen == {"held", "wiped"}
    env.close()
