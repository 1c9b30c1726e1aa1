"""Vector geometry shared by the stages: unit vectors, orthonormal bases from a vector, voxel means.

Three bases, because three conventions are in use and each caller's results depend on its own
(the perpendicular picked changes angles and fitted frames in their last bits):

- :func:`perpendicular_basis` (batched): the helper is +x, or +y for vectors near ±x; handle
  detection's circle planes, curvature frames and arc angles.
- :func:`horizontal_basis`: the helper is +z, or +x for vectors near ±z, so the first vector is
  horizontal; grasp approaches and handle scoring rings.
- :func:`rotation_with_z`: a rotation whose third column is the vector, its first column
  helper × vector (so the negatives of :func:`perpendicular_basis`' pair), the identity for +z;
  the joint frames of batched forward kinematics.

``frontiers.geometry.table_basis`` is a fourth: it switches its helper only when the cross product
vanishes, not near ±x, so its frames differ from :func:`perpendicular_basis` for tilted normals.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "METRES_PER_RADIAN",
    "cell_sums",
    "horizontal_basis",
    "perpendicular_basis",
    "rotation_with_z",
    "unit",
    "voxel_filter",
    "voxel_keys",
]

# [m/rad] an orientation error weighed against a position error: 0.2 m per radian (~3.5 mm per
# degree), so a pose 10° off counts like one 3.5 cm away (IK seeds, the view arcs' axis error).
METRES_PER_RADIAN = 0.2

_X, _Y, _Z = np.eye(3)


def unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` (..., 3) scaled to unit length along the last axis; zero vectors stay zero."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def perpendicular_basis(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit vectors u, v (..., 3) with (u, v, a) right-handed orthonormal, for unit ``a`` (..., 3):
    u = a × x normalized (a × y where |a_x| ≥ 0.9), v = a × u."""
    helper = np.zeros_like(a)
    use_x = np.abs(a[..., 0]) < 0.9
    helper[use_x, 0] = 1.0
    helper[~use_x, 1] = 1.0
    u = unit(np.cross(a, helper))
    return u, np.cross(a, u)


def horizontal_basis(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit vectors u, v (3,) spanning the plane normal to the unit vector ``a`` (3,), u as
    horizontal as possible: u = a × z normalized (a × x where |a_z| ≥ 0.9), v = a × u."""
    helper = _Z if abs(a[2]) < 0.9 else _X
    u = unit(np.cross(a, helper))
    return u, np.cross(a, u)


def rotation_with_z(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation (3, 3) whose third column is ``axis`` (3,) normalized; the identity for +z."""
    a = axis / np.linalg.norm(axis)
    if np.allclose(a, (0.0, 0.0, 1.0), rtol=0.0, atol=1e-15):
        return np.eye(3)
    helper = _X if abs(a[0]) < 0.9 else _Y
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(a, x), a])


def voxel_keys(points: NDArray[np.float64], cell: float) -> NDArray[np.int64]:
    """One integer (N,) per point naming its cube of side ``cell`` [m]; keys increase with the
    cubes' (x, y, z) lexicographic order."""
    keys = np.floor(points / cell).astype(np.int64)
    # One integer per cell, ordered as the rows (x, y, z): np.unique(axis=0) sorts rows far slower.
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    return (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]


def cell_sums(inverse: NDArray[np.intp], values: NDArray[np.float64], cells: int) -> NDArray[np.float64]:
    """Sums (cells, 3) of the rows of ``values`` (N, 3) per cell, ``inverse`` (N,) the cell of each
    row; each cell's sum runs over its rows in input order, however the cells are numbered."""
    return np.stack([np.bincount(inverse, weights=values[:, a], minlength=cells) for a in range(3)], axis=1)


def voxel_filter(points: NDArray[np.float64], cell: float) -> NDArray[np.float64]:
    """One point (the mean) (C, 3) per occupied cube of side ``cell`` [m] of ``points`` (N, 3),
    cubes in (x, y, z) lexicographic order."""
    if len(points) == 0:
        return points
    _, inverse, counts = np.unique(voxel_keys(points, cell), return_inverse=True, return_counts=True)
    return cell_sums(inverse, points, len(counts)) / counts[:, None]
