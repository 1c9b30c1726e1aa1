"""Obstacles for the grasp (the fused map, the table, boxes, a mesh) and the arm's collision checker.

**The map as obstacles** (:func:`map_obstacles`). Solid voxels (observed, on or behind a measured
surface) and unknown voxels count as occupied (unknown space may hide anything; with ``views``
only where it is hidden behind a surface a camera saw); they are coarsened conservatively to
cubic cells of ``cell`` [m] aligned with the world grid (k·cell): a cell is occupied if any solid
voxel overlapping it is, or if most of it is hidden unknown space.
Then cells are carved free where the fingers must go (``free_spheres``: a cell whose centre lies
in a sphere) and where the arm itself was during the recording (``free_configurations``: the
arm's unobserved shadow would otherwise put the start in collision), and a table slab is added.
Space **outside the map bounds counts as free**: nothing was observed there, but the map bounds
are chosen around the workspace, and the table slab and arm joint limits bound the rest.

The occupied cells become one coal ``OcTree`` whose leaves are exactly the cells. Measured on
the kitchen sample map (2 cm cells, 78 k occupied): octree vs. the Panda's 16 convex shapes
≈ 45 µs per configuration (pinocchio ``computeCollisions``, stop at the first hit); the same
cells as 3.1 k boxes (z-runs merged) need a pair per box and shape: ≈ 2 ms, and 13 s to set up.

**The checker** (:class:`CollisionChecker`) puts the arm's shapes and the obstacles in one
pinocchio ``GeometryModel`` (arm shape × obstacle pairs) so forward kinematics, placements and
every coal query run in C++. ``padding`` [m] is coal's security margin: closer than that counts
as a collision. Self-collision is not checked (the arm's own joint limits keep the Panda from
folding into itself in most of its range; a grasp path is short).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..robot import RobotModel
from ..robot.collision import ArmGeometry
from .poses import GraspError

if TYPE_CHECKING:
    import open3d as o3d

    from ..frontiers.geometry import Plane
    from ..mapping import TsdfMap
    from ..session import Intrinsics

__all__ = [
    "CameraViews",
    "CollisionChecker",
    "HiddenSpace",
    "Obstacle",
    "Obstacles",
    "PathContact",
    "box_obstacles",
    "map_obstacles",
    "mesh_obstacles",
    "trajectory_contacts",
]

_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One obstacle for coal.

    Attributes:
        name: what it is called in messages: ``"the map"``, ``"the table"``, ``"box 0"``, ``"the mesh"``.
        geometry: a coal geometry (OcTree, Box, BVHModel …) in its own frame.
        T_world_obstacle: (4, 4) pose of that frame in the world [m].
    """

    name: str
    geometry: coal.CollisionGeometry
    T_world_obstacle: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Everything the arm must not touch.

    Attributes:
        parts: the obstacles; empty means nothing to hit.
        cell: size of the map cells [m]; 0 when no map is involved.
        grid: (X, Y, Z) bool occupancy of the map cells (after carving), or None without a map.
        grid_origin: (3,) integer index of cell ``grid[0, 0, 0]`` on the world grid: that cell spans
            ``[k·cell, (k+1)·cell)`` per axis.
        counts: numbers of the build: ``fine_occupied`` voxels, ``cells`` occupied after
            coarsening, ``carved_spheres``, ``carved_robot``, ``occupied`` at the end.
        seconds: time to build [s].
    """

    parts: tuple[Obstacle, ...]
    cell: float = 0.0
    grid: NDArray[np.bool_] | None = None
    grid_origin: NDArray[np.int64] = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def __add__(self, other: Obstacles) -> Obstacles:
        """Both sets of parts (the map grid of ``self``, else of ``other``)."""
        keep = self if self.grid is not None else other
        return Obstacles(
            self.parts + other.parts,
            keep.cell,
            keep.grid,
            keep.grid_origin,
            dict(keep.counts),
            self.seconds + other.seconds,
        )

    def occupied(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether world points (N, 3) [m] lie in an occupied map cell (False outside the grid or without one)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.zeros(len(p), dtype=bool)
        if self.grid is None:
            return out
        ijk = np.floor(p / self.cell + _EPS).astype(np.int64) - self.grid_origin
        inside = np.all((ijk >= 0) & (ijk < np.asarray(self.grid.shape)), axis=1)
        i = ijk[inside]
        out[inside] = self.grid[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def carved(self, free_spheres: Iterable[tuple[ArrayLike, float]]) -> Obstacles:
        """The same obstacles with the map cells in ``free_spheres`` ((centre (3,), radius) [m]) cleared."""
        if self.grid is None:
            return self
        grid = self.grid.copy()
        n = _carve_spheres(grid, self.grid_origin, self.cell, free_spheres)
        grid.setflags(write=False)
        tree = _octree(grid, self.grid_origin, self.cell)
        parts = tuple(p for p in self.parts if p.name != "the map")
        counts = {**self.counts, "carved_spheres": self.counts.get("carved_spheres", 0) + n}
        counts["occupied"] = int(np.count_nonzero(grid))
        return Obstacles(
            ((tree,) if tree else ()) + parts, self.cell, grid, self.grid_origin, counts, self.seconds
        )

    def cell_centres(self) -> NDArray[np.float64]:
        """(M, 3) centres of the occupied map cells [m] (empty without a map)."""
        if self.grid is None:
            return np.zeros((0, 3))
        return (np.argwhere(self.grid) + self.grid_origin + 0.5) * self.cell


# ------------------------------------------------------------------------------ building


def _transform(T: NDArray[np.float64]) -> coal.Transform3s:
    return coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def _range_sums(
    values: NDArray[Any], lo: NDArray[np.int64], hi: NDArray[np.int64], axis: int, dtype: type = np.int32
) -> NDArray[Any]:
    """Sums of ``values`` along ``axis`` over the index ranges [lo[c], hi[c]) (empty ranges sum
    to 0), accumulated in ``dtype`` (it must hold the sum over the whole axis)."""
    s = np.cumsum(values, axis=axis, dtype=dtype)
    pad = [(0, 0)] * values.ndim
    pad[axis] = (1, 0)
    s = np.pad(s, pad)
    return np.take(s, hi, axis=axis) - np.take(s, lo, axis=axis)


def _coarsen(
    fine: NDArray[np.bool_], origin: NDArray[np.float64], voxel: float, cell: float
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Cells of size ``cell`` on the world grid, occupied where any overlapping fine voxel is."""
    k_lo = np.floor(origin / cell + _EPS).astype(np.int64)
    hi = origin + np.asarray(fine.shape) * voxel
    k_hi = np.floor(hi / cell - _EPS).astype(np.int64)
    grid: NDArray[Any] = fine
    for axis in range(3):
        i = np.arange(fine.shape[axis])
        first = np.floor((origin[axis] + i * voxel) / cell + _EPS).astype(np.int64) - k_lo[axis]
        last = np.floor((origin[axis] + (i + 1) * voxel) / cell - _EPS).astype(np.int64) - k_lo[axis]
        last = np.maximum(first, last)
        c = np.arange(int(k_hi[axis] - k_lo[axis] + 1))
        # Voxel i touches cells first[i] … last[i]; both rise with i, so a cell's voxels are a range.
        lo, end = np.searchsorted(last, c, side="left"), np.searchsorted(first, c, side="right")
        # 0/1 along an axis of < 32768 voxels: int16 sums, half the memory traffic.
        grid = _range_sums(grid, lo, np.maximum(lo, end), axis, np.int16) > 0
    return grid, k_lo


