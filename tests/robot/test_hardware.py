"""The conversions the deoxys_leap driver makes, against worked examples and the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dexdash.contract import PANDA_HOME_QPOS
from dexdash.robot.drivers import DRIVERS, make_driver
from dexdash.robot.drivers.deoxys_leap import DeoxysLeapConfig
from dexdash.robot.errors import DriverUnavailable
from dexdash.robot.hardware import (
    BimanualKinematics,
    leap_reading_to_sim,
    leap_targets,
    matrix_pose,
    osc_delta_action,
    pose_matrix,
    rotation_vector,
)
from dexdash.sim import BimanualEnv, hand

PI = math.pi


# -- the DexCap hand convention (../shared/reference/DEXCAP.md) ------------------------------


@pytest.mark.parametrize(
    ("a", "q_hw"),
    [(0.0, PI), (-0.5, PI - 1.0), (0.25, PI + 0.5), (1.0, PI + 2.0)],
)
def test_dexcap_values_map_to_leap_positions(a, q_hw):
    values = np.full(16, a)
    np.testing.assert_allclose(hand.dexcap_to_hardware(values), q_hw)
    # The driver's path: the agent turns `a` into the sim angle, the driver into q_hw.
    np.testing.assert_allclose(leap_targets(hand.to_sim(values, "dexcap")), q_hw)
    np.testing.assert_allclose(hand.hardware_to_dexcap(np.full(16, q_hw)), a)


def test_leap_readings_map_back_to_the_sim_angle_and_dexcap_value():
    q_hw = np.array([PI, PI - 1.0, PI + 0.5, PI + 2.0] * 4)
    q_sim = leap_reading_to_sim(q_hw)
    np.testing.assert_allclose(q_sim, [0.0, -1.0, 0.5, 2.0] * 4)
    np.testing.assert_allclose(hand.from_sim(q_sim, "dexcap"), [0.0, -0.5, 0.25, 1.0] * 4)
    np.testing.assert_allclose(hand.from_sim(q_sim, "radians"), q_sim)


def test_chain_order_swaps_mcp_pairs_into_hardware_order():
    chain = np.arange(16.0)
    hardware = hand.chain_to_hardware_order(chain)
    expected = [1, 0, 2, 3, 5, 4, 6, 7, 9, 8, 10, 11, 12, 13, 14, 15]
    np.testing.assert_array_equal(hardware, expected)
    np.testing.assert_array_equal(hand.chain_to_hardware_order(hardware), chain)
    batch = hand.chain_to_hardware_order(np.stack([chain, chain + 100]))
    np.testing.assert_array_equal(batch[1], np.array(expected) + 100)


# -- frames and Deoxys' OSC deltas ------------------------------------------------------------


def rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def transform(rot, pos):
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, pos
    return out


def test_osc_delta_matches_deoxys_scaling_and_left_composition():
    now = transform(rot_x(math.pi / 2), [0.4, 0.1, 0.3])
    # Deoxys' goal: p + a[:3] * 0.05 and R = Rot(a[3:6] * 1.0) @ R_now.
    goal = transform(rot_z(0.1) @ rot_x(math.pi / 2), [0.41, 0.1, 0.28])
    action = osc_delta_action(now, goal, translation_scale=0.05, rotation_scale=1.0)
    np.testing.assert_allclose(action, [0.2, 0.0, -0.4, 0.0, 0.0, 0.1, -1.0], atol=1e-12)


def test_pose_matrix_and_rotation_vector_round_trip():
    quat = np.array([math.cos(0.3), 0.0, math.sin(0.3), 0.0])
    pos, back = matrix_pose(pose_matrix([1.0, 2.0, 3.0], 2.0 * quat))
    np.testing.assert_allclose(pos, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(back, quat, atol=1e-12)
    np.testing.assert_allclose(rotation_vector(rot_z(-0.7)), [0.0, 0.0, -0.7], atol=1e-12)


@pytest.fixture(scope="module")
def kinematics():
    return BimanualKinematics()


def test_the_kinematics_are_the_simulators(kinematics):
    env = BimanualEnv("lift_box", hand_convention="radians")
    env.reset()
    hold = env.hold_action()
    for side, pos_sl, quat_sl in (
        ("right", slice(0, 3), slice(6, 10)),
        ("left", slice(3, 6), slice(10, 14)),
    ):
        pos, quat = kinematics.palm_pose(side, PANDA_HOME_QPOS)
        np.testing.assert_allclose(pos, hold[pos_sl], atol=1e-9)
        np.testing.assert_allclose(quat, hold[quat_sl], atol=1e-9)
    np.testing.assert_allclose(kinematics.world_T_base("right")[:3, 3], [0.0, -0.32, 0.75])
    np.testing.assert_allclose(kinematics.world_T_base("left")[:3, 3], [0.0, 0.32, 0.75])


@pytest.mark.parametrize("side", ["right", "left"])
def test_palm_and_flange_goals_are_inverse(kinematics, side):
    q = np.array([0.1, -0.2, 0.1, -1.8, 0.1, 1.6, -0.5])
    pos, quat = kinematics.palm_pose(side, q)
    base_T_flange = kinematics.base_T_flange(side, q)
    np.testing.assert_allclose(kinematics.flange_goal(side, pos, quat), base_T_flange, atol=1e-12)
    back_pos, back_quat = kinematics.palm_from_flange(side, base_T_flange)
    np.testing.assert_allclose(back_pos, pos, atol=1e-12)
    np.testing.assert_allclose(back_quat, quat, atol=1e-12)


def test_joint_impedance_ik_steps_reach_a_nearby_palm_pose(kinematics):
    q_goal = PANDA_HOME_QPOS + np.array([0.15, -0.1, 0.1, 0.2, -0.1, 0.1, 0.2])
    pos, quat = kinematics.palm_pose("right", q_goal)
    q = PANDA_HOME_QPOS.copy()
    for _ in range(60):  # one step per control period, from the measured joints
        q = kinematics.joint_targets("right", q, pos, quat)
    reached, turned = kinematics.palm_pose("right", q)
    # Within a millimetre and a milliradian: the damping and the pull towards home leave a
    # small steady-state offset, as in the simulator's own arm control.
    np.testing.assert_allclose(reached, pos, atol=1e-3)
    assert 2 * math.acos(min(1.0, abs(float(np.dot(turned, quat))))) < 1e-3


# -- the driver itself -----------------------------------------------------------------------


def test_the_hardware_driver_says_what_is_missing():
    assert DRIVERS == ("sim", "deoxys_leap")
    with pytest.raises(DriverUnavailable, match=r"needs Deoxys .*--driver sim"):
        make_driver("deoxys_leap")


def test_the_hardware_config_checks_its_keys(tmp_path):
    config = DeoxysLeapConfig.from_json({"controller": "joint_impedance", "home_qpos": [0] * 7})
    assert config.controller == "joint_impedance" and config.home_qpos == (0.0,) * 7
    with pytest.raises(
        ValueError, match="unknown controller 'velocity'; valid: osc, joint_impedance"
    ):
        DeoxysLeapConfig(controller="velocity")
    with pytest.raises(ValueError, match=r"unknown deoxys_leap config keys \['port'\]"):
        DeoxysLeapConfig.from_json({"port": "/dev/ttyUSB0"})
    with pytest.raises(ValueError, match="leap_port needs one entry per arm"):
        DeoxysLeapConfig(leap_port={"right": "/dev/ttyUSB0"})
