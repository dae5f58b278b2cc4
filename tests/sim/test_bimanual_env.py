"""BimanualEnv: tracking, conventions, determinism, replay, bad input, observations."""

import mujoco
import numpy as np
import pytest

from dexdash.contract import (
    ACTION_DIM,
    LEFT_HAND_SLICE,
    LEFT_POS_SLICE,
    LEFT_QUAT_SLICE,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    RIGHT_HAND_SLICE,
    RIGHT_POS_SLICE,
    RIGHT_QUAT_SLICE,
)
from dexdash.env import make_env, make_env_from_args
from dexdash.errors import ActionError, SimulationError, UnknownNameError
from dexdash.sim.rotations import mat_to_quat
from dexdash.sim.tasks import make_expert, task_names
from dexdash.sim.workcell import TABLE_TOP_Z_M


@pytest.fixture
def env():
    e = make_env("lift_box", seed=0)
    yield e
    e.close()


def quat_angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    return float(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2)))))))


def test_tasks_are_listed():
    assert set(task_names()) >= {"lift_box", "pick_place"}


@pytest.mark.parametrize(
    ("pos_delta", "rot_axis", "rot_deg"),
    [((0.10, 0.05, -0.15), (0, 0, 1), 30.0), ((-0.05, -0.08, -0.2), (1, 0, 0), 20.0)],
)
def test_palm_reaches_a_commanded_pose(env, pos_delta, rot_axis, rot_deg):
    action = env.hold_action()
    for pos_sl, quat_sl in ((RIGHT_POS_SLICE, RIGHT_QUAT_SLICE), (LEFT_POS_SLICE, LEFT_QUAT_SLICE)):
        action[pos_sl] += pos_delta
        rot = np.zeros(4)
        mujoco.mju_axisAngle2Quat(rot, np.array(rot_axis, float), np.radians(rot_deg))
        target_q = np.zeros(4)
        mujoco.mju_mulQuat(target_q, rot, action[quat_sl])
        action[quat_sl] = target_q
    for _ in range(20):  # one second at 20 Hz
        obs, _, _, _ = env.step(action)
    for k, (pos_sl, quat_sl) in enumerate(
        ((RIGHT_POS_SLICE, RIGHT_QUAT_SLICE), (LEFT_POS_SLICE, LEFT_QUAT_SLICE))
    ):
        pos_err = np.linalg.norm(obs[OBS_EEF_POS][3 * k : 3 * k + 3] - action[pos_sl])
        rot_err = quat_angle_deg(obs[OBS_EEF_QUAT][4 * k : 4 * k + 4], action[quat_sl])
        assert pos_err < 0.01, f"palm {k} is {pos_err * 100:.1f} cm off"
        assert rot_err < 5.0, f"palm {k} is {rot_err:.1f} degrees off"


def test_unreachable_pose_is_approached_without_nan(env):
    action = env.hold_action()
    start = action[RIGHT_POS_SLICE].copy()
    far = np.array([0.95, -0.8, TABLE_TOP_Z_M + 0.8])  # at the workspace corner, out of reach
    action[RIGHT_POS_SLICE] = far
    for _ in range(40):
        obs, _, _, info = env.step(action)
        assert np.isfinite(env.data.qpos).all()
    reached = obs[OBS_EEF_POS][:3]
    assert np.linalg.norm(reached - far) < np.linalg.norm(start - far) - 0.2
    assert info["clipped_workspace"] == 0


def test_hand_joints_reach_targets_in_both_conventions():
    rng = np.random.default_rng(3)
    for convention, scale in (("dexcap", 0.5), ("radians", 1.0)):
        env = make_env("lift_box", seed=1, hand_convention=convention)
        action = env.hold_action()
        lo = env.model.actuator_ctrlrange[env._hand_act["right"], 0]
        hi = env.model.actuator_ctrlrange[env._hand_act["right"], 1]
        target_sim = rng.uniform(lo + 0.1, np.minimum(hi - 0.1, lo + 1.2))
        action[RIGHT_HAND_SLICE] = target_sim * scale
        action[LEFT_HAND_SLICE] = target_sim * scale
        for _ in range(15):
            obs, _, _, _ = env.step(action)
        q_right = env.data.qpos[env._hand_qpos_adr["right"]]
        np.testing.assert_allclose(q_right, target_sim, atol=0.05)
        # The observation reports the joints in the env's convention.
        np.testing.assert_allclose(obs[OBS_EEF_HAND][:16], q_right * scale)
        np.testing.assert_allclose(obs[OBS_EEF_HAND][16:], action[LEFT_HAND_SLICE], atol=0.05)
        env.close()