def _share(
    fine: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    cell: float,
    grid_shape: tuple[int, ...],
) -> NDArray[np.float64]:
    """Share of the fine voxels whose centre lies in each cell (same cells as :func:`_coarsen`)."""
    k_lo = np.floor(origin / cell + _EPS).astype(np.int64)
    out: NDArray[Any] = fine
    per_axis = []
    for axis in range(3):
        centres = origin[axis] + (np.arange(fine.shape[axis]) + 0.5) * voxel
        index = np.floor(centres / cell).astype(np.int64) - k_lo[axis]
        c = np.arange(grid_shape[axis])
        lo, end = np.searchsorted(index, c, side="left"), np.searchsorted(index, c, side="right")
        out = _range_sums(out, lo, end, axis)
        per_axis.append(end - lo)
    count = per_axis[0][:, None, None] * per_axis[1][None, :, None] * per_axis[2][None, None, :]
    return np.divide(out, count, out=np.zeros(out.shape), where=count > 0)


def _crop(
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


def _region_mask(
    shape: tuple[int, ...], k_lo: NDArray[np.int64], cell: float, region: tuple[ArrayLike, ArrayLike]
) -> NDArray[np.bool_]:
    """(X, Y, Z) whether each cell of a grid starting at cell index ``k_lo`` overlaps the box ``region``."""
    lo = np.floor(np.asarray(region[0], dtype=float) / cell + _EPS).astype(np.int64) - k_lo
    hi = np.floor(np.asarray(region[1], dtype=float) / cell - _EPS).astype(np.int64) - k_lo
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


def _carve_robot(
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


def _table_part(table: Plane, lo: NDArray[np.float64], hi: NDArray[np.float64], thickness: float) -> Obstacle:
    """A slab ``thickness`` [m] below the plane, wide enough to cover the box [lo, hi]'s footprint."""
    n = np.asarray(table.normal, dtype=float)
    n = n / np.linalg.norm(n)
    centre = 0.5 * (lo + hi)
    on_plane = centre - (centre @ n + table.d) * n
    side = float(np.linalg.norm(hi - lo)) + 0.1
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, n)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    T[:3, 3] = on_plane - 0.5 * thickness * n
    return Obstacle("the table", coal.Box(side, side, thickness), T)


def _carve_spheres(
    grid: NDArray[np.bool_], k_lo: NDArray[np.int64], cell: float, spheres: Iterable[tuple[ArrayLike, float]]
) -> int:
    """Clear the cells whose centre lies in one of the (centre (3,) [m], radius [m]) spheres; how many."""
    carved = 0
    for centre, radius in spheres:
        c = np.asarray(centre, dtype=float)
        r = float(radius)
        if c.shape != (3,) or not np.all(np.isfinite(c)) or not (math.isfinite(r) and r >= 0):
            raise GraspError(
                f"a free sphere needs a centre (3,) [m] and a radius ≥ 0 [m], got {centre}, {radius}"
            )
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


def _octree(grid: NDArray[np.bool_], k_lo: NDArray[np.int64], cell: float) -> Obstacle | None:
    if not grid.any():
        return None
    centres = (np.argwhere(grid) + k_lo + 0.5) * cell
    tree = coal.makeOctree(centres, cell)
    tree.computeLocalAABB()
    return Obstacle("the map", tree, np.eye(4))


class HiddenSpace(Protocol):
    """What tells hidden unknown space from space no camera looked into: :class:`CameraViews`
    (cameras and the surface they saw) or a :class:`~occlugrasp_cli.mapping.ShadowMap`."""

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] lie more than ``margin`` [m] behind a surface a camera saw."""
        ...


@dataclass(frozen=True)
class CameraViews:
    """The cameras a map was fused from and the surface they saw, to tell hidden space from space
    no camera looked into.

    Attributes:
        T_world_camera: (F, 4, 4) camera poses [m].
        intrinsics: their intrinsics.
        surface: the fused surface (an open3d TriangleMesh, e.g. ``TsdfMap.mesh()``).
        near: range [m] under which the camera sees nothing.
    """

    T_world_camera: NDArray[np.float64]
    intrinsics: Intrinsics
    surface: o3d.geometry.TriangleMesh
    near: float = 0.1

    @classmethod
    def spread(
        cls,
        T_world_camera: ArrayLike,
        intrinsics: Intrinsics,
        surface: o3d.geometry.TriangleMesh,
        most: int = 60,
    ) -> CameraViews:
        """At most ``most`` of the cameras, evenly spread over the recording (plenty to tell what
        was hidden; every camera costs a ray per unknown cell)."""
        T = np.asarray(T_world_camera, dtype=float).reshape(-1, 4, 4)
        keep = np.unique(np.linspace(0, len(T) - 1, min(len(T), most)).astype(int))
        return cls(T[keep], intrinsics, surface)

    @functools.cached_property
    def _scene(self) -> o3d.t.geometry.RaycastingScene:
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        if len(self.surface.triangles):
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.surface))
        return scene

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] some camera looked toward and saw a surface in front of (by
        more than ``margin`` [m]): occlusion shadows and the insides of objects. Points on rays
        that returned nothing (beyond the range, into the open) and points outside every view
        are not hidden: nothing was seen in front of them."""
        import open3d as o3d

        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        hidden = np.zeros(len(p), dtype=bool)
        intr = self.intrinsics
        for T in np.asarray(self.T_world_camera, dtype=np.float32).reshape(-1, 4, 4):
            # Camera-frame coordinates of every point (float32: the cells number up to a million).
            # (p - t) @ R written out: a BLAS product this skinny pays for its thread pool.
            d = p - T[:3, 3]
            c = d[:, :1] * T[0, :3] + d[:, 1:2] * T[1, :3] + d[:, 2:3] * T[2, :3]
            z = c[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = c[:, 0] / z * intr.fx + intr.cx
                v = c[:, 1] / z * intr.fy + intr.cy
            ok = (
                (z > self.near)
                & (u >= -0.5)
                & (u <= intr.width - 0.5)
                & (v >= -0.5)
                & (v <= intr.height - 0.5)
            )
            ok &= ~hidden
            idx = np.flatnonzero(ok)
            if not len(idx):
                continue
            d = p[idx] - T[:3, 3]
            dist = np.linalg.norm(d, axis=1)
            rays = np.hstack([np.broadcast_to(T[:3, 3], d.shape), d / dist[:, None]])
            t_hit = self._scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))["t_hit"].numpy()
            hidden[idx[t_hit < dist - margin]] = True
        return hidden


