"""What the arm must not touch: the fused map as cells, the table, boxes, a mesh (:class:`Obstacles`).

**The map as obstacles** (:func:`map_obstacles`). Solid voxels (observed, on or behind a measured
surface) and unknown voxels count as occupied (unknown space may hide anything; with ``views``
only where it is hidden behind a surface a camera saw); they are coarsened conservatively to
cubic cells of ``cell`` [m] aligned with the world grid (k·cell): a cell is occupied if any solid
voxel overlapping it is, or if most of it is hidden unknown space (:mod:`.cells`).
Then cells are carved free where the fingers must go (``free_spheres``: a cell whose centre lies
in a sphere) and where the arm itself was during the recording (``free_configurations``: the
arm's unobserved shadow would otherwise put the start in collision), and a table slab is added.
Space **outside the map bounds counts as free**: nothing was observed there, but the map bounds
are chosen around the workspace, and the table slab and arm joint limits bound the rest.

The occupied cells become one coal ``OcTree`` whose leaves are exactly the cells. Measured on
the kitchen sample map (2 cm cells, 78 k occupied): octree vs. the Panda's 16 convex shapes
≈ 45 µs per configuration (pinocchio ``computeCollisions``, stop at the first hit); the same
cells as 3.1 k boxes (z-runs merged) need a pair per box and shape: ≈ 2 ms, and 13 s to set up.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..robot import RobotModel
from ..robot.collision import ArmGeometry
from .cells import EPS, carve_configurations, carve_spheres, crop, occupied_cells, region_mask
from .poses import GraspError

if TYPE_CHECKING:
    import open3d as o3d

    from ..frontiers.geometry import Plane
    from ..mapping import TsdfMap
    from .views import HiddenSpace

__all__ = ["Obstacle", "Obstacles", "box_obstacles", "map_obstacles", "mesh_obstacles"]

_TABLE_MARGIN = 0.1  # [m] the table slab reaches past the map's footprint diagonal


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
        steps: where that time went [s]: ``cells`` (coarsening), ``hidden`` (which unknown space
            the views saw hidden), ``carve`` and ``octree`` (when built); empty when not built
            from a map.
    """

    parts: tuple[Obstacle, ...]
    cell: float = 0.0
    grid: NDArray[np.bool_] | None = None
    grid_origin: NDArray[np.int64] = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    steps: dict[str, float] = field(default_factory=dict)

    def __add__(self, other: Obstacles) -> Obstacles:
        """Both sets of parts (the map grid of ``self``, else of ``other``)."""
        keep = self if self.grid is not None else other
        return replace(
            keep,
            parts=self.parts + other.parts,
            counts=dict(keep.counts),
            seconds=self.seconds + other.seconds,
        )

    def occupied(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether world points (N, 3) [m] lie in an occupied map cell (False outside the grid or without one)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.zeros(len(p), dtype=bool)
        if self.grid is None:
            return out
        ijk = np.floor(p / self.cell + EPS).astype(np.int64) - self.grid_origin
        inside = np.all((ijk >= 0) & (ijk < np.asarray(self.grid.shape)), axis=1)
        i = ijk[inside]
        out[inside] = self.grid[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def carved(self, free_spheres: Iterable[tuple[ArrayLike, float]]) -> Obstacles:
        """The same obstacles with the map cells in ``free_spheres`` ((centre (3,), radius) [m]) cleared."""
        if self.grid is None:
            return self
        grid = self.grid.copy()
        n = carve_spheres(grid, self.grid_origin, self.cell, free_spheres)
        grid.setflags(write=False)
        tree = _octree(grid, self.grid_origin, self.cell)
        parts = tuple(p for p in self.parts if p.name != "the map")
        counts = {**self.counts, "carved_spheres": self.counts.get("carved_spheres", 0) + n}
        counts["occupied"] = int(np.count_nonzero(grid))
        return replace(self, parts=((tree,) if tree else ()) + parts, grid=grid, counts=counts)

    def split(self, free_spheres: Iterable[tuple[ArrayLike, float]]) -> tuple[Obstacles, Obstacles]:
        """(the whole map, the map with the cells in ``free_spheres`` cleared, as :meth:`carved`),
        with one octree per part: the whole map's cells are the carved map's octree and a small
        one of the cleared cells (both named "the map"), so a map built with ``octree=False``
        (:func:`map_obstacles`) gets its large octree once."""
        if self.grid is None:
            return self, self
        near = self.carved(free_spheres)
        assert near.grid is not None
        cleared = _octree(self.grid & ~near.grid, self.grid_origin, self.cell)
        others = tuple(p for p in self.parts if p.name != "the map")
        trees = tuple(p for p in near.parts if p.name == "the map") + ((cleared,) if cleared else ())
        return replace(self, parts=trees + others), near

    def cell_centres(self) -> NDArray[np.float64]:
        """(M, 3) centres of the occupied map cells [m] (empty without a map)."""
        if self.grid is None:
            return np.zeros((0, 3))
        return (np.argwhere(self.grid) + self.grid_origin + 0.5) * self.cell


def _octree(grid: NDArray[np.bool_], k_lo: NDArray[np.int64], cell: float) -> Obstacle | None:
    if not grid.any():
        return None
    centres = (np.argwhere(grid) + k_lo + 0.5) * cell
    tree = coal.makeOctree(centres, cell)
    tree.computeLocalAABB()
    return Obstacle("the map", tree, np.eye(4))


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
    octree: bool = True,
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
        octree: False leaves the map's cells out of ``parts`` (``grid`` only), for a caller that
            goes on with :meth:`Obstacles.split`, which makes the octrees.
    Raises:
        GraspError: a bad cell size, clearance, sphere or configuration array.
    """
    t0 = time.perf_counter()
    voxel = float(tsdf_map.voxel_size)
    if checks.number(cell, "obstacle cell", GraspError, unit="m") < voxel - 1e-12:
        raise GraspError(f"obstacle cell {cell} m must be at least the map's voxel size {voxel} m")
    checks.number(clearance, "carving clearance", GraspError, ge=0, unit="m")
    checks.number(table_thickness, "table thickness", GraspError, gt=0, unit="m")
    origin = np.asarray(tsdf_map.origin, dtype=float)
    solid, unknown = tsdf_map.solid, tsdf_map.unknown  # kept by the map as it changes
    if region is not None:  # cut first: the cells of the whole map cost more than the rest
        cropped = crop((solid, unknown), origin, voxel, region)
        if cropped is None:  # the region misses the map: only the table is left
            table_only, _ = _table_parts(tsdf_map, table, table_thickness, robot, free_configurations)
            return Obstacles(tuple(table_only), cell=cell, seconds=time.perf_counter() - t0)
        (solid, unknown), origin = cropped
    slab, under_map = _table_parts(tsdf_map, table, table_thickness, robot, free_configurations)
    if under_map:
        assert table is not None
        solid, unknown = _off_slab(table, table_thickness, origin, voxel, solid, unknown)
    steps: dict[str, float] = {}
    grid, k_lo, fine_count = occupied_cells(solid, unknown, origin, voxel, cell, views, clock=steps)
    steps["cells"] = time.perf_counter() - t0 - steps.get("hidden", 0.0)
    if region is not None:
        grid &= region_mask(grid.shape, k_lo, cell, region)  # the cells the crop cut through
    t1 = time.perf_counter()
    counts = {
        "fine_occupied": fine_count,
        **_carve(grid, k_lo, cell, free_spheres, robot, free_configurations, clearance),
    }
    steps["carve"] = time.perf_counter() - t1
    tree = _octree(grid, k_lo, cell) if octree else None
    steps.update({"octree": time.perf_counter() - t1 - steps["carve"]} if octree else {})
    parts = ([] if tree is None else [tree]) + slab
    grid.setflags(write=False)
    seconds = time.perf_counter() - t0
    return Obstacles(tuple(parts), cell, grid, k_lo, counts=counts, seconds=seconds, steps=steps)


def _carve(
    grid: NDArray[np.bool_],
    k_lo: NDArray[np.int64],
    cell: float,
    free_spheres: Iterable[tuple[ArrayLike, float]],
    robot: RobotModel | ArmGeometry | None,
    free_configurations: ArrayLike | None,
    clearance: float,
) -> dict[str, int]:
    """Carve ``grid`` in place (:func:`map_obstacles`' spheres and configurations); the counts."""
    counts = {"cells": int(np.count_nonzero(grid))}
    counts["carved_spheres"] = carve_spheres(grid, k_lo, cell, free_spheres)
    counts["carved_robot"] = (
        0
        if free_configurations is None
        else carve_configurations(grid, k_lo, cell, robot, free_configurations, clearance)
    )
    counts["occupied"] = int(np.count_nonzero(grid))
    return counts


def _table_parts(
    tsdf_map: TsdfMap,
    table: Plane | None,
    thickness: float,
    robot: RobotModel | ArmGeometry | None = None,
    configurations: ArrayLike | None = None,
) -> tuple[list[Obstacle], bool]:
    """The table slab under the map's footprint (cut back where the arm at ``configurations``
    stood in it: :func:`_clear_of_arm`), or nothing without a table; and whether it lies under
    the whole map."""
    if table is None:
        return [], False
    lo, hi = np.asarray(tsdf_map.bounds.lo, float), np.asarray(tsdf_map.bounds.hi, float)
    slab = [_table_part(table, lo, hi, thickness)]
    if configurations is None:
        return slab, True
    kept = _clear_of_arm(slab, tsdf_map, table, thickness, robot, configurations)
    return kept, kept is slab


def _off_slab(
    table: Plane,
    thickness: float,
    origin: NDArray[np.float64],
    voxel: float,
    solid: NDArray[np.bool_],
    unknown: NDArray[np.bool_],
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """``solid`` and ``unknown`` (nx, ny, nz) without the voxels the slab under the whole map holds
    (centres below the table plane by less than ``thickness`` [m] less half a voxel). Coarsened
    with them, the table's own top voxels (centres a millimetre or two below the plane) made the
    cells above the table occupied up to a cell higher, and a wrist passing 1 cm over the table met
    "the map" there (most of the kitchen's unplannable grasps of the low soap dispenser)."""
    n = np.asarray(table.normal, dtype=float)
    centre = [origin[a] + (np.arange(solid.shape[a]) + 0.5) * voxel for a in range(3)]
    # n·p + d ≤ 0, a sum of one term per axis
    xy = n[0] * centre[0][:, None] + n[1] * centre[1][None, :] + table.d
    z = n[2] * centre[2][None, None, :]
    inside = (z <= -xy[:, :, None]) & (z >= -xy[:, :, None] - (thickness - 0.5 * voxel))
    return solid & ~inside, unknown & ~inside


def _clear_of_arm(
    slab: list[Obstacle],
    tsdf_map: TsdfMap,
    table: Plane,
    thickness: float,
    robot: RobotModel | ArmGeometry | None,
    configurations: ArrayLike,
) -> list[Obstacle]:
    """The slab, or the slab under the table's seen surface only when the arm stood in it.

    The slab under the whole footprint assumes the table goes on under the robot, as a Panda's
    does; a robot beside the table (a PR2's shoulder hangs below the top's height behind its edge)
    was in that slab at configurations it really had, which proves the table ends before it. Then
    the slab covers only where the map saw the table's top (its points within two voxels of the
    plane, :data:`_TABLE_MARGIN` wider); if the arm still meets that, no slab."""
    if robot is None:
        return slab
    geometry = robot if isinstance(robot, ArmGeometry) else ArmGeometry.from_robot(robot)
    q = np.unique(np.asarray(configurations, dtype=float).reshape(-1, geometry.robot.n_joints), axis=0)
    if not len(q):
        return slab
    T_shapes = geometry.placements(q).reshape(-1, len(geometry.geometries), 4, 4)

    def meets(part: Obstacle) -> bool:
        T_part = coal.Transform3s(part.T_world_obstacle[:3, :3], part.T_world_obstacle[:3, 3])
        request, result = coal.CollisionRequest(), coal.CollisionResult()
        for T_k in T_shapes:
            for g, T in zip(geometry.geometries, T_k, strict=True):
                result.clear()
                if coal.collide(
                    g, coal.Transform3s(T[:3, :3], T[:3, 3]), part.geometry, T_part, request, result
                ):
                    return True
        return False

    if not any(meets(part) for part in slab):
        return slab
    points = tsdf_map.surface_points()
    top = points[np.abs(table.height(points)) <= 2.0 * tsdf_map.voxel_size]
    if not len(top):
        return []
    seen = _table_part(table, top.min(axis=0), top.max(axis=0), thickness, square=False)
    return [] if meets(seen) else [seen]


def _table_part(
    table: Plane, lo: NDArray[np.float64], hi: NDArray[np.float64], thickness: float, square: bool = True
) -> Obstacle:
    """A slab ``thickness`` [m] below the plane, wide enough to cover the box [lo, hi]'s footprint:
    a square of the box's diagonal, or (``square=False``) the box's own footprint, both
    :data:`_TABLE_MARGIN` wider (the plane's axes need not be the world's)."""
    n = np.asarray(table.normal, dtype=float)
    n = n / np.linalg.norm(n)
    centre = 0.5 * (lo + hi)
    on_plane = centre - (centre @ n + table.d) * n
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, n)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    T[:3, 3] = on_plane - 0.5 * thickness * n
    # Else the box's extent along the slab's axes (a cover, for a tilted plane).
    sides = np.full(2, float(np.linalg.norm(hi - lo))) if square else np.abs(T[:3, :2].T) @ (hi - lo)
    sides = sides + _TABLE_MARGIN
    return Obstacle("the table", coal.Box(float(sides[0]), float(sides[1]), thickness), T)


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
        loaded = o3d.io.read_triangle_mesh(path)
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
