"""The agent's safety filter: workspace box, end-effector speed, hand joint ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dexdash.contract import HAND_DOF
from dexdash.robot.safety import (
    HAND_SLICES,
    POS_SLICES,
    QUAT_SLICES,
    ArmLimits,
    SafetyFilter,
    SafetyLimits,
    limit_rotation,
)

PERIOD_S = 0.05
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def command(right_pos=(0.5, -0.3, 1.2), left_pos=(0.5, 0.3, 1.2), quat=IDENTITY, hand=0.0):
    cmd = np.zeros(46)
    cmd[POS_SLICES["right"]] = right_pos
    cmd[POS_SLICES["left"]] = left_pos
    cmd[QUAT_SLICES["right"]] = quat
    cmd[QUAT_SLICES["left"]] = IDENTITY
    cmd[HAND_SLICES["right"]] = hand
    cmd[HAND_SLICES["left"]] = 0.0
    return cmd


def yaw(angle):
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


@pytest.fixture
def safety():
    f = SafetyFilter(SafetyLimits(), period_s=PERIOD_S)
    f.reset(command())
    return f


def test_a_command_within_the_limits_passes_unchanged(safety):
    target = command(right_pos=(0.51, -0.3, 1.2))
    out, clamps = safety.apply(target)
    np.testing.assert_allclose(out, target)
    assert clamps.total == 0


def test_a_palm_outside_the_workspace_is_clamped_into_it():
    limits = SafetyLimits()
    safety = SafetyFilter(limits, period_s=PERIOD_S)  # no reference: positions only
    out, clamps = safety.apply(command(right_pos=(5.0, -0.3, 0.1)))
    hi, lo = limits.arms["right"].workspace_hi_m, limits.arms["right"].workspace_lo_m
    np.testing.assert_allclose(out[POS_SLICES["right"]], [hi[0], -0.3, lo[2]])
    assert (clamps.workspace, clamps.speed, clamps.hand) == (2, 0, 0)


def test_the_palm_moves_at_most_max_speed_per_period(safety):
    # 10 cm away at 0.5 m/s and 20 Hz: 2.5 cm per period, along the way.
    target = command(right_pos=(0.6, -0.3, 1.2))
    out, clamps = safety.apply(target)
    np.testing.assert_allclose(out[POS_SLICES["right"]], [0.525, -0.3, 1.2])
    assert clamps.speed == 1
    out, _ = safety.apply(target)  # from the previous command, not from the start
    np.testing.assert_allclose(out[POS_SLICES["right"]], [0.55, -0.3, 1.2])


def test_the_palm_turns_at_most_max_rotation_speed_per_period(safety):
    out, clamps = safety.apply(command(quat=yaw(0.5)))
    # 2 rad/s at 20 Hz: 0.1 rad of the 0.5 rad turn.
    np.testing.assert_allclose(out[QUAT_SLICES["right"]], yaw(0.1), atol=1e-12)
    assert clamps.speed == 1


def test_a_clamp_outside_the_box_never_leaves_it():
    limits = SafetyLimits()
    safety = SafetyFilter(limits, period_s=PERIOD_S)
    safety.reset(command(right_pos=(0.5, -0.3, 0.2)))  # measured below the table top
    out, _ = safety.apply(command(right_pos=(0.5, -0.3, 0.2)))
    assert out[POS_SLICES["right"]][2] == limits.arms["right"].workspace_lo_m[2]


def test_hand_joints_are_clamped_to_their_ranges(safety):
    out, clamps = safety.apply(command(hand=10.0))
    hi = SafetyLimits().arms["right"].hand_hi_rad
    np.testing.assert_allclose(out[HAND_SLICES["right"]], hi)
    assert clamps.hand == HAND_DOF


def test_limit_rotation_leaves_small_turns_alone():
    q, limited = limit_rotation(IDENTITY, yaw(0.05), 0.1)
    np.testing.assert_allclose(q, yaw(0.05))
    assert not limited


def test_limits_from_json_keep_defaults_for_what_is_left_out():
    limits = SafetyLimits.from_json(
        {"max_eef_speed_m_s": 0.2, "left": {"workspace_lo_m": [0.2, 0.0, 0.8]}}
    )
    assert limits.max_eef_speed_m_s == 0.2
    np.testing.assert_allclose(limits.arms["left"].workspace_lo_m, [0.2, 0.0, 0.8])
    default = SafetyLimits()
    np.testing.assert_allclose(
        limits.arms["right"].workspace_lo_m, default.arms["right"].workspace_lo_m
    )
    assert SafetyLimits.from_json(limits.to_json()).to_json() == limits.to_json()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"speed": 1}, "unknown limit keys \\['speed'\\]; valid:"),
        ({"right": {"box": 1}}, "unknown right arm limit keys \\['box'\\]"),
        ({"max_eef_speed_m_s": 0}, "max_eef_speed_m_s must be a number > 0"),
        ({"left": {"workspace_lo_m": [2, 0, 0]}}, "exceeds workspace_hi_m"),
        ({"left": {"workspace_lo_m": [0, 0]}}, "workspace_lo_m must be 3 finite numbers"),
    ],
)
def test_bad_limits_say_what_is_allowed(data, message):
    with pytest.raises(ValueError, match=message):
        SafetyLimits.from_json(data)


def test_arm_limits_check_hand_ranges():
    with pytest.raises(ValueError, match="hand_lo_rad exceeds hand_hi_rad"):
        ArmLimits([0, 0, 0], [1, 1, 1], np.ones(HAND_DOF), np.zeros(HAND_DOF))