def map_obstacles(
    tsdf_map: TsdfMap,
    *,
    free_spheres: Iterable[tuple[ArrayLike, float]] = (),
    free_configurations: ArrayLike | None = None,
    robot: RobotModel | ArmGeometry | None = None,
    table: Plane | None = None,
    cell: float = 0.02,
    clearance: float = 0.015,
    table_thickness: float = 0.05,
    views: HiddenSpace | None = None,
    region: tuple[ArrayLike, ArrayLike] | None = None,
) -> Obstacles:
    """The fused map as obstacles: solid (on or behind a measured surface) ∪ unknown, coarsened,
    carved, plus the table.

    Args:
        tsdf_map: the fused map.
        free_spheres: (centre (3,) [m], radius [m]) pairs carved free, e.g. the handle's
            neighbourhood the fingers enter; a cell is carved when its centre is inside.
        free_configurations: (K, n) joint angles [rad] where the arm was (the session's joints);
            every cell within ``clearance`` of the arm's shapes there is carved free.
        robot: the arm for ``free_configurations`` (a RobotModel gets its default ArmGeometry).
        table: the table plane (n up); a slab ``table_thickness`` [m] below it is added.
        cell: cell size [m], at least the map's voxel size.
        clearance: distance [m] around the arm carved at ``free_configurations``; keep it above
            the checker's ``padding`` or the recorded configurations come out in collision.
        table_thickness: slab thickness [m].
        views: what saw the map being built (:class:`HiddenSpace`: the cameras and the surface
            they saw, or a shadow map fused beside it). With them, unknown space
            counts as occupied only where it is hidden: behind a surface some camera saw
            (occlusion shadows, the insides of objects). Unknown space no camera looked into
            (around and behind the arm, rays that returned nothing) is taken as free, as space
            outside the map is; without ``views`` every unknown voxel is occupied.
        region: (lo (3,), hi (3,)) [m]: only map cells overlapping this box count (the rest is
            left free), for checks of motions known to stay inside it; the hidden-space test,
            the costly part, then runs on those cells only.
    Raises:
        GraspError: a bad cell size, clearance, sphere or configuration array.
    """
    t0 = time.perf_counter()
    voxel = float(tsdf_map.voxel_size)
    if not (math.isfinite(cell) and cell >= voxel - 1e-12):
        raise GraspError(f"obstacle cell {cell} m must be at least the map's voxel size {voxel} m")
    if not (math.isfinite(clearance) and clearance >= 0):
        raise GraspError(f"carving clearance must be a distance ≥ 0 [m], got {clearance}")
    if not (math.isfinite(table_thickness) and table_thickness > 0):
        raise GraspError(f"table thickness must be positive [m], got {table_thickness}")
    origin = np.asarray(tsdf_map.origin, dtype=float)
    solid, unknown = tsdf_map.solid, tsdf_map.unknown  # kept by the map as it changes
    if region is not None:  # cut first: the cells of the whole map cost more than the rest
        cropped = _crop((solid, unknown), origin, voxel, region)
        if cropped is None:  # the region misses the map: only the table is left
            parts = tuple(_table_parts(tsdf_map, table, table_thickness))
            return Obstacles(parts, cell, None, np.zeros(3, dtype=np.int64), {}, time.perf_counter() - t0)
        (solid, unknown), origin = cropped
    grid, k_lo, fine_count = _occupied_cells(solid, unknown, origin, voxel, cell, views)
    if region is not None:
        grid &= _region_mask(grid.shape, k_lo, cell, region)  # the cells the crop cut through
    counts = {"fine_occupied": fine_count, "cells": int(np.count_nonzero(grid))}
    counts["carved_spheres"] = _carve_spheres(grid, k_lo, cell, free_spheres)
    counts["carved_robot"] = (
        0
        if free_configurations is None
        else _carve_configurations(grid, k_lo, cell, robot, free_configurations, clearance)
    )
    counts["occupied"] = int(np.count_nonzero(grid))
    tree = _octree(grid, k_lo, cell)
    parts = ([] if tree is None else [tree]) + _table_parts(tsdf_map, table, table_thickness)
    grid.setflags(write=False)
    return Obstacles(tuple(parts), cell, grid, k_lo, counts, time.perf_counter() - t0)


