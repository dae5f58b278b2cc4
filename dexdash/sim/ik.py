"""Differential inverse kinematics for one arm: damped least squares with a home-pose null space.

Each control step solves one linearised step from the measured joint angles towards the
commanded site pose; the joint position servos then track the result. Closing the loop on
the measured state every step means a pose the servos lag behind is still reached, and an
unreachable pose is approached as closely as the joint limits allow (never NaN: the damping
keeps the solve well posed at singularities).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np


class DifferentialIK:
    """Maps a commanded site pose (world frame) to joint position targets for one arm."""

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        site: str,
        joints: Sequence[str],
        home_qpos: np.ndarray,
        damping: float = 0.03,
        null_gain: float = 0.3,
        max_pos_error_m: float = 0.08,
        max_rot_error_rad: float = 0.5,
    ) -> None:
        self.model = model
        self.site_id = model.site(site).id
        jnts = [model.joint(name) for name in joints]
        self.qpos_adr = np.array([int(j.qposadr[0]) for j in jnts])
        self.dof_adr = np.array([int(j.dofadr[0]) for j in jnts])
        self.q_lo = np.array([j.range[0] for j in jnts])
        self.q_hi = np.array([j.range[1] for j in jnts])
        self.home_qpos = np.asarray(home_qpos, dtype=np.float64)
        self.damping_sq = damping**2
        self.null_gain = null_gain
        self.max_pos_error_m = max_pos_error_m
        self.max_rot_error_rad = max_rot_error_rad
        n = len(jnts)
        self._jac = np.zeros((6, model.nv))
        self._site_quat = np.zeros(4)
        self._site_quat_conj = np.zeros(4)
        self._err_quat = np.zeros(4)
        self._err = np.zeros(6)
        self._eye6 = np.eye(6)
        self._eye_n = np.eye(n)

    def site_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The site's world position and wxyz quaternion (w >= 0) from `data`'s kinematics."""
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site_id])
        if quat[0] < 0:
            quat = -quat
        return data.site_xpos[self.site_id].copy(), quat

    def solve(
        self, data: mujoco.MjData, target_pos: np.ndarray, target_quat: np.ndarray
    ) -> np.ndarray:
        """Joint targets one damped least-squares step from `data` towards the target pose.

        `data` must hold current kinematics (`mj_kinematics` and `mj_comPos`, or a step).
        """
        err = self._err
        np.subtract(target_pos, data.site_xpos[self.site_id], out=err[:3])
        mujoco.mju_mat2Quat(self._site_quat, data.site_xmat[self.site_id])
        mujoco.mju_negQuat(self._site_quat_conj, self._site_quat)
        mujoco.mju_mulQuat(self._err_quat, target_quat, self._site_quat_conj)
        if self._err_quat[0] < 0:  # the shorter way round
            np.negative(self._err_quat, out=self._err_quat)
        mujoco.mju_quat2Vel(err[3:], self._err_quat, 1.0)
        pos_norm = np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        if pos_norm > self.max_pos_error_m:
            err[:3] *= self.max_pos_error_m / pos_norm
        rot_norm = np.sqrt(err[3] ** 2 + err[4] ** 2 + err[5] ** 2)
        if rot_norm > self.max_rot_error_rad:
            err[3:] *= self.max_rot_error_rad / rot_norm

        mujoco.mj_jacSite(self.model, data, self._jac[:3], self._jac[3:], self.site_id)
        jac = self._jac[:, self.dof_adr]
        q = data.qpos[self.qpos_adr]
        # J^+ = J^T (J J^T + lambda^2 I)^-1, solved rather than inverted.
        jac_pinv = np.linalg.solve(jac @ jac.T + self.damping_sq * self._eye6, jac).T
        dq = jac_pinv @ err
        dq += (self._eye_n - jac_pinv @ jac) @ (self.null_gain * (self.home_qpos - q))
        return np.clip(q + dq, self.q_lo, self.q_hi)
