"""The shadows of Alg. 1: the unknown voxels a box hides from the camera.

A box's shadow is the union over its camera-facing faces of the pyramid from the camera through
the face's corners, behind the face (above the table, in the map, outside the box itself); a split
cluster's shadow is the union over its parts. Every test is a half-space evaluated on the grid's
axes and broadcast, only over the index ranges that can hold it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..mapping import TsdfMap
from .geometry import Frontier, OrientedBox, Plane, _cross

__all__ = ["facing_faces", "occluded_voxels", "pyramid_range", "pyramid_slice", "union_outside"]


def facing_faces(box: OrientedBox, camera: NDArray[np.float64]) -> list[Frontier]:
    """The box faces the camera sees (outward normal toward the camera): the box's silhouette."""
    return [Frontier(c, centre, n) for centre, n, c in box.faces() if n @ (camera - centre) > 1e-9]


def occluded_voxels(
    m: TsdfMap,
    unknown: NDArray[np.bool_],
    step: int,
    camera: NDArray[np.float64],
    faces: list[Frontier],
    table: Plane,
    box: OrientedBox,
    min_height: float,
) -> NDArray[np.int64]:
    """Indices (N, 3) of the unknown voxels (every ``step``-th) in the shadow of the faces, above the
    table, outside the occluder's own box.

    The shadow of a box is the union over its camera-facing faces of the pyramid from the camera
    through the face's corners, behind the face. The box's inside is left out: for a solid
    occluder it holds nothing, and counting it pulls the region's mean into the occluder, where
    the planner would "see" it over the box's top. Every test is a half-space (or the box's
    slabs), evaluated on the grid axes and broadcast instead of on a list of candidate points,
    and each face's pyramid (and the box) only over the index ranges that can hold it.
    """
    sx, sy, sz = pyramid_slice(m, camera, faces)
    sub = unknown[sx, sy, sz][::step, ::step, ::step]
    if not sub.any():
        return np.zeros((0, 3), dtype=np.int64)
    index = [np.arange(sl.start, sl.stop, step) for sl in (sx, sy, sz)]
    axes = [m.origin[a] + (index[a] + 0.5) * m.voxel_size for a in range(3)]

    def window(lo: NDArray[np.int64], hi: NDArray[np.int64]) -> tuple[slice, slice, slice]:
        """The sampled positions with map indices in [lo, hi)."""
        return tuple(slice(*np.searchsorted(index[a], [lo[a], hi[a]])) for a in range(3))  # type: ignore[return-value]

    def plane(n: NDArray[np.float64], w: tuple[slice, slice, slice]) -> NDArray[np.float64]:
        X, Y, Z = axes[0][w[0], None, None], axes[1][None, w[1], None], axes[2][None, None, w[2]]
        return n[0] * X + n[1] * Y + n[2] * Z

    # Half-spaces n·x + offset >= 0 are tested as n·x >= -offset: the same verdict (a rounded
    # difference has the exact difference's sign), one pass fewer over the grid.
    shadow = np.zeros_like(sub)
    for face in faces:
        w = window(*pyramid_range(m, camera, [face]))
        inside = plane(face.normal, w) < float(face.normal @ face.centre)  # behind the face
        c = face.corners
        for i in range(4):
            n = _cross(c[i] - camera, c[(i + 1) % 4] - camera)  # np.cross's sums, without its overhead
            if n @ (face.centre - camera) < 0:
                n = -n
            inside &= plane(n, w) >= float(n @ camera)
        shadow[w] |= inside
    whole = (slice(None), slice(None), slice(None))
    keep = sub & shadow
    keep &= plane(table.normal, whole) >= -(table.d - min_height)
    # The box's slabs, over the index range of its corners (one voxel wider, for rounding).
    corners = m.world_to_index(box.corners())
    w = window(corners.min(axis=0) - 1, corners.max(axis=0) + 2)
    inside_box = np.ones_like(keep[w])
    for a in range(3):
        ax = box.axes[:, a]
        inside_box &= np.abs(plane(ax, w) - float(ax @ box.centre)) <= 0.5 * box.extent[a]
    keep[w] &= ~inside_box
    ijk = np.argwhere(keep)
    return np.stack([index[0][ijk[:, 0]], index[1][ijk[:, 1]], index[2][ijk[:, 2]]], axis=1)


def union_outside(
    m: TsdfMap, voxels: list[NDArray[np.int64]], boxes: list[OrientedBox], step: int
) -> NDArray[np.float64]:
    """The union (M, 3) [m] of the parts' occluded voxels (index lists), for one part its voxel
    centres, for several one per ``step``-voxel cell (its centre), outside every part's box (each
    part's list left only its own box out)."""
    if len(voxels) == 1:
        return m.index_to_world(voxels[0])
    # Column by column: reductions over the length-3 axis of an (N, 3) array are slow.
    cols = [np.concatenate([v[:, a] for v in voxels]) // step for a in range(3)]
    if len(cols[0]) == 0:
        return np.zeros((0, 3))
    lo = np.array([c.min() for c in cols])
    shape = tuple(int(c.max() - x + 1) for c, x in zip(cols, lo, strict=True))  # the cells' range only
    grid = np.zeros(shape, dtype=bool)
    grid.ravel()[((cols[0] - lo[0]) * shape[1] + cols[1] - lo[1]) * shape[2] + cols[2] - lo[2]] = True
    cells = np.argwhere(grid)
    pts = m.index_to_world((cells + lo) * step + (step - 1) / 2)
    number = np.full(grid.shape, -1, dtype=np.intp)  # each marked cell's row in ``pts``
    number[grid] = np.arange(len(pts))
    inside = np.zeros(len(pts), dtype=bool)
    for box in boxes:
        # Only the cells in the range of the box's corners (one cell wider) can be inside it.
        corners = m.world_to_index(box.corners()) // step - lo
        a, b = np.maximum(corners.min(axis=0) - 1, 0), corners.max(axis=0) + 2
        near = number[a[0] : b[0], a[1] : b[1], a[2] : b[2]].ravel()
        near = near[near >= 0]
        inside[near] |= box.contains(pts[near])
    return pts[~inside]


def pyramid_range(
    m: TsdfMap, camera: NDArray[np.float64], faces: list[Frontier]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index range [lo, hi) of the map holding the shadow pyramids of ``faces`` (their hulls' bounding
    box), not clipped to the map."""
    diag = float(np.linalg.norm(m.bounds.extent))
    corners = np.vstack([f.corners for f in faces])
    far = [
        camera + (c - camera) * (1.0 + diag / max(float(np.linalg.norm(c - camera)), 1e-6)) for c in corners
    ]
    pts = np.vstack([corners, far])
    return m.world_to_index(pts.min(axis=0, keepdims=True))[0], m.world_to_index(
        pts.max(axis=0, keepdims=True)
    )[0] + 1


def pyramid_slice(
    m: TsdfMap, camera: NDArray[np.float64], faces: list[Frontier]
) -> tuple[slice, slice, slice]:
    """Index ranges of the map holding the shadow pyramids of ``faces`` (their hulls' bounding box)."""
    lo, hi = pyramid_range(m, camera, faces)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.asarray(m.shape))
    return tuple(slice(int(a), int(max(a, b))) for a, b in zip(lo, hi, strict=True))  # type: ignore[return-value]