def test_hand_order_is_hardware_order(env):
    """Hardware index 1 is the index finger's MCP-forward joint, 0 its side joint."""
    action = env.hold_action()
    action[RIGHT_HAND_SLICE.start + 1] = 0.5  # dexcap: 1.0 rad MCP flexion
    for _ in range(10):
        env.step(action)
    assert env.data.joint("right_leap_1").qpos[0] == pytest.approx(1.0, abs=0.05)
    assert env.data.joint("right_leap_0").qpos[0] == pytest.approx(0.0, abs=0.05)


def expert_rollout(env, n_steps: int):
    expert = make_expert(env)
    expert.start_episode()
    obs = env.get_observation()
    observations, actions, states = [], [], []
    for _ in range(n_steps):
        action = expert(obs)
        states.append(env.get_state()["states"])
        obs, _, _, _ = env.step(action)
        actions.append(action)
        observations.append(obs)
    return observations, actions, states


@pytest.mark.parametrize("task", ["lift_box", "pick_place"])
def test_same_seed_and_actions_give_bit_identical_observations(task):
    runs = []
    for _ in range(2):
        env = make_env(task, seed=7)
        runs.append(expert_rollout(env, 60)[0])
    for a, b in zip(*runs, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_different_seeds_sample_different_scenes():
    a = make_env("pick_place", seed=1).reset()
    b = make_env("pick_place", seed=2).reset()
    assert not np.allclose(a["object_pos"], b["object_pos"])


def test_seed_method_reseeds_the_sampler():
    env = make_env("lift_box", seed=5)
    first = env.reset()["object_pos"]
    env.seed(5)
    np.testing.assert_array_equal(env.reset()["object_pos"], first)


def test_reset_to_then_recorded_actions_reproduce_recorded_states():
    env = make_env("pick_place", seed=11)
    _, actions, states = expert_rollout(env, 80)
    final = env.get_state()["states"]
    replay = make_env("pick_place", seed=999)  # another initial scene, overwritten by reset_to
    replay.reset_to({"states": states[0], "model": env.get_state()["model"]})
    for t, action in enumerate(actions):
        np.testing.assert_array_equal(replay.get_state()["states"], states[t])
        replay.step(action)
    np.testing.assert_array_equal(replay.get_state()["states"], final)


def test_reset_to_rejects_a_state_of_the_wrong_size(env):
    with pytest.raises(ValueError, match="state has 3 values"):
        env.reset_to({"states": np.zeros(3)})


def test_serialize_rebuilds_an_identical_env():
    env = make_env("pick_place", seed=4, hand_convention="radians", camera_names=["top"])
    args = env.serialize()
    assert args["env_name"] == "pick_place"
    assert args["env_kwargs"]["hand_convention"] == "radians"
    twin = make_env_from_args(args, seed=4)
    env.seed(4)
    a, b = env.reset(), twin.reset()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_make_env_from_args_rejects_foreign_env_types():
    with pytest.raises(ValueError, match="not a dexdash env"):
        make_env_from_args({"env_name": "Lift", "type": 1, "env_kwargs": {}})


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (np.zeros(45), r"shape \(46,\)"),
        (np.zeros((2, 46)), r"shape \(46,\)"),
        ("not an action", "numeric array"),
    ],
)
def test_wrong_shape_is_a_value_error_naming_the_shape(env, bad, message):
    with pytest.raises(ValueError, match=message):
        env.step(bad)


@pytest.mark.parametrize(
    ("index", "value", "slice_name"),
    [(1, np.nan, "right_pos [0:3]"), (12, np.inf, "left_quat [10:14]"), (40, -np.inf, "left_hand")],
)
def test_non_finite_action_names_the_offending_slice(env, index, value, slice_name):
    action = env.hold_action()
    action[index] = value
    with pytest.raises(ActionError, match=slice_name.replace("[", r"\[").replace("]", r"\]")):
        env.step(action)


def test_zero_quaternion_is_refused(env):
    action = env.hold_action()
    action[LEFT_QUAT_SLICE] = 0.0
    with pytest.raises(ActionError, match="left_quat"):
        env.step(action)


def test_bad_action_leaves_the_state_untouched(env):
    before = env.get_state()["states"]
    with pytest.raises(ActionError):
        env.step(np.full(ACTION_DIM, np.nan))
    np.testing.assert_array_equal(env.get_state()["states"], before)