def _occupied_cells(
    solid: NDArray[np.bool_],
    unknown: NDArray[np.bool_],
    origin: NDArray[np.float64],
    voxel: float,
    cell: float,
    views: HiddenSpace | None,
) -> tuple[NDArray[np.bool_], NDArray[np.int64], int]:
    """(occupied cells, the grid's first cell index, occupied fine voxels): solid ∪ unknown
    (disjoint fine masks), the unknown only where hidden when ``views`` are given (see
    :func:`map_obstacles`)."""
    fine_count = int(np.count_nonzero(solid)) + int(np.count_nonzero(unknown))
    if views is None:
        grid, k_lo = _coarsen(solid | unknown, origin, voxel, cell)
        return grid, k_lo, fine_count
    # Looked-at is decided per coarse cell: unknown cells outside every view are dropped.
    # A cell counts as hidden unknown space when most of its voxels are unknown and a camera
    # saw a surface in front of it; unknown space on rays that returned nothing, at a
    # frustum's edge or outside every view would wall in the arm for no reason.
    surface_cells, k_lo = _coarsen(solid, origin, voxel, cell)
    unknown_cells = _share(unknown, origin, voxel, cell, surface_cells.shape) >= 0.5
    ijk = np.argwhere(unknown_cells & ~surface_cells)
    open_ = ijk[~views.hidden((ijk + k_lo + 0.5) * cell, margin=0.5 * cell)]
    unknown_cells[open_[:, 0], open_[:, 1], open_[:, 2]] = False
    return surface_cells | unknown_cells, k_lo, fine_count


