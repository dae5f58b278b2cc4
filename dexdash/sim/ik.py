"""Differential inverse kinematics for one arm: damped least squares with a home-pose null space.

Each control step solves one linearised step from the measured joint angles towards the
commanded site pose; the joint position servos then track the result. Closing the loop on
the measured state every step means a pose the servos lag behind is still reached, and an
unreachable pose is approached as closely as the joint limits allow (never NaN: the damping
keeps the solve well posed at singularities).

`DifferentialIK` describes and solves one arm; `StackedIK` solves several arms (an env's
two, or those of several envs) in one pass, each by the same numpy calls as a lone arm's,
stacked: numpy runs each stacked matrix through the BLAS and LAPACK routine it runs for a
lone one, so each arm's targets are the same bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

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
        self._alone: StackedIK | None = None

    def site_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The site's world position and wxyz quaternion (w >= 0) from `data`'s kinematics."""
        pos, quat = np.empty(3), np.empty(4)
        _pose_into(data.site_xpos[self.site_id], data.site_xmat[self.site_id], pos, quat)
        return pos, quat

    def solve(
        self, data: mujoco.MjData, target_pos: np.ndarray, target_quat: np.ndarray
    ) -> np.ndarray:
        """Joint targets one damped least-squares step from `data` towards the target pose.

        `data` must hold current kinematics (`mj_kinematics` and `mj_comPos`, or a step).
        """
        if self._alone is None or self._alone.datas[0] is not data:
            self._alone = StackedIK([self], [data])
        return self._alone.solve([target_pos], [target_quat])[0].copy()


class _StackedArm(NamedTuple):
    """One arm of a stack: the arm, its data, views of what it reads there and its rows of
    the stack's buffers."""

    arm: DifferentialIK
    data: mujoco.MjData
    site_xpos: np.ndarray
    site_xmat: np.ndarray
    qpos: np.ndarray
    qpos_index: slice | np.ndarray
    full_jac: np.ndarray  # (6, nv): mj_jacSite's
    jac_pos: np.ndarray
    jac_rot: np.ndarray
    jac_cols: slice | np.ndarray  # the arm's columns of full_jac
    err: np.ndarray  # (6,): position, then rotation error
    err_pos: np.ndarray
    err_rot: np.ndarray
    site_quat: np.ndarray
    site_quat_conj: np.ndarray
    err_quat: np.ndarray