def test_huge_finite_action_is_clipped_not_refused(env):
    action = env.hold_action()
    action[0] = 1e200  # its square overflows: finite all the same
    _, _, _, info = env.step(action)
    assert info["clipped_workspace"] >= 1


def test_diverged_physics_is_a_simulation_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to MUJOCO_LOG.TXT here
    env = make_env("lift_box", seed=0)
    env.model.opt.gravity[2] = -1e12  # accelerations past MuJoCo's bound
    with pytest.raises(
        SimulationError, match=r"physics diverged at control step 0 .*accelerations \(qacc\)"
    ):
        env.step(env.hold_action())
    env.close()


@pytest.mark.parametrize("field", ["qpos", "qvel"])
def test_a_step_that_mujoco_resets_is_a_simulation_error(tmp_path, monkeypatch, field):
    """A huge position or velocity makes MuJoCo warn and reset the data to the model's
    defaults in a substep: the step raises instead of going on from the reset state."""
    monkeypatch.chdir(tmp_path)
    env = make_env("lift_box", seed=0)
    for _ in range(3):
        env.step(env.hold_action())
    getattr(env.data, field)[:] = 1e12
    with pytest.raises(
        SimulationError,
        match=rf"physics diverged at control step 3 \(from t = 0\.150 s\): .*\({field}\)",
    ):
        env.step(env.hold_action())
    env.close()


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(UnknownNameError, match=", ".join(task_names())):
        make_env("stack_cubes")


def test_unknown_camera_lists_the_valid_ones(env):
    with pytest.raises(UnknownNameError, match="agentview, top, right_wrist, left_wrist"):
        make_env("lift_box", camera_names=["chest"])
    with pytest.raises(UnknownNameError, match="agentview"):
        env.render(camera_name="chest")


def test_unknown_hand_convention_is_refused():
    with pytest.raises(UnknownNameError, match="dexcap, radians"):
        make_env("lift_box", hand_convention="degrees")


def test_out_of_range_values_are_clipped_and_counted(env):
    action = env.hold_action()
    action[RIGHT_POS_SLICE] = (5.0, 0.0, -3.0)  # x and z outside the workspace
    action[LEFT_HAND_SLICE.start : LEFT_HAND_SLICE.start + 3] = 10.0  # beyond the joint range
    _, _, _, info = env.step(action)
    assert info["clipped_workspace"] == 2
    assert info["clipped_hand"] == 3
    _, _, _, info = env.step(env.hold_action())
    assert info["clipped_workspace"] == 0
    assert info["clipped_hand"] == 0


def test_observation_keys_and_shapes(env):
    obs = env.reset()
    assert obs[OBS_EEF_POS].shape == (6,)
    assert obs[OBS_EEF_QUAT].shape == (8,)
    assert obs[OBS_EEF_HAND].shape == (32,)
    assert obs["object_pos"].shape == (3,)
    assert obs["object_quat"].shape == (4,)
    # Quaternions are unit wxyz with w >= 0; the palm observation matches the palm site.
    for k in range(2):
        q = obs[OBS_EEF_QUAT][4 * k : 4 * k + 4]
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert q[0] >= 0
    np.testing.assert_allclose(obs[OBS_EEF_POS][:3], env.data.site("right_palm").xpos)
    site_q = mat_to_quat(env.data.site("left_palm").xmat.reshape(3, 3))
    np.testing.assert_allclose(obs[OBS_EEF_QUAT][4:], site_q, atol=1e-12)


def test_pick_place_observes_the_bowl():
    obs = make_env("pick_place", seed=0).reset()
    assert obs["bowl_pos"].shape == (3,)
    assert obs["bowl_pos"][2] == pytest.approx(TABLE_TOP_Z_M)


def test_camera_images_are_uint8_and_show_the_scene():
    env = make_env(
        "lift_box",
        seed=0,
        camera_names=["agentview", "right_wrist"],
        camera_height=64,
        camera_width=80,
    )
    obs = env.reset()
    for cam in ("agentview", "right_wrist"):
        image = obs[f"{cam}_image"]
        assert image.shape == (64, 80, 3)
        assert image.dtype == np.uint8
        assert image.std() > 5  # not a blank frame
    # The box is yellow: agentview sees yellow pixels (high R and G, low B).
    img = obs["agentview_image"].astype(int)
    yellow = (img[..., 0] > 150) & (img[..., 1] > 110) & (img[..., 2] < 90)
    assert yellow.sum() > 20
    env.close()


