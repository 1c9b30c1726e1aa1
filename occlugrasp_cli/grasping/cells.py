"""The map's voxels as obstacle cells: coarsening to a cell grid, cropping to a box, carving free.

A cell grid is an (X, Y, Z) bool array of cubic cells of ``cell`` [m] aligned with the world grid:
cell index k spans ``[k·cell, (k+1)·cell)`` per axis, and a grid starts at cell index ``k_lo`` (3,).
Coarsening is conservative (:func:`coarsen`: a cell is occupied where any overlapping fine voxel
is); :func:`occupied_cells` decides which unknown space counts (see
:func:`.obstacles.map_obstacles`). Carving clears cells in place: where the fingers must go
(:func:`carve_spheres`) and where the arm was (:func:`carve_configurations`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..robot import RobotModel
from ..robot.collision import ArmGeometry
from .poses import GraspError

if TYPE_CHECKING:
    from .views import HiddenSpace

__all__ = [
    "EPS",
    "carve_configurations",
    "carve_spheres",
    "coarsen",
    "crop",
    "occupied_cells",
    "region_mask",
]

_SPARSE = 0.25  # a fine grid with fewer set voxels than this share of them is coarsened voxel by voxel
EPS = 1e-9  # [cells] slack of floor(x / cell): a point on a cell boundary stays in its cell despite rounding


def _range_sums(
    values: NDArray[Any], lo: NDArray[np.int64], hi: NDArray[np.int64], axis: int, dtype: type = np.int32
) -> NDArray[Any]:
    """Sums of ``values`` along ``axis`` over the index ranges [lo[c], hi[c]) (empty ranges sum
    to 0), accumulated in ``dtype`` (it must hold the sum over the whole axis)."""
    s: NDArray[Any] = np.cumsum(values, axis=axis, dtype=dtype)
    pad = [(0, 0)] * values.ndim
    pad[axis] = (1, 0)
    s = np.pad(s, pad)
    return np.take(s, hi, axis=axis) - np.take(s, lo, axis=axis)


def _counts(
    fine: NDArray[np.bool_], indices: list[NDArray[np.int64]], grid_shape: tuple[int, ...]
) -> NDArray[np.int64]:
    """How many set voxels of ``fine`` lie in each cell, the cell of voxel (i, j, k) being
    ``(indices[0][i], indices[1][j], indices[2][k])`` (voxels mapped outside the grid skipped)."""
    size = int(np.prod(grid_shape))
    # Flat cell index = a part from i plus a part from (j, k); an index outside the grid adds
    # ``size`` or more, a bin cut off below.
    parts = []
    for axis, index in enumerate(indices):
        stride = int(np.prod(grid_shape[axis + 1 :]))
        parts.append(np.where((index >= 0) & (index < grid_shape[axis]), index * stride, size))
    jk = (parts[1][:, None] + parts[2][None, :]).ravel()
    i, rest = np.divmod(np.flatnonzero(np.ravel(fine)), fine.shape[1] * fine.shape[2])
    flat = parts[0][i] + jk[rest]
    return np.bincount(flat, minlength=size)[:size].reshape(grid_shape)


def _set_voxels(fine: NDArray[np.bool_]) -> tuple[NDArray[np.intp], ...]:
    """``np.nonzero(fine)`` (3-D), faster on the map's strided views: through a C-ordered copy."""
    return np.unravel_index(np.flatnonzero(np.ravel(fine)), fine.shape)


def _touched(
    shape: tuple[int, ...], origin: NDArray[np.float64], voxel: float, cell: float
) -> tuple[NDArray[np.int64], list[tuple[NDArray[np.int64], NDArray[np.int64]]], tuple[int, ...]]:
    """The cell grid of :func:`coarsen`: its first cell index k_lo (3,), per axis the first and
    last cell (grid index) each fine voxel touches, and the grid's shape."""
    k_lo = np.floor(origin / cell + EPS).astype(np.int64)
    hi = origin + np.asarray(shape) * voxel
    k_hi = np.floor(hi / cell - EPS).astype(np.int64)
    spans = []
    for axis in range(3):
        i = np.arange(shape[axis])
        first = np.floor((origin[axis] + i * voxel) / cell + EPS).astype(np.int64) - k_lo[axis]
        last = np.floor((origin[axis] + (i + 1) * voxel) / cell - EPS).astype(np.int64) - k_lo[axis]
        spans.append((first, np.maximum(first, last)))
    return k_lo, spans, tuple(int(n) for n in k_hi - k_lo + 1)


