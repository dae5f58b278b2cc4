"""The env's perturbation factors (`dexdash.sim.perturb`): each changes what it says, and
nothing else, drawn from the episode's seed."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from dexdash.contract import OBS_OBJECT_POS
from dexdash.env import check_env_args, make_env_from_args
from dexdash.errors import SpecError
from dexdash.sim import BimanualEnv
from dexdash.sim.perturb import DISTRACTOR_CLEARANCE_M, DISTRACTOR_PREFIX, ScaledDraws
from dexdash.sim.tasks.lift_box import LiftBox
from dexdash.sim.workcell import TABLE_TOP_Z_M

SEED = 7


def reset(env: BimanualEnv, seed: int = SEED) -> dict[str, np.ndarray]:
    env.seed(seed)
    return env.reset()


@pytest.fixture(scope="module")
def control():
    env = BimanualEnv("lift_box", camera_names=("agentview",), camera_height=48, camera_width=48)
    yield env
    env.close()


def perturbed(**perturb) -> BimanualEnv:
    return BimanualEnv(
        "lift_box", camera_names=("agentview",), camera_height=48, camera_width=48,
        perturb=perturb,
    )  # fmt: skip


def test_an_unperturbed_env_does_not_name_the_factors(control):
    assert "perturb" not in control.serialize()["env_kwargs"]


def test_mass_scales_the_task_object_and_nothing_else(control):
    env = perturbed(object_mass_scale=2.5)
    obs, want = reset(env), reset(control)
    box = env.model.body("box").id
    assert env.model.body_mass[box] == pytest.approx(2.5 * control.model.body_mass[box])
    np.testing.assert_allclose(env.model.body_inertia[box], 2.5 * control.model.body_inertia[box])
    others = np.arange(env.model.nbody) != box
    np.testing.assert_array_equal(env.model.body_mass[others], control.model.body_mass[others])
    np.testing.assert_array_equal(env.model.geom_friction, control.model.geom_friction)
    for key in want:  # the same scene, seen the same
        np.testing.assert_array_equal(obs[key], want[key], err_msg=key)
    env.close()


def test_friction_scales_every_geom_and_changes_how_the_box_slides(control):
    env = perturbed(friction_scale=0.2)
    reset(env), reset(control)
    np.testing.assert_allclose(env.model.geom_friction, 0.2 * control.model.geom_friction)
    np.testing.assert_array_equal(env.model.body_mass, control.model.body_mass)

    def slide(e: BimanualEnv) -> float:
        # The box pushed sideways on a tilted gravity: how far it slides in 0.5 s.
        e.model.opt.gravity[:] = (0.0, 4.0, -9.81)
        start = e.data.body("box").xpos.copy()
        for _ in range(10):
            e.step(e.hold_action())
        e.model.opt.gravity[:] = (0.0, 0.0, -9.81)
        return float(np.linalg.norm(e.data.body("box").xpos[:2] - start[:2]))

    assert slide(env) > 5 * slide(control) + 0.005
    env.close()


def test_light_scale_dims_the_camera_image_and_leaves_the_state(control):
    env = perturbed(light_scale=0.3)
    dim, bright = reset(env), reset(control)
    np.testing.assert_array_equal(dim[OBS_OBJECT_POS], bright[OBS_OBJECT_POS])
    assert dim["agentview_image"].mean() < 0.6 * bright["agentview_image"].mean()
    np.testing.assert_allclose(env.model.light_diffuse, 0.3 * control.model.light_diffuse)
    np.testing.assert_array_equal(env.model.cam_pos, control.model.cam_pos)
    env.close()


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def test_light_shift_turns_each_light_by_its_angle(control):
    env = perturbed(light_shift=30.0)
    reset(env), reset(control)
    for i in range(env.model.nlight):
        assert angle_deg(env.model.light_dir[i], control.model.light_dir[i]) == pytest.approx(30.0)
    np.testing.assert_array_equal(env.model.light_diffuse, control.model.light_diffuse)
    env.close()


def test_the_policy_camera_moves_and_turns_by_its_values_the_others_stay(control):
    env = perturbed(camera_shift_m=0.05, camera_rotate_deg=8.0)
    moved, still = reset(env), reset(control)
    cam, top = env.model.camera("agentview").id, env.model.camera("top").id
    shift = np.linalg.norm(env.model.cam_pos[cam] - control.model.cam_pos[cam])
    assert shift == pytest.approx(0.05)
    dot = abs(float(np.dot(env.model.cam_quat[cam], control.model.cam_quat[cam])))
    assert np.degrees(2 * np.arccos(min(1.0, dot))) == pytest.approx(8.0, abs=1e-6)
    np.testing.assert_array_equal(env.model.cam_pos[top], control.model.cam_pos[top])
    assert np.abs(moved["agentview_image"].astype(int) - still["agentview_image"]).mean() > 5
    np.testing.assert_array_equal(moved[OBS_OBJECT_POS], still[OBS_OBJECT_POS])
    env.close()


def test_table_colour_blends_towards_a_drawn_colour(control):
    env = perturbed(table_color=1.0)
    reset(env), reset(control)
    table = env.model.geom("table").id
    assert not np.allclose(env.model.geom_rgba[table], control.model.geom_rgba[table])
    others = np.arange(env.model.ngeom) != table
    np.testing.assert_array_equal(env.model.geom_rgba[others], control.model.geom_rgba[others])
    env.close()


def test_distractors_stand_on_the_table_clear_of_the_task_object(control):
    env = perturbed(distractors=3)
    obs, want = reset(env), reset(control)
    np.testing.assert_array_equal(obs[OBS_OBJECT_POS], want[OBS_OBJECT_POS])
    box = obs[OBS_OBJECT_POS][:2]
    seen = []
    for i in range(3):
        pos = env.data.body(f"{DISTRACTOR_PREFIX}{i}").xpos
        assert pos[2] == pytest.approx(TABLE_TOP_Z_M + 0.02)
        assert np.linalg.norm(pos[:2] - box) >= DISTRACTOR_CLEARANCE_M
        seen.append(pos[:2].copy())
    assert np.linalg.norm(seen[0] - seen[1]) >= DISTRACTOR_CLEARANCE_M
    for _ in range(5):  # they rest there
        env.step(env.hold_action())
    assert env.data.body(f"{DISTRACTOR_PREFIX}0").xpos[2] == pytest.approx(
        TABLE_TOP_Z_M + 0.02, abs=2e-3
    )
    env.close()


def test_pose_scale_widens_the_same_draws_about_the_range_centre(control):
    region = LiftBox.region
    centre = np.array([np.mean(region.x_range_m), np.mean(region.y_range_m)])
    wide, narrow = perturbed(object_pose_scale=2.0), perturbed(object_pose_scale=0.0)
    for seed in (1, 2, 3):
        want = reset(control, seed)[OBS_OBJECT_POS][:2]
        got = reset(wide, seed)[OBS_OBJECT_POS][:2]
        np.testing.assert_allclose(got - centre, 2.0 * (want - centre), atol=1e-12)
        np.testing.assert_allclose(reset(narrow, seed)[OBS_OBJECT_POS][:2], centre, atol=1e-12)
    wide.close(), narrow.close()


def test_scaled_draws_keep_the_generator_stream():
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    draws = ScaledDraws(a, 1.5)
    assert draws.uniform(0.0, 2.0) == pytest.approx(1.0 + 1.5 * (b.uniform(0.0, 2.0) - 1.0))
    assert draws.integers(10) == b.integers(10)


def model_values(env: BimanualEnv) -> list[np.ndarray]:
    m = env.model
    return [m.cam_pos.copy(), m.cam_quat.copy(), m.light_dir.copy(), m.geom_rgba.copy(),
            env.get_state()["states"]]  # fmt: skip


def test_the_draws_are_the_episode_seed_s():
    perturb = {"camera_shift_m": 0.1, "light_shift": 20.0, "table_color": 0.5, "distractors": 2}
    a, b = perturbed(**perturb), perturbed(**perturb)
    reset(a, 5), reset(b, 5)
    for x, y in zip(model_values(a), model_values(b), strict=True):
        np.testing.assert_array_equal(x, y)
    reset(b, 6)
    assert not np.array_equal(model_values(a)[0], model_values(b)[0])
    reset(a, 6)  # a reset draws afresh from the model's own values, not the last episode's
    for x, y in zip(model_values(a), model_values(b), strict=True):
        np.testing.assert_array_equal(x, y)
    a.close(), b.close()


def test_env_args_carry_the_factors_and_rebuild_the_env():
    env = perturbed(friction_scale=0.5, distractors=1)
    args = env.serialize()
    assert args["env_kwargs"]["perturb"] == {"friction_scale": 0.5, "distractors": 1}
    again = make_env_from_args(args)
    reset(env), reset(again)
    np.testing.assert_array_equal(env.get_state()["states"], again.get_state()["states"])
    np.testing.assert_array_equal(env.model.geom_friction, again.model.geom_friction)
    env.close(), again.close()


def test_bad_factors_are_refused_with_the_ranges():
    with pytest.raises(SpecError, match=r"friction_scale must be a number in \[0.1, 5\]"):
        check_env_args({"env_name": "lift_box", "env_kwargs": {"perturb": {"friction_scale": 9}}})
    with pytest.raises(SpecError, match=r"(?s)unknown factor 'gravity'.*light_scale"):
        BimanualEnv("lift_box", perturb={"gravity": 2})


def test_a_model_reset_keeps_mujoco_consistent():
    env = perturbed(object_mass_scale=0.5)
    reset(env)
    mujoco.mj_forward(env.model, env.data)
    assert np.isfinite(env.data.qacc).all()
    env.close()
