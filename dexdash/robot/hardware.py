"""Conversions between dexdash commands and the hardware interfaces (Deoxys, LEAP_Hand_API).

Everything the `deoxys_leap` driver computes lives here, so it is tested without hardware:

- LEAP hands: the LEAP_Hand_API position is `q_hw = q_sim + pi` (pi = the flat hand), i.e.
  `q_hw = 2a + pi` for DexCap's dataset value `a` (`dexdash.sim.hand`).
- Arms: the action's palm poses are in the world frame of the simulator's workcell;
  `BimanualKinematics` (the simulator's own arm model, without the scene) maps them to
  each arm's base frame and flange, runs forward kinematics on measured joints and one
  differential IK step for joint impedance control.
- Deoxys OSC_POSE with `is_delta: true` (its default) adds the goal to the measured pose:
  translation `x y z * action_scale.translation` in the base frame, and the axis-angle
  rotation `* action_scale.rotation` composed on the left (`R_goal = R_delta R_now`), as
  franka-interface's `OSCImpedanceController::ComputeGoal` does. (Its absolute mode adds
  the position as a delta too, so absolute poses are sent as deltas.)
"""

from __future__ import annotations

import mujoco
import numpy as np

from dexdash.contract import ARM_DOF, PANDA_HOME_QPOS, SIDES
from dexdash.sim import hand

# FrankaInterface.control reads the last action entry as the gripper command; with the LEAP
# hand mounted there is no gripper (has_gripper=False) and the value is never sent.
NO_GRIPPER = -1.0


def leap_targets(q_sim: np.ndarray) -> np.ndarray:
    """MuJoCo hand joint angles (radians, hardware order) as LEAP_Hand_API positions."""
    return hand.dexcap_to_hardware(hand.from_sim(q_sim, "dexcap"))


def leap_reading_to_sim(q_hw: np.ndarray) -> np.ndarray:
    """LEAP_Hand_API positions as MuJoCo hand joint angles."""
    return hand.to_sim(hand.hardware_to_dexcap(q_hw), "dexcap")


def pose_matrix(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """The 4x4 homogeneous transform of a position and a wxyz quaternion."""
    out = np.eye(4)
    rot = np.zeros(9)
    quat = np.asarray(quat_wxyz, dtype=np.float64)
    mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
    out[:3, :3] = rot.reshape(3, 3)
    out[:3, 3] = pos
    return out


def matrix_pose(transform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and wxyz quaternion (w >= 0) of a 4x4 transform."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(transform[:3, :3]).reshape(9))
    return np.array(transform[:3, 3], dtype=np.float64), quat if quat[0] >= 0 else -quat


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """The axis-angle vector (radians) of a rotation matrix, angle in [0, pi]."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).reshape(9))
    if quat[0] < 0:
        quat = -quat
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def osc_delta_action(
    base_T_ee_now: np.ndarray,
    base_T_ee_goal: np.ndarray,
    *,
    translation_scale: float,
    rotation_scale: float,
) -> np.ndarray:
    """The 7-entry Deoxys OSC_POSE delta action that moves the end effector to the goal."""
    delta_pos = (base_T_ee_goal[:3, 3] - base_T_ee_now[:3, 3]) / translation_scale
    delta_rot = rotation_vector(base_T_ee_goal[:3, :3] @ base_T_ee_now[:3, :3].T) / rotation_scale
    return np.concatenate([delta_pos, delta_rot, [NO_GRIPPER]])


class BimanualKinematics:
    """The simulator's arm model: base frames, flange-to-palm transforms, FK and IK."""

    def __init__(self) -> None:
        from dexdash.sim import robot, workcell
        from dexdash.sim.ik import DifferentialIK

        spec = robot.new_spec("dexdash_arms")
        robot.add_bimanual_robot(spec, base_z_m=workcell.TABLE_TOP_Z_M)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._ik = {
            side: DifferentialIK(
                self.model,
                site=f"{side}_palm",
                joints=robot.arm_joint_names(side),
                home_qpos=PANDA_HOME_QPOS,
            )
            for side in SIDES
        }
        self._world_T_base = {}
        self._flange_T_palm = {}
        for side in SIDES:
            self._set_q(side, PANDA_HOME_QPOS)
            world_T_flange = self._body_T(f"{side}_flange")
            self._world_T_base[side] = self._body_T(f"{side}_base")
            world_T_palm = pose_matrix(*self._ik[side].site_pose(self.data))
            self._flange_T_palm[side] = np.linalg.inv(world_T_flange) @ world_T_palm

    def _body_T(self, name: str) -> np.ndarray:
        body = self.model.body(name).id
        out = np.eye(4)
        out[:3, :3] = self.data.xmat[body].reshape(3, 3)
        out[:3, 3] = self.data.xpos[body]
        return out

    def _set_q(self, side: str, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (ARM_DOF,):
            raise ValueError(f"{side} arm joints must be {ARM_DOF} values; got shape {q.shape}")
        self.data.qpos[self._ik[side].qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def world_T_base(self, side: str) -> np.ndarray:
        return self._world_T_base[side].copy()

    def flange_T_palm(self, side: str) -> np.ndarray:
        return self._flange_T_palm[side].copy()

    def palm_pose(self, side: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The palm's world position and wxyz quaternion with the arm at joints `q`."""
        self._set_q(side, q)
        return self._ik[side].site_pose(self.data)

    def base_T_flange(self, side: str, q: np.ndarray) -> np.ndarray:
        """The flange pose in the arm's base frame at joints `q` (what Deoxys reports as
        O_T_EE when the end effector is configured as the bare flange)."""
        self._set_q(side, q)
        return np.linalg.inv(self._world_T_base[side]) @ self._body_T(f"{side}_flange")

    def flange_goal(self, side: str, palm_pos: np.ndarray, palm_quat: np.ndarray) -> np.ndarray:
        """The flange pose in the arm's base frame that puts the palm at the world pose."""
        world_T_palm = pose_matrix(palm_pos, palm_quat)
        world_T_flange = world_T_palm @ np.linalg.inv(self._flange_T_palm[side])
        return np.linalg.inv(self._world_T_base[side]) @ world_T_flange

    def palm_from_flange(
        self, side: str, base_T_flange: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The palm's world pose for a flange pose in the arm's base frame."""
        return matrix_pose(self._world_T_base[side] @ base_T_flange @ self._flange_T_palm[side])

    def joint_targets(
        self, side: str, q: np.ndarray, palm_pos: np.ndarray, palm_quat: np.ndarray
    ) -> np.ndarray:
        """Joint targets one damped least-squares step from `q` towards the palm pose."""
        self._set_q(side, q)
        quat = np.asarray(palm_quat, dtype=np.float64)
        return self._ik[side].solve(self.data, np.asarray(palm_pos), quat / np.linalg.norm(quat))
