"""The surface in a TSDF grid: sub-voxel zero crossings between observed neighbours, with normals
from the tsdf's central-difference gradient."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["BAND", "in_band", "zero_crossings"]

BAND = 0.98  # |tsdf| a crossing's ends stay within: at ±1 the distance is truncated, not measured


def in_band(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> NDArray[np.bool_]:
    """Voxels a zero crossing may start or end at: observed, the distance within ±:data:`BAND`."""
    return (weight > 0) & (tsdf < BAND) & (tsdf >= -BAND)


def zero_crossings(
    tsdf: NDArray[np.float32], band: NDArray[np.bool_], normals: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Sub-voxel zero crossings (N, 3) [voxel index units] and unit normals (N, 3) between
    neighbours in the ``band`` (:func:`in_band`; see :meth:`TsdfMap.surface_cloud`).

    With ``normals=False`` the normals (half the work) are skipped and None; the points are the same."""
    t, ok = tsdf.reshape(-1), band.reshape(-1)
    near = np.flatnonzero(ok)  # the few voxels near a surface: the rest is never touched
    t_near = t[near]  # their distances, gathered once for the three axes
    shape = tsdf.shape
    strides = np.cumprod((1, *shape[:0:-1]))[::-1]  # C order: (ny·nz, nz, 1)
    points, grads = [], []
    for axis in range(3):
        # Not on the grid's last layer along the axis (the first axis needs no modulo, the last
        # no division).
        if axis == 0:
            inner = near < strides[0] * (shape[0] - 1)
        elif axis == 2:
            inner = near % shape[2] < shape[2] - 1
        else:
            inner = (near // strides[axis]) % shape[axis] < shape[axis] - 1
        i0, f0 = near[inner], t_near[inner]
        if axis == 2:
            # The neighbour along the last axis is the next voxel: in the band exactly when it is
            # the next of ``near``, whose distance is already gathered.
            ok1 = np.zeros(len(near), dtype=bool)
            ok1[:-1] = near[1:] == near[:-1] + 1
            t1 = np.zeros_like(t_near)
            t1[:-1] = t_near[1:]
            ok1, f1 = ok1[inner], t1[inner]
        else:
            i1 = i0 + strides[axis]
            ok1, f1 = ok[i1], t[i1]
        cross = ok1 & (f0 * f1 < 0)
        i0 = i0[cross]
        i1 = i0 + strides[axis]
        r0, r1 = np.abs(f0[cross]).astype(np.float64), np.abs(f1[cross]).astype(np.float64)
        s = r0 / (r0 + r1)
        p = np.stack(np.unravel_index(i0, shape), axis=1).astype(np.float64)
        p[:, axis] += s
        points.append(p)
        if normals:
            grads.append((1 - s)[:, None] * _gradient(t, i0, shape) + s[:, None] * _gradient(t, i1, shape))
    if not normals:
        return np.concatenate(points), None
    p, n = np.concatenate(points), np.concatenate(grads)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return p, np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _gradient(t: NDArray[np.float32], flat: NDArray[np.int64], shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Central differences of the flat tsdf ``t`` at flat voxel indices (N,) (one-sided at the grid's faces)."""
    ijk = np.unravel_index(flat, shape)
    strides = np.cumprod((1, *shape[:0:-1]))[::-1]
    g = np.empty((len(flat), 3))
    for axis in range(3):
        c = ijk[axis]
        lo = flat - strides[axis] * (c > 0)
        hi = flat + strides[axis] * (c < shape[axis] - 1)
        g[:, axis] = t[hi].astype(np.float64) - t[lo]
    return g
