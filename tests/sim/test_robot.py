"""The robot model built in code: structure, names and the reference hand geometry."""

import mujoco
import numpy as np
import pytest

from dexdash.contract import ACTION_DIM, HAND_DOF, SIDES
from dexdash.sim import robot, workcell
from dexdash.sim.tasks import make_task

# Fingertip sites of the reference LEAP model (right hand, palm_lower frame, all joints at 0),
# from forward kinematics of shared/reference/leap_hand/right_hand.xml.
REFERENCE_RIGHT_TIPS_IN_PALM = {
    "if_tip": (0.1221, 0.0077, -0.0195),
    "mf_tip": (0.1221, -0.0378, -0.0195),
    "rf_tip": (0.1221, -0.0832, -0.0195),
    "th_tip": (-0.0824, 0.1217, -0.0219),
}
# Reference joint ranges in hardware order (joint "k" of right_hand.xml).
REFERENCE_RIGHT_RANGES = {
    0: (-1.047, 1.047),
    1: (-0.314, 2.23),
    2: (-0.506, 1.885),
    3: (-0.366, 2.042),
    12: (-0.349, 2.094),
    13: (-0.47, 2.443),
    14: (-1.2, 1.9),
    15: (-1.34, 1.88),
}
REFERENCE_LEFT_THUMB_RANGES = {12: (-2.094, 0.349), 13: (-2.443, 0.47)}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    _, m = workcell.build_model(make_task("lift_box"))
    return m


def test_joint_and_actuator_counts(model):
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert len(hinges) == 2 * 7 + 2 * HAND_DOF
    assert len(free) == 1  # the box
    assert model.nu == ACTION_DIM
    for side in SIDES:
        for name in robot.arm_joint_names(side) + robot.hand_joint_names(side):
            assert model.actuator(name).trnid[0] == model.joint(name).id


def test_named_sites_exist(model):
    for side in SIDES:
        for site in ("palm", "if_tip", "mf_tip", "rf_tip", "th_tip"):
            model.site(f"{side}_{site}")  # raises KeyError when missing


def test_panda_limits_gains_and_masses(model):
    for side in SIDES:
        names = robot.arm_joint_names(side)
        ranges = np.array([model.joint(n).range for n in names])
        np.testing.assert_allclose(ranges[3], (-3.0718, -0.0698))
        np.testing.assert_allclose(ranges[5], (-0.0175, 3.7525))
        act = model.actuator(names[0])
        np.testing.assert_allclose(act.gainprm[0], 4500)
        np.testing.assert_allclose(act.biasprm[:3], (0, -4500, -450))
        np.testing.assert_allclose(model.actuator(names[6]).forcerange, (-12, 12))
        arm_mass = sum(model.body(f"{side}_link{i}").mass[0] for i in range(8))
        assert arm_mass == pytest.approx(16.691901, abs=1e-6)  # the Menagerie link masses


def test_hand_joint_ranges_follow_the_reference(model):
    for k, rng in REFERENCE_RIGHT_RANGES.items():
        np.testing.assert_allclose(model.joint(f"right_leap_{k}").range, rng)
    for k, rng in REFERENCE_LEFT_THUMB_RANGES.items():
        np.testing.assert_allclose(model.joint(f"left_leap_{k}").range, rng)
    # Index, middle and ring share their ranges: joints k, k+4, k+8.
    for k in range(4):
        for finger in (1, 2):
            np.testing.assert_allclose(
                model.joint(f"right_leap_{k + 4 * finger}").range,
                model.joint(f"right_leap_{k}").range,
            )


def test_fingertips_sit_where_the_reference_puts_them(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    palm = model.body("right_palm_body").id
    world_R_palm = data.xmat[palm].reshape(3, 3)
    for name, expected in REFERENCE_RIGHT_TIPS_IN_PALM.items():
        tip_world = data.site(f"right_{name}").xpos
        tip_in_palm = world_R_palm.T @ (tip_world - data.xpos[palm])
        np.testing.assert_allclose(tip_in_palm, expected, atol=2e-4)


def test_fingers_collide_with_objects_but_not_each_other(model):
    finger = model.geom(model.body("right_if_tip").geomadr[0])
    box = model.geom("box_geom")
    palm = model.geom(model.body("right_palm_body").geomadr[0])

    def collides(a, b) -> bool:
        return bool((a.contype & b.conaffinity) or (b.contype & a.conaffinity))

    assert collides(finger, box)
    assert not collides(finger, palm)


def test_left_and_right_have_distinct_colours(model):
    right = model.geom(model.body("right_palm_body").geomadr[0]).rgba
    left = model.geom(model.body("left_palm_body").geomadr[0]).rgba
    assert not np.allclose(right, left)


def test_home_pose_palms_face_each_other(model):
    data = mujoco.MjData(model)
    for side in SIDES:
        for name, q in zip(robot.arm_joint_names(side), robot.PANDA_HOME_QPOS, strict=True):
            data.qpos[model.joint(name).qposadr[0]] = q
    mujoco.mj_forward(model, data)
    right_normal = data.site("right_palm").xmat.reshape(3, 3)[:, 2]
    left_normal = data.site("left_palm").xmat.reshape(3, 3)[:, 2]
    np.testing.assert_allclose(right_normal, (0, 1, 0), atol=1e-3)
    np.testing.assert_allclose(left_normal, (0, -1, 0), atol=1e-3)