def coarsen(
    fine: NDArray[np.bool_], origin: NDArray[np.float64], voxel: float, cell: float
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Cells of size ``cell`` on the world grid, occupied where any overlapping fine voxel is.

    A sparse ``fine`` (under ``_SPARSE`` of its voxels set) marks the cells of its set voxels
    directly when no voxel touches more than 2 cells per axis (the cell at least the voxel's size);
    otherwise range sums along each axis. Both give the same cells."""
    k_lo, spans, shape = _touched(fine.shape, origin, voxel, cell)
    if all(int(np.max(b - a, initial=0)) <= 1 for a, b in spans) and (
        np.count_nonzero(fine) < _SPARSE * fine.size
    ):
        out = np.zeros(shape, dtype=bool)
        i, j, k = _set_voxels(fine)
        for x in spans[0]:
            for y in spans[1]:
                for z in spans[2]:
                    out[x[i], y[j], z[k]] = True
        return out, k_lo
    grid: NDArray[Any] = fine
    for axis in range(3):
        first, last = spans[axis]
        c = np.arange(shape[axis])
        # Voxel i touches cells first[i] … last[i]; both rise with i, so a cell's voxels are a range.
        lo, end = np.searchsorted(last, c, side="left"), np.searchsorted(first, c, side="right")
        # 0/1 along an axis of < 32768 voxels: int16 sums, half the memory traffic.
        grid = _range_sums(grid, lo, np.maximum(lo, end), axis, np.int16) > 0
    return grid, k_lo


def _shares(
    fine: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    cell: float,
    grid_shape: tuple[int, ...],
) -> NDArray[np.float64]:
    """Share of the fine voxels whose centre lies in each cell (same cells as :func:`coarsen`).

    The voxels counted per cell are the set ones, or the unset ones subtracted from all when
    most are set; under ``_SPARSE`` of them counted one by one (``bincount``), else by range
    sums along each axis. The counts, and so the shares, are the same either way."""
    k_lo = np.floor(origin / cell + EPS).astype(np.int64)
    per_axis, indices = [], []
    for axis in range(3):
        centres = origin[axis] + (np.arange(fine.shape[axis]) + 0.5) * voxel
        index = np.floor(centres / cell).astype(np.int64) - k_lo[axis]
        c = np.arange(grid_shape[axis])
        lo, end = np.searchsorted(index, c, side="left"), np.searchsorted(index, c, side="right")
        per_axis.append((lo, end))
        indices.append(index)
    count = np.ones(grid_shape, dtype=np.int64)
    for axis, (lo, end) in enumerate(per_axis):
        count *= (end - lo).reshape([-1 if a == axis else 1 for a in range(3)])
    n_set = int(np.count_nonzero(fine))
    few = min(n_set, fine.size - n_set)
    if few < _SPARSE * fine.size:
        counted = _counts(fine if n_set == few else ~fine, indices, grid_shape)
        out: NDArray[Any] = counted if n_set == few else count - counted
    else:
        out = fine
        for axis, (lo, end) in enumerate(per_axis):
            out = _range_sums(out, lo, end, axis)
    return np.divide(out, count, out=np.zeros(out.shape), where=count > 0)


def crop(
    grids: tuple[NDArray[Any], ...],
    origin: NDArray[np.float64],
    voxel: float,
    region: tuple[ArrayLike, ArrayLike],
) -> tuple[tuple[NDArray[Any], ...], NDArray[np.float64]] | None:
    """The voxel grids cut to the box ``region`` [m] (views) and the new origin; None when it misses them."""
    shape = np.asarray(grids[0].shape)
    i0 = np.clip(np.floor((np.asarray(region[0], float) - origin) / voxel).astype(int), 0, shape)
    i1 = np.clip(np.ceil((np.asarray(region[1], float) - origin) / voxel).astype(int), 0, shape)
    if np.any(i1 <= i0):
        return None
    window = tuple(slice(a, b) for a, b in zip(i0, i1, strict=True))
    return tuple(g[window] for g in grids), origin + i0 * voxel


def region_mask(
    shape: tuple[int, ...], k_lo: NDArray[np.int64], cell: float, region: tuple[ArrayLike, ArrayLike]
) -> NDArray[np.bool_]:
    """(X, Y, Z) whether each cell of a grid starting at cell index ``k_lo`` overlaps the box ``region``."""
    lo = np.floor(np.asarray(region[0], dtype=float) / cell + EPS).astype(np.int64) - k_lo
    hi = np.floor(np.asarray(region[1], dtype=float) / cell - EPS).astype(np.int64) - k_lo
    axes = [(np.arange(n) >= lo[a]) & (np.arange(n) <= hi[a]) for a, n in enumerate(shape)]
    return axes[0][:, None, None] & axes[1][None, :, None] & axes[2][None, None, :]


def _planes(geometry: coal.CollisionGeometry) -> NDArray[np.float64]:
    """Half-spaces (P, 4) ``n·x + d ≤ 0`` (unit n) bounding a convex shape in its frame."""
    if isinstance(geometry, coal.Box):
        h = np.asarray(geometry.halfSide, dtype=float)
        n = np.vstack([np.eye(3), -np.eye(3)])
        return np.column_stack([n, -np.concatenate([h, h])])
    if isinstance(geometry, coal.ConvexBase):
        from scipy.spatial import ConvexHull

        points = np.asarray(geometry.points(), dtype=float) if callable(geometry.points) else geometry.points
        eq = ConvexHull(np.asarray(points, dtype=float)).equations
        # Coplanar triangles of one face repeat the same plane; one row each is enough.
        return np.unique(np.round(eq, 9), axis=0)
    raise GraspError(f"can't carve the swept volume of a {type(geometry).__name__} shape")


def _carve_arm(
    grid: NDArray[np.bool_],
    k_lo: NDArray[np.int64],
    cell: float,
    geometry: ArmGeometry,
    configurations: NDArray[np.float64],
    clearance: float,
) -> int:
    """Clear every cell within ``clearance`` [m] of an arm shape at any configuration; cells cleared."""
    planes = [_planes(g) for g in geometry.geometries]
    corners = []
    for g in geometry.geometries:
        g.computeLocalAABB()
        lo, hi = np.asarray(g.aabb_local.min_), np.asarray(g.aabb_local.max_)
        corners.append(
            np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        )
    half = 0.5 * cell
    before = int(np.count_nonzero(grid))
    if before == 0:
        return 0
    occupied = np.argwhere(grid)
    lo_cell, hi_cell = occupied.min(axis=0), occupied.max(axis=0) + 1  # the occupied cells' box
    T_all = geometry.placements(configurations).reshape(-1, len(planes), 4, 4)  # (K, S, 4, 4)
    box = np.asarray(corners)  # (S, 8, 3)
    world = np.einsum("ksij,scj->ksci", T_all[..., :3, :3], box) + T_all[..., None, :3, 3]
    # Every shape's cell window at once; only windows that reach an occupied cell are visited.
    a_all = np.maximum(np.floor((world.min(axis=2) - clearance) / cell).astype(np.int64) - k_lo, lo_cell)
    b_all = np.minimum(np.floor((world.max(axis=2) + clearance) / cell).astype(np.int64) - k_lo + 1, hi_cell)
    for k, si in np.argwhere(np.all(b_all > a_all, axis=-1)):
        a, b, T, P = a_all[k, si], b_all[k, si], T_all[k, si], planes[si]
        block = grid[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
        local = np.argwhere(block)
        if len(local) == 0:
            continue
        centres = (local + a + k_lo + 0.5) * cell
        n = P[:, :3] @ T[:3, :3].T  # plane normals in the world
        d = P[:, 3] - n @ T[:3, 3]
        # A cube's lowest n·x is at its centre minus half·|n|₁: the separating-plane test.
        gap = np.max(centres @ n.T + d - half * np.abs(n).sum(1), axis=1)
        hit = local[gap <= clearance]
        block[hit[:, 0], hit[:, 1], hit[:, 2]] = False
    return before - int(np.count_nonzero(grid))


def carve_spheres(
    grid: NDArray[np.bool_], k_lo: NDArray[np.int64], cell: float, spheres: Iterable[tuple[ArrayLike, float]]
) -> int:
    """Clear the cells whose centre lies in one of the (centre (3,) [m], radius [m]) spheres; how many."""
    carved = 0
    for centre, radius in spheres:
        c = np.asarray(centre, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise GraspError(f"a free sphere's centre must be 3 finite coordinates [m], got {c.tolist()!r}")
        r = checks.number(radius, "a free sphere's radius", GraspError, ge=0, unit="m")
        a = np.clip(np.floor((c - r) / cell).astype(np.int64) - k_lo, 0, grid.shape)
        b = np.clip(np.floor((c + r) / cell).astype(np.int64) - k_lo + 1, 0, grid.shape)
        if np.any(b <= a):
            continue
        block = grid[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
        idx = np.indices(block.shape).reshape(3, -1).T
        centres = (idx + a + k_lo + 0.5) * cell
        inside = np.sum((centres - c) ** 2, axis=1) <= r * r
        hit = idx[inside & block[idx[:, 0], idx[:, 1], idx[:, 2]]]
        block[hit[:, 0], hit[:, 1], hit[:, 2]] = False
        carved += len(hit)
    return carved


def occupied_cells(
    solid: NDArray[np.bool_],
    unknown: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    cell: float,
    views: HiddenSpace | None,
    *,
    clock: dict[str, float] | None = None,
) -> tuple[NDArray[np.bool_], NDArray[np.int64], int]:
    """(occupied cells, the grid's first cell index, occupied fine voxels): solid ∪ unknown
    (disjoint fine masks), the unknown only where hidden when ``views`` are given (see
    :func:`.obstacles.map_obstacles`). ``clock["hidden"]`` gets the time [s] the views took."""
    fine_count = int(np.count_nonzero(solid)) + int(np.count_nonzero(unknown))
    if views is None:
        grid, k_lo = coarsen(solid | unknown, origin, voxel, cell)
        return grid, k_lo, fine_count
    # Looked-at is decided per coarse cell: unknown cells outside every view are dropped.
    # A cell counts as hidden unknown space when most of its voxels are unknown and a camera
    # saw a surface in front of it; unknown space on rays that returned nothing, at a
    # frustum's edge or outside every view would wall in the arm for no reason.
    surface_cells, k_lo = coarsen(solid, origin, voxel, cell)
    unknown_cells = _shares(unknown, origin, voxel, cell, surface_cells.shape) >= 0.5
    ijk = np.argwhere(unknown_cells & ~surface_cells)
    t0 = time.perf_counter()
    open_ = ijk[~views.hidden((ijk + k_lo + 0.5) * cell, margin=0.5 * cell)]
    if clock is not None:
        clock["hidden"] = clock.get("hidden", 0.0) + time.perf_counter() - t0
    unknown_cells[open_[:, 0], open_[:, 1], open_[:, 2]] = False
    return surface_cells | unknown_cells, k_lo, fine_count


def carve_configurations(
    grid: NDArray[np.bool_],
    k_lo: NDArray[np.int64],
    cell: float,
    robot: RobotModel | ArmGeometry | None,
    free_configurations: ArrayLike,
    clearance: float,
) -> int:
    """Carve the arm at ``free_configurations`` (K, n) [rad] out of ``grid``; cells carved."""
    if robot is None:
        raise GraspError("free_configurations need the robot whose arm was there (robot=...)")
    geometry = robot if isinstance(robot, ArmGeometry) else ArmGeometry.from_robot(robot)
    q = np.asarray(free_configurations, dtype=float)
    n = geometry.robot.n_joints
    if q.ndim != 2 or q.shape[1] != n or not np.all(np.isfinite(q)):
        raise GraspError(f"free_configurations must be finite joint angles of shape (K, {n}), got {q.shape}")
    if not len(q):
        return 0
    # An arm that held still carves the same cells again: each configuration once.
    _, first = np.unique(q, axis=0, return_index=True)
    return _carve_arm(grid, k_lo, cell, geometry, q[np.sort(first)], clearance)