def _carve_configurations(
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
    return _carve_robot(grid, k_lo, cell, geometry, q, clearance) if len(q) else 0


def _table_parts(tsdf_map: TsdfMap, table: Plane | None, thickness: float) -> list[Obstacle]:
    """The table slab under the map's footprint, or nothing without a table."""
    if table is None:
        return []
    lo, hi = np.asarray(tsdf_map.bounds.lo, float), np.asarray(tsdf_map.bounds.hi, float)
    return [_table_part(table, lo, hi, thickness)]


def box_obstacles(boxes: Iterable[tuple[ArrayLike, ArrayLike]]) -> Obstacles:
    """Boxes as obstacles: (T_world_box (4, 4) or centre (3,) [m], full size (3,) [m]) pairs, named box 0, 1, …"""
    parts = []
    for i, (pose, size) in enumerate(boxes):
        p = np.asarray(pose, dtype=float)
        s = np.asarray(size, dtype=float)
        if p.shape == (3,):
            T = np.eye(4)
            T[:3, 3] = p
        elif p.shape == (4, 4):
            T = p.copy()
        else:
            raise GraspError(
                f"box {i}: pose must be a centre (3,) or a transform (4, 4), got shape {p.shape}"
            )
        if s.shape != (3,) or not np.all(s > 0):
            raise GraspError(f"box {i}: size must be 3 positive lengths [m], got {s.tolist()}")
        parts.append(Obstacle(f"box {i}", coal.Box(*s), T))
    return Obstacles(tuple(parts))


def mesh_obstacles(
    mesh: o3d.geometry.TriangleMesh | str | Path | tuple[ArrayLike, ArrayLike], name: str = "the mesh"
) -> Obstacles:
    """A triangle mesh as an obstacle (a coal BVHModel): an open3d mesh, a .ply path or (vertices, triangles).

    Only the surface counts: a shape entirely inside a closed mesh does not touch it. Checking a
    path densely from a free start catches the crossing of the surface anyway.

    Raises:
        GraspError: the file can't be read or the mesh has no triangles.
    """
    if isinstance(mesh, (str, Path)):
        import open3d as o3d

        path = Path(mesh)
        if not path.is_file():
            raise GraspError(f"mesh file {path} does not exist")
        loaded = o3d.io.read_triangle_mesh(str(path))
        vertices, triangles = np.asarray(loaded.vertices), np.asarray(loaded.triangles)
    elif isinstance(mesh, tuple):
        vertices, triangles = np.asarray(mesh[0], dtype=float), np.asarray(mesh[1])
    else:
        vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    vertices = np.ascontiguousarray(vertices, dtype=float)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise GraspError(
            f"a mesh needs vertices (V, 3) and triangles (F, 3), got {vertices.shape}, {triangles.shape}"
        )
    if len(triangles) == 0:
        raise GraspError("the mesh has no triangles")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise GraspError(f"mesh triangles index vertices outside 0 … {len(vertices) - 1}")
    model = coal.BVHModelOBBRSS()
    model.beginModel(len(triangles), len(vertices))
    model.addVertices(vertices)
    model.addTriangles(triangles)
    model.endModel()
    model.computeLocalAABB()
    return Obstacles((Obstacle(name, model, np.eye(4)),))


# ------------------------------------------------------------------------------ checking


class PathContact(NamedTuple):
    """A colliding sample of a path: ``segment`` index k (between waypoints k and k+1), ``s`` in [0, 1]
    along it, the joints ``q`` (n,) [rad] and ``what`` was hit (a :meth:`CollisionChecker.first_contact` message)."""

    segment: int
    s: float
    q: NDArray[np.float64]
    what: str


def _steps(q0: NDArray[np.float64], q1: NDArray[np.float64], resolution: float) -> int:
    return max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / resolution - 1e-9))