class StackedIK:
    """Several arms' `DifferentialIK` steps, each arm in its own data (one data may hold
    several), solved together; the arms have the same number of joints. A solve allocates
    nothing: each product lands in a buffer made here."""

    def __init__(self, arms: Sequence[DifferentialIK], datas: Sequence[mujoco.MjData]) -> None:
        self.arms, self.datas = tuple(arms), tuple(datas)
        k, n = len(self.arms), len(self.arms[0].qpos_adr)
        if any(len(arm.qpos_adr) != n for arm in self.arms):
            sizes = [len(arm.qpos_adr) for arm in self.arms]
            raise ValueError(f"stacked arms must have the same number of joints; got {sizes}")
        if len(self.datas) != k:
            raise ValueError(f"one data per arm: got {len(self.datas)} for {k} arms")
        self._err = np.zeros((k, 6))
        quats = np.zeros((3, k, 4))  # each arm's site quaternion, its conjugate, the error
        self._stacked: list[_StackedArm] = []
        for i, (arm, data) in enumerate(zip(self.arms, self.datas, strict=True)):
            full_jac, err = np.zeros((6, arm.model.nv)), self._err[i]
            self._stacked.append(
                _StackedArm(
                    arm,
                    data,
                    data.site_xpos[arm.site_id],
                    data.site_xmat[arm.site_id],
                    data.qpos,
                    as_slice(arm.qpos_adr),
                    full_jac,
                    full_jac[:3],
                    full_jac[3:],
                    as_slice(arm.dof_adr),
                    err,
                    err[:3],
                    err[3:],
                    *quats[:, i],
                )
            )
        self._damped_eye6 = np.stack([arm.damping_sq * np.eye(6) for arm in self.arms])
        self._null_gain = np.array([[arm.null_gain] for arm in self.arms])
        self._home = np.stack([arm.home_qpos for arm in self.arms])
        self._q_lo = np.stack([arm.q_lo for arm in self.arms])
        self._q_hi = np.stack([arm.q_hi for arm in self.arms])
        self._eye_n = np.eye(n)
        self._jac = np.empty((k, 6, n))
        self._jac_t = self._jac.transpose(0, 2, 1)
        self._q = np.empty((k, n))
        self._jjt = np.empty((k, 6, 6))
        self._solved = np.empty((k, 6, n))
        self._jac_pinv = self._solved.transpose(0, 2, 1)
        self._null = np.empty((k, n, n))
        self._to_home = np.empty((k, n))
        self._dq = np.empty((k, n))
        self._null_dq = np.empty((k, n))
        self._target = np.empty((k, n))
        # As columns (k, m, 1), for matrix-vector products of the stacks.
        self._err_col, self._to_home_col = self._err[:, :, None], self._to_home[:, :, None]
        self._dq_col, self._null_dq_col = self._dq[:, :, None], self._null_dq[:, :, None]

    def site_poses_into(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Each arm's `DifferentialIK.site_pose`, into row k of `pos` (k, 3) and `quat`
        (k, 4)."""
        for k, stacked in enumerate(self._stacked):
            _pose_into(stacked.site_xpos, stacked.site_xmat, pos[k], quat[k])

    def solve(
        self,
        target_pos: np.ndarray | Sequence[np.ndarray],
        target_quat: np.ndarray | Sequence[np.ndarray],
    ) -> np.ndarray:
        """Each arm's joint targets (k, n) one damped least-squares step from its data
        towards its target pose (row k of `target_pos` and of `target_quat`, a unit
        quaternion): a view of a buffer that the next solve overwrites.

        Each data must hold current kinematics (`mj_kinematics` and `mj_comPos`, or a step).
        """
        jac, q = self._jac, self._q
        for k, stacked in enumerate(self._stacked):
            (arm, data, site_xpos, site_xmat, qpos, qpos_index, full_jac, jac_pos, jac_rot,
             jac_cols, err, err_pos, err_rot, site_quat, site_quat_conj, err_quat,
             ) = stacked  # fmt: skip
            np.subtract(target_pos[k], site_xpos, out=err_pos)
            mujoco.mju_mat2Quat(site_quat, site_xmat)
            mujoco.mju_negQuat(site_quat_conj, site_quat)
            mujoco.mju_mulQuat(err_quat, target_quat[k], site_quat_conj)
            if err_quat[0] < 0:  # the shorter way round
                np.negative(err_quat, out=err_quat)
            mujoco.mju_quat2Vel(err_rot, err_quat, 1.0)
            # The norms in Python floats: the same squares, sums and sqrt as numpy scalars'.
            e0, e1, e2, e3, e4, e5 = err.tolist()
            pos_norm = math.sqrt(e0**2 + e1**2 + e2**2)
            if pos_norm > arm.max_pos_error_m:
                err_pos *= arm.max_pos_error_m / pos_norm
            rot_norm = math.sqrt(e3**2 + e4**2 + e5**2)
            if rot_norm > arm.max_rot_error_rad:
                err_rot *= arm.max_rot_error_rad / rot_norm
            mujoco.mj_jacSite(arm.model, data, jac_pos, jac_rot, arm.site_id)
            jac[k] = full_jac[:, jac_cols]
            q[k] = qpos[qpos_index]

        # J^+ = J^T (J J^T + lambda^2 I)^-1, solved rather than inverted.
        jjt = np.matmul(jac, self._jac_t, out=self._jjt)
        np.add(jjt, self._damped_eye6, out=jjt)
        _solve(jjt, jac, self._solved)
        jac_pinv = self._jac_pinv
        dq = self._dq
        np.matmul(jac_pinv, self._err_col, out=self._dq_col)
        # dq += (I - J^+ J) @ (null_gain * (home - q))
        null = np.matmul(jac_pinv, jac, out=self._null)
        np.subtract(self._eye_n, null, out=null)
        to_home = np.subtract(self._home, q, out=self._to_home)
        np.multiply(self._null_gain, to_home, out=to_home)
        dq += np.matmul(null, self._to_home_col, out=self._null_dq_col)[:, :, 0]
        # clip(q + dq, q_lo, q_hi)
        target = np.add(q, dq, out=self._target)
        return clip(target, self._q_lo, self._q_hi, out=target)


def _pose_into(xpos: np.ndarray, xmat: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> None:
    """A frame's position and wxyz quaternion (w >= 0) into `pos` and `quat` (contiguous)."""
    pos[:] = xpos
    mujoco.mju_mat2Quat(quat, xmat)
    if quat[0] < 0:
        np.negative(quat, out=quat)


def as_slice(indices: np.ndarray) -> slice | np.ndarray:
    """`indices` as the slice they span where they are one run (it indexes a view, not a
    copy), else as they are."""
    start = int(indices[0])
    if np.array_equal(indices, np.arange(start, start + len(indices))):
        return slice(start, start + len(indices))
    return indices


def clip(
    x: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, out: np.ndarray | None = None
) -> np.ndarray:
    """`np.clip(x, lo, hi)` bit for bit (its definition: the max with `lo`, then the min with
    `hi`, NaN kept, a tie giving the bound), at a third of its cost."""
    return np.minimum(np.maximum(x, lo, out=out), hi, out=out)


def _solve(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """`np.linalg.solve(a, b)` into `out`, through the LAPACK gufunc it calls, without its
    argument checks (`a` is J J^T + lambda^2 I: positive definite, never singular)."""
    if _GESV is None:
        out[:] = np.linalg.solve(a, b)
        return out
    return _GESV(a, b, signature="dd->d", out=out)


# numpy's own LAPACK solve (`numpy.linalg._umath_linalg.solve`): `np.linalg.solve` less its
# wrapping, which costs about three times the 6x6 solve itself. Where a numpy lacks it,
# `np.linalg.solve` is called: the same gufunc, the same result.
_GESV = getattr(getattr(np.linalg, "_umath_linalg", None), "solve", None)
