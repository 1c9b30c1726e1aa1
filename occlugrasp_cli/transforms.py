"""Rigid transforms as 4×4 homogeneous matrices, quaternions in ROS order (x, y, z, w).

Names follow ``T_<to>_<from>``: ``T_world_camera @ p_camera`` gives the point in the world frame.
Every function accepts a single transform or a leading batch dimension.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "interpolate_transforms",
    "invert",
    "make_transform",
    "matrix_to_quat_xyzw",
    "quat_xyzw_to_matrix",
    "rpy_to_matrix",
]

# Quaternions closer than this (cos of half the angle; rotations < 3.6° apart) are interpolated
# linearly and renormalised: slerp divides by sin θ → 0 there.
_LERP_ABOVE_DOT = 0.9995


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
    """Quaternions (..., 4) [x, y, z, w] with w ≥ 0 from rotation matrices (..., 3, 3).

    A matrix with a non-finite entry gives NaN (it is no rotation; readers refuse it as such).
    """
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    q = np.full((len(flat), 4), np.nan)
    finite = np.isfinite(flat).all(axis=(1, 2))
    if finite.any():
        # scipy is vectorised (a Python loop was 14× slower) and agrees with Shepperd's method to
        # 1 ulp; given (N, 3, 3) because scipy < 1.16 takes no wider batches.
        q[finite] = Rotation.from_matrix(flat[finite]).as_quat()
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)  # q and -q are one rotation: keep the one with w ≥ 0
    return q.reshape(*R.shape[:-2], 4)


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


def interpolate_transforms(T0: ArrayLike, T1: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """Transforms (..., 4, 4) at fractions ``s`` (...) ∈ [0, 1] from T0 to T1 (..., 4, 4).

    Linear in translation, slerp in rotation (the short way round); inputs broadcast.
    """
    T0, T1 = np.asarray(T0, dtype=float), np.asarray(T1, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]  # against the last axis of quaternions and translations
    q0 = matrix_to_quat_xyzw(T0[..., :3, :3])
    q1 = matrix_to_quat_xyzw(T1[..., :3, :3])
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # take the short way round
    dot = np.abs(dot)
    theta = np.arccos(np.minimum(dot, _LERP_ABOVE_DOT))  # the clip only touches the lerp branch
    slerp = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    q = np.where(dot > _LERP_ABOVE_DOT, q0 + s * (q1 - q0), slerp)
    return make_transform((1 - s) * T0[..., :3, 3] + s * T1[..., :3, 3], q)