def _bisection_order(k: int) -> list[int]:
    """Indices 1 … k−1 in coarse-to-fine order (midpoints first): a collision is usually found early."""
    order: list[int] = []
    seen = {0, k}
    queue = [(0, k)]
    while queue:
        nxt = []
        for a, b in queue:
            if b - a < 2:
                continue
            m = (a + b) // 2
            if m not in seen:
                seen.add(m)
                order.append(m)
            nxt += [(a, m), (m, b)]
        queue = nxt
    return order


class CollisionChecker:
    """Whether the arm at joints q touches the obstacles (closer than ``padding``), counting calls.

    Args:
        robot: the arm.
        geometry: its collision shapes; None builds :meth:`ArmGeometry.from_robot` (moving links).
        obstacles: what it must not touch.
        padding: coal security margin [m]: shapes closer than this count as touching.

    Attributes:
        checks: configurations checked so far (every :meth:`is_free`, also inside segments).
    """

    def __init__(
        self,
        robot: RobotModel,
        geometry: ArmGeometry | None,
        obstacles: Obstacles,
        *,
        padding: float = 0.01,
    ) -> None:
        if not (math.isfinite(padding) and padding >= 0):
            raise GraspError(f"collision padding must be a distance ≥ 0 [m], got {padding}")
        geometry = geometry if geometry is not None else ArmGeometry.from_robot(robot)
        if geometry.robot.joint_names != robot.joint_names:
            raise GraspError("the arm geometry was built for another robot's joints")
        self.robot = robot
        self.geometry = geometry
        self.obstacles = obstacles
        self.padding = float(padding)
        self.checks = 0
        self._model = robot.pin_model
        self._data = self._model.createData()
        # The shapes hang on frames of the geometry's robot; a camera frame added later is
        # appended, so link frame ids are the same in ``robot.pin_model``.
        gmodel = pin.GeometryModel(geometry.geometry_model)
        n_arm = len(geometry)
        self._obstacle_names: list[str] = []
        for part in obstacles.parts:
            T = part.T_world_obstacle
            placement = pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))
            gid = gmodel.addGeometryObject(pin.GeometryObject(part.name, 0, 0, placement, part.geometry))
            self._obstacle_names.append(part.name)
            for i in range(n_arm):
                gmodel.addCollisionPair(pin.CollisionPair(i, gid))
        self._gmodel = gmodel
        self._gdata = gmodel.createData()
        for request in self._gdata.collisionRequests:
            request.security_margin = self.padding
            request.num_max_contacts = 1
        self._pairs = [(int(p.first), int(p.second)) for p in gmodel.collisionPairs]
        self._static_q = np.zeros(robot.n_joints)

    def __repr__(self) -> str:
        return (
            f"CollisionChecker(robot={self.robot.name!r}, shapes={len(self.geometry)}, "
            f"obstacles={[p.name for p in self.obstacles.parts]}, padding={self.padding})"
        )

    def _pin_q(self, q: ArrayLike) -> NDArray[np.float64]:
        angles = np.asarray(q, dtype=float)
        if angles.shape != (self.robot.n_joints,):
            raise GraspError(
                f"expected joint angles of shape ({self.robot.n_joints},), got shape {angles.shape}"
            )
        return self.robot.to_pin_q(angles)

    def is_free(self, q: ArrayLike) -> bool:
        """True when no arm shape is within ``padding`` of an obstacle at joints q (n,) [rad]."""
        self.checks += 1
        if not self._pairs:
            return True
        hit = pin.computeCollisions(self._model, self._data, self._gmodel, self._gdata, self._pin_q(q), True)
        return not hit

    def first_contact(self, q: ArrayLike) -> str | None:
        """What the arm touches at q (n,) [rad], e.g. ``"panda_link5 hits the map at (0.61, 0.02, 0.33)"``; None if free."""
        self.checks += 1
        if not self._pairs:
            return None
        if not pin.computeCollisions(
            self._model, self._data, self._gmodel, self._gdata, self._pin_q(q), False
        ):
            return None
        for k, (i, j) in enumerate(self._pairs):
            result = self._gdata.collisionResults[k]
            if result.isCollision():
                link = self.geometry.links[i]
                what = self._gmodel.geometryObjects[j].name
                pos = self._contact_point(k, i, j)
                if pos is None:
                    return f"{link} hits {what}"
                x, y, z = pos
                return f"{link} hits {what} at ({x:.3f}, {y:.3f}, {z:.3f})"
        return "a collision"  # pragma: no cover - computeCollisions said so but no pair has it

    def _contact_point(self, k: int, i: int, j: int) -> NDArray[np.float64] | None:
        """A world point of the contact of pair k (arm shape i, obstacle j), after a collision query."""
        result = self._gdata.collisionResults[k]
        if result.numContacts() > 0:
            pos = np.asarray(result.getContact(0).pos, dtype=float)
            if np.all(np.isfinite(pos)):
                return pos
        # pinocchio leaves NaN positions for some pairs (octrees within the margin): ask coal directly.
        objects = self._gmodel.geometryObjects
        request = coal.CollisionRequest()
        request.security_margin = self.padding
        res = coal.CollisionResult()
        T_i, T_j = self._gdata.oMg[i], self._gdata.oMg[j]
        coal.collide(
            objects[i].geometry,
            coal.Transform3s(T_i.rotation, T_i.translation),
            objects[j].geometry,
            coal.Transform3s(T_j.rotation, T_j.translation),
            request,
            res,
        )
        if res.isCollision():
            contact = res.getContact(0)
            for pos in (
                np.asarray(contact.pos, dtype=float),
                np.asarray(contact.getNearestPoint2(), dtype=float),
            ):
                if np.all(np.isfinite(pos)):
                    return pos
        return None

    def distance(self, q: ArrayLike) -> float:
        """Smallest distance [m] between an arm shape and an obstacle at q (n,) [rad]; inf without obstacles.

        Negative (or 0) when touching; padding is not subtracted.
        """
        self.checks += 1
        if not self._pairs:
            return math.inf
        pin.computeDistances(self._model, self._data, self._gmodel, self._gdata, self._pin_q(q))
        return float(min(r.min_distance for r in self._gdata.distanceResults))

    def segment_is_free(self, q0: ArrayLike, q1: ArrayLike, resolution: float = 0.02) -> bool:
        """Whether the straight joint-space segment q0 → q1 is free, checked every ``resolution`` [rad].

        Both ends are checked; intermediate states are at most ``resolution`` apart in every
        joint, visited midpoints first.
        """
        a, b = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
        if not (resolution > 0 and math.isfinite(resolution)):
            raise GraspError(f"check resolution must be a positive angle [rad], got {resolution}")
        if not self.is_free(a) or not self.is_free(b):
            return False
        k = _steps(a, b, resolution)
        return all(self.is_free(a + (i / k) * (b - a)) for i in _bisection_order(k))

    def reset_count(self) -> None:
        """Set :attr:`checks` back to 0."""
        self.checks = 0