def test_render_sizes():
    env = make_env("pick_place", seed=0)
    frame = env.render(height=96, width=128, camera_name="top")
    assert frame.shape == (96, 128, 3)
    with pytest.raises(ValueError, match="rgb_array"):
        env.render(mode="human")
    env.close()


def _cloud_env(seed: int = 0, **kwargs):
    return make_env(
        "lift_box",
        seed=seed,
        pointcloud=True,
        pointcloud_camera="top",
        camera_height=128,
        camera_width=128,
        pointcloud_points=2048,
        **kwargs,
    )


def test_pointcloud_lies_on_the_scene_in_its_colors():
    env = _cloud_env()
    obs = env.reset()
    cloud = obs["pointcloud"].astype(np.float64)
    assert cloud.shape == (2048, 6)
    assert obs["pointcloud"].dtype == np.float32
    xyz, rgb = cloud[:, :3], cloud[:, 3:]
    assert (xyz[:, 2] >= TABLE_TOP_Z_M - 0.011).all()
    assert ((rgb >= 0) & (rgb <= 1)).all()
    # Back-projection is metric: most points lie on the table top, within millimetres.
    on_table = np.abs(xyz[:, 2] - TABLE_TOP_Z_M) < 0.004
    assert on_table.mean() > 0.5
    # And some on the box top (centre object_pos, half height 0.11 m), inside its footprint.
    box = obs["object_pos"]
    on_top = (np.abs(xyz[:, 2] - (box[2] + 0.11)) < 0.004) & (
        np.linalg.norm(xyz[:, :2] - box[:2], axis=1) < 0.17
    )
    assert on_top.sum() > 30
    # The colors are the surfaces': the box is yellow (0.93, 0.72, 0.2), the table brown
    # (0.62, 0.52, 0.42); lit from above, so compare hues and brightness, not values.
    box_rgb, table_rgb = rgb[on_top].mean(axis=0), rgb[on_table].mean(axis=0)
    assert box_rgb[2] < 0.7 * box_rgb[:2].min()
    assert table_rgb[0] > table_rgb[1] > table_rgb[2] > 0.6 * table_rgb[0]
    assert box_rgb.sum() > table_rgb.sum()
    env.close()


def test_pointcloud_subsample_is_seeded_and_leaves_the_scene_alone():
    def first_cloud(seed, **kwargs):
        env = _cloud_env(**kwargs)
        env.seed(seed)
        obs = env.reset()
        env.close()
        return obs

    a, b, c = first_cloud(3), first_cloud(3), first_cloud(4)
    np.testing.assert_array_equal(a["pointcloud"], b["pointcloud"])
    assert not np.array_equal(a["pointcloud"], c["pointcloud"])
    # The subsampler draws from a generator of its own: the scene is the seed's either way.
    env = make_env("lift_box", seed=0)
    env.seed(3)
    np.testing.assert_array_equal(env.reset()["object_pos"], a["object_pos"])
    env.close()


@pytest.mark.parametrize("task", ["lift_box", "pick_place"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_expert_succeeds(task, seed):
    env = make_env(task, seed=seed)
    expert = make_expert(env)
    obs = env.reset()
    expert.start_episode()
    for _ in range(env.task.default_horizon):
        obs, reward, done, _ = env.step(expert(obs))
        if done:
            break
    assert done and reward == 1.0
    assert env.is_success() == {"task": True}


def test_real_stand_in_never_reports_success():
    env = make_env("lift_box", seed=0, real=True)
    assert env.real
    expert = make_expert(env)
    obs = env.reset()
    start_z = obs["object_pos"][2]
    expert.start_episode()
    for _ in range(env.task.default_horizon):
        obs, reward, done, _ = env.step(expert(obs))
        assert reward == 0.0 and not done
    assert obs["object_pos"][2] > start_z + 0.1  # the box was lifted all the same
    assert env.is_success() == {"task": False}


def test_envs_of_the_same_arguments_copy_one_compiled_model():
    """Every env of a task's arguments gets its own copy of one compiled model: the same
    XML and physics bit for bit, and a change to one env's model is not another's."""
    from dexdash.sim.bimanual_env import BimanualEnv

    a, b = BimanualEnv("lift_box", seed=3), BimanualEnv("lift_box", seed=3)
    assert a.model is not b.model and a.model_xml == b.model_xml
    a.model.geom_size[0, 0] += 1.0
    assert a.model.geom_size[0, 0] != b.model.geom_size[0, 0]
    a.model.geom_size[0, 0] -= 1.0
    for env in (a, b):
        env.reset()
        env.step(env.hold_action())
    assert np.array_equal(a.get_state()["states"], b.get_state()["states"])
