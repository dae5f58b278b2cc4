"""Unit quaternions (wxyz) for the scripted experts and the robot's rotation limits."""

from __future__ import annotations

import numpy as np


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    """A rotation matrix (columns = frame axes in world) as a wxyz quaternion with w >= 0."""
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(9))
    return quat if quat[0] >= 0 else -quat


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions, the shorter way round."""
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    """The rotation angle (radians) between two unit quaternions."""
    return float(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2))))))


def yaw_of(quat_wxyz: np.ndarray) -> float:
    """The rotation about the world z axis (radians) of a wxyz quaternion."""
    w, x, y, z = quat_wxyz
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def yaw_quat(yaw_rad: float) -> np.ndarray:
    """The wxyz quaternion of a rotation by `yaw_rad` about the world z axis."""
    return np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])