def trajectory_contacts(
    checker: CollisionChecker, path: ArrayLike, resolution: float = 0.02, *, limit: int | None = None
) -> list[PathContact]:
    """Every colliding sample of a joint path (K, n) [rad], sampled every ``resolution`` [rad] per segment.

    Samples are the waypoints and the points between them at most ``resolution`` apart in every
    joint; ``limit`` stops after that many contacts. Empty when the whole path is free.
    """
    q = np.asarray(path, dtype=float)
    if q.ndim != 2 or q.shape[1] != checker.robot.n_joints or len(q) == 0:
        raise GraspError(f"a path must be joint angles of shape (K, {checker.robot.n_joints}), got {q.shape}")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise GraspError(f"check resolution must be a positive angle [rad], got {resolution}")
    out: list[PathContact] = []
    samples: list[tuple[int, float, NDArray[np.float64]]] = [(0, 0.0, q[0])]
    for k in range(len(q) - 1):
        steps = _steps(q[k], q[k + 1], resolution)
        samples += [(k, i / steps, q[k] + (i / steps) * (q[k + 1] - q[k])) for i in range(1, steps + 1)]
    for segment, s, config in samples:
        what = checker.first_contact(config)
        if what is not None:
            out.append(PathContact(segment, s, config.copy(), what))
            if limit is not None and len(out) >= limit:
                break
    return out
