"""Rigid transforms as 4×4 homogeneous matrices, quaternions in ROS order (x, y, z, w).

Names follow ``T_<to>_<from>``: ``T_world_camera @ p_camera`` gives the point in the world frame.
Every function accepts a single transform or a leading batch dimension.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "interpolate_transforms",
    "invert",
    "make_transform",
    "matrix_to_quat_xyzw",
    "quat_xyzw_to_matrix",
    "rpy_to_matrix",
]


def quat_xyzw_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) [x, y, z, w]; normalized first."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("zero quaternion")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat_xyzw(R: ArrayLike) -> NDArray[np.float64]:
    """Quaternions (..., 4) [x, y, z, w] with w ≥ 0 from rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((len(R), 4))
    for i, m in enumerate(R):
        # Shepperd's method: branch on the largest diagonal term for numerical stability.
        t = np.trace(m)
        if t > 0:
            s = 2.0 * np.sqrt(1.0 + t)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        else:
            k = int(np.argmax(np.diag(m)))
            j, m_ = (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[k, k] - m[j, j] - m[m_, m_])
            v = np.empty(3)
            v[k] = s / 4
            v[j] = (m[j, k] + m[k, j]) / s
            v[m_] = (m[m_, k] + m[k, m_]) / s
            out[i] = [*v, (m[m_, j] - m[j, m_]) / s]
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    return out.reshape(*batch, 4)


def rpy_to_matrix(rpy: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) from URDF roll, pitch, yaw (..., 3) [rad]: R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    rpy = np.asarray(rpy, dtype=float)
    r, p, y = np.moveaxis(rpy, -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def make_transform(translation: ArrayLike, rotation: ArrayLike | None = None) -> NDArray[np.float64]:
    """4×4 transforms (..., 4, 4) from translations (..., 3) [m] and rotations.

    ``rotation`` is a matrix (..., 3, 3) or a quaternion (..., 4) [x, y, z, w]; identity if omitted.
    """
    t = np.asarray(translation, dtype=float)
    if rotation is None:
        R = np.broadcast_to(np.eye(3), (*t.shape[:-1], 3, 3))
    else:
        rotation = np.asarray(rotation, dtype=float)
        R = quat_xyzw_to_matrix(rotation) if rotation.shape[-1] == 4 else rotation
    T = np.zeros((*np.broadcast_shapes(t.shape[:-1], R.shape[:-2]), 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def interpolate_transforms(T0: ArrayLike, T1: ArrayLike, s: float) -> NDArray[np.float64]:
    """Transform at fraction ``s`` ∈ [0, 1] from T0 to T1: linear in translation, slerp in rotation."""
    T0, T1 = np.asarray(T0, dtype=float), np.asarray(T1, dtype=float)
    q0 = matrix_to_quat_xyzw(T0[:3, :3])
    q1 = matrix_to_quat_xyzw(T1[:3, :3])
    dot = float(q0 @ q1)
    if dot < 0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return make_transform((1 - s) * T0[:3, 3] + s * T1[:3, 3], q)
