"""Alg. 1 of the paper: frontiers and occluded regions from the fused map.

Surface points → the table (RANSAC plane, normal up) → points above it → Euclidean clusters →
(a cluster its box does not model — hollow, or with its front face in mid-air, as a shelf — is
split into parts that it does, :mod:`.segmentation`) → one oriented box per cluster or part → the
box face toward the camera is the **frontier** → the unknown voxels in that face's shadow (the
pyramid from the camera through the face's corners, behind the face, above the table, in the map,
outside the box itself; for a split cluster the union over its parts) → their mean and
covariance: the **occluded region**, one per cluster. Regions are sorted by covariance trace,
largest first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from ..errors import OcclugraspError
from ..geometry import voxel_filter
from ..mapping import TsdfMap
from .geometry import BOX_METHODS, OrientedBox, Plane, fit_box, fit_plane, front_face
from .segmentation import Occluder, SplitOptions, split_cluster

__all__ = [
    "Frontier",
    "FrontierError",
    "FrontierOptions",
    "FrontierSet",
    "Region",
    "extract_regions",
    "find_occluders",
    "frontier_set_to_dict",
]


_UP = np.array([0.0, 0.0, 1.0])


class FrontierError(OcclugraspError):
    """The camera position is unusable for extraction (inside an object, outside the map)."""


@dataclass(frozen=True)
class FrontierOptions:
    """Alg. 1 parameters (lengths [m]); defaults follow the original system where it had one.

    ``regions`` M kept (the paper used 2); ``cell`` the voxel filter for plane fit and clustering;
    ``table_threshold`` RANSAC inlier distance; ``cluster_tolerance`` and ``min_cluster_points``
    the Euclidean clustering; ``min_cluster_height`` drops clusters whose centroid is lower above the
    table; ``min_region_height`` keeps occluded voxels at least this high above the table;
    ``region_cell`` the sampling of unknown voxels; ``min_region_voxels`` drops tinier regions.
    With ``split_clusters``, a cluster is one occluder only when its box is solid (at most
    ``max_free_fraction`` of its inside observed free) and its face toward the camera observed (at
    least ``min_face_support`` of it within 2 cm of the cluster's points); else it is split into
    parts that are (:mod:`.segmentation`: up to ``max_planes`` planes of ``min_plane_points``
    inliers within ``plane_threshold`` peeled, the pieces merged back while their box stays solid
    and observed), and the parts whose face is still not observed are dropped (an open structure's
    rims, a face in mid-air).
    """

    regions: int = 2
    cell: float = 0.01
    table_threshold: float = 0.02
    table_max_tilt_deg: float = 10.0
    cluster_tolerance: float = 0.02
    min_cluster_points: int = 20
    max_cluster_points: int = 25000
    min_cluster_height: float = 0.03
    min_region_height: float = 0.01
    region_cell: float = 0.01
    min_region_voxels: int = 20
    box_method: str = "upright"
    split_clusters: bool = True
    max_free_fraction: float = 0.25
    min_face_support: float = 0.5
    plane_threshold: float = 0.01
    min_plane_points: int = 30
    max_planes: int = 12

    def __post_init__(self) -> None:
        for name in ("max_free_fraction", "min_face_support"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise FrontierError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.min_plane_points < 3 or self.max_planes < 0:
            raise FrontierError(
                f"min_plane_points must be ≥ 3 and max_planes ≥ 0, got {self.min_plane_points}, {self.max_planes}"
            )
        if self.regions < 1:
            raise FrontierError(f"regions must be ≥ 1, got {self.regions}")
        if self.box_method not in BOX_METHODS:
            raise FrontierError(f"box method {self.box_method!r} is unknown; valid: {', '.join(BOX_METHODS)}")
        for name in ("cell", "table_threshold", "cluster_tolerance", "region_cell", "plane_threshold"):
            if not getattr(self, name) > 0:
                raise FrontierError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Frontier:
    """The face of an occluder's box toward the camera: ``corners`` (4, 3) around it, ``centre`` (3,),
    ``normal`` (3,) pointing toward the camera [m]."""

    corners: NDArray[np.float64]
    centre: NDArray[np.float64]
    normal: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        return {
            "corners": self.corners.tolist(),
            "centre": self.centre.tolist(),
            "normal": self.normal.tolist(),
        }


@dataclass(frozen=True)
class Region:
    """An occluded region as a Gaussian: ``mean`` (3,) [m], ``covariance`` (3, 3) [m²], ``voxels``
    (unknown voxels in it, map resolution), with the ``box`` and ``frontier`` that hide it."""

    mean: NDArray[np.float64]
    covariance: NDArray[np.float64]
    voxels: int
    box: OrientedBox
    frontier: Frontier
    cluster_points: int

    @property
    def trace(self) -> float:
        return float(np.trace(self.covariance))

    def mahalanobis(self, p: NDArray[np.float64]) -> float:
        d = np.asarray(p, float) - self.mean
        return float(np.sqrt(d @ np.linalg.solve(self.covariance, d)))

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean.tolist(),
            "covariance": self.covariance.tolist(),
            "trace": self.trace,
            "voxels": self.voxels,
            "cluster_points": self.cluster_points,
            "box": self.box.to_dict(),
            "frontier": self.frontier.to_dict(),
        }


@dataclass(frozen=True)
class FrontierSet:
    """What the planner needs: the camera ``camera_position`` (3,) it was extracted for, the ``table``,
    the kept ``regions`` (largest trace first), every occluder's ``frontiers`` (also those whose region was
    dropped or not kept), ``dropped`` (what was dropped and why), and ``reason`` when there is no region."""

    camera_position: NDArray[np.float64]
    table: Plane | None
    regions: tuple[Region, ...]
    frontiers: tuple[Frontier, ...]
    boxes: tuple[OrientedBox, ...]
    dropped: tuple[dict[str, Any], ...] = ()
    reason: str = ""
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return not self.regions


def _front_face(box: OrientedBox, camera: NDArray[np.float64]) -> Frontier:
    """The face whose axis is most aligned with the camera → box-centre ray, on the camera's side."""
    centre, normal, corners = front_face(box, camera)
    return Frontier(corners, centre, normal)


def _facing_faces(box: OrientedBox, camera: NDArray[np.float64]) -> list[Frontier]:
    """The box faces the camera sees (outward normal toward the camera): the box's silhouette."""
    return [Frontier(c, centre, n) for centre, n, c in box.faces() if n @ (camera - centre) > 1e-9]


def _occluded_voxels(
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
    sx, sy, sz = _pyramid_slice(m, camera, faces)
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
        w = window(*_pyramid_range(m, camera, [face]))
        inside = plane(face.normal, w) < float(face.normal @ face.centre)  # behind the face
        c = face.corners
        for i in range(4):
            n = np.cross(c[i] - camera, c[(i + 1) % 4] - camera)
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


def _union_outside(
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


def _pyramid_range(
    m: TsdfMap, camera: NDArray[np.float64], faces: list[Frontier]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index range [lo, hi) of the map holding the shadow pyramids of ``faces`` (their hulls' bounding
    box), not clipped to the map."""
    diag = float(np.linalg.norm(m.bounds.extent))
    corners = np.vstack([f.corners for f in faces])
    far = [camera + (c - camera) * (1.0 + diag / max(np.linalg.norm(c - camera), 1e-6)) for c in corners]
    pts = np.vstack([corners, far])
    return m.world_to_index(pts.min(axis=0, keepdims=True))[0], m.world_to_index(
        pts.max(axis=0, keepdims=True)
    )[0] + 1


def _pyramid_slice(
    m: TsdfMap, camera: NDArray[np.float64], faces: list[Frontier]
) -> tuple[slice, slice, slice]:
    """Index ranges of the map holding the shadow pyramids of ``faces`` (their hulls' bounding box)."""
    lo, hi = _pyramid_range(m, camera, faces)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.asarray(m.shape))
    return tuple(slice(int(a), int(max(a, b))) for a, b in zip(lo, hi, strict=True))  # type: ignore[return-value]


def check_camera(m: TsdfMap, camera: NDArray[np.float64]) -> None:
    """Refuse a camera outside the map or inside an object (behind a measured surface)."""
    ijk = m.world_to_index(camera[None])[0]
    where = f"({camera[0]:.3f}, {camera[1]:.3f}, {camera[2]:.3f}) m"
    if not m.in_map(ijk[None])[0]:
        lo, hi = m.bounds.lo, m.bounds.hi
        raise FrontierError(
            f"the camera position {where} is outside the map "
            f"[{lo[0]:.2f}..{hi[0]:.2f}, {lo[1]:.2f}..{hi[1]:.2f}, {lo[2]:.2f}..{hi[2]:.2f}] m"
        )
    i, j, k = ijk
    if m.weight[i, j, k] > 0 and m.tsdf[i, j, k] < 0:
        raise FrontierError(f"the camera position {where} is inside an object (behind a measured surface)")


def find_table(
    pts: NDArray[np.float64],
    options: FrontierOptions,
    rng: np.random.Generator,
    up: NDArray[np.float64] | None,
) -> Plane | None:
    """The table: the lowest of the large near-horizontal planes (the tops of occluders are planes
    too, and from a camera looking down over them they can hold more points than the table).

    Planes are peeled off by RANSAC one after another (up to 4); a plane counts as large with at
    least 5 % of the points (and 30). Without ``up``, the largest plane.
    """
    if up is None:
        return fit_plane(pts, options.table_threshold, rng)
    planes: list[Plane] = []
    rest = pts
    for _ in range(4):
        plane = fit_plane(rest, options.table_threshold, rng, up=up, max_tilt_deg=options.table_max_tilt_deg)
        if plane is None or plane.inliers < max(30, 0.05 * len(pts)):
            break
        planes.append(plane)
        rest = rest[np.abs(plane.height(rest)) >= options.table_threshold]
        if len(rest) < 30:
            break
    if not planes:
        return None
    # Lowest along up: the plane's height at the origin is -d (normals point up).
    return min(planes, key=lambda p: -p.d)


def extract_regions(
    m: TsdfMap,
    camera_position: NDArray[np.float64],
    options: FrontierOptions | None = None,
    rng: np.random.Generator | None = None,
    up: NDArray[np.float64] | None = _UP,
    surface_points: NDArray[np.float64] | None = None,
    table: Plane | None = None,
) -> FrontierSet:
    """Frontiers and occluded regions of ``m`` seen from ``camera_position`` (3,) [m].

    ``up`` is the world's up direction (the robot base frame's +z) used to find the table; None to
    accept any plane. ``rng`` drives RANSAC (default: seeded 0, so results repeat).
    ``surface_points`` (N, 3) are the map's surface points when already at hand (``surface.ply``);
    ``table`` the table when already found (a loop over one map finds it once).
    """
    options = options or FrontierOptions()
    rng = rng if rng is not None else np.random.default_rng(0)
    camera = np.asarray(camera_position, dtype=float)
    check_camera(m, camera)
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}

    def lap(name: str, since: float) -> float:
        now = time.perf_counter()
        seconds[name] = round(now - since, 5)
        return now

    surface = m.surface_points() if surface_points is None else np.asarray(surface_points, dtype=float)
    pts = voxel_filter(surface, options.cell)
    t = lap("surface", t0)
    empty = FrontierSet(camera, None, (), (), (), reason="")
    if len(pts) < 3:
        return _with(empty, reason="the map has no surface", seconds=seconds)
    table = find_table(pts, options, rng, up) if table is None else table
    t = lap("table", t)
    if table is None:
        return _with(
            empty, reason="no table plane (no near-horizontal plane in the surface)", seconds=seconds
        )
    if table.height(camera[None])[0] < 0:
        table = Plane(-table.normal, -table.d, table.inliers)  # the camera is above the table
    h = table.height(pts)
    above = pts[h > options.table_threshold]
    if len(above) < options.min_cluster_points:
        return _with(
            FrontierSet(camera, table, (), (), ()), reason="no clusters above the table", seconds=seconds
        )
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
    labels = np.asarray(cloud.cluster_dbscan(options.cluster_tolerance, 4))
    t = lap("clusters", t)
    unknown = m.unknown
    step = max(1, round(options.region_cell / m.voxel_size))
    scale = step**3
    regions: list[Region] = []
    frontiers: list[Frontier] = []
    boxes: list[OrientedBox] = []
    dropped: list[dict[str, Any]] = []
    occluders = find_occluders(m, above, labels, table, camera, options, rng)
    t = lap("split", t)
    for group in occluders:
        # One region per cluster, as in Alg. 1: the union of its parts' shadows when it was split.
        members: list[tuple[Occluder, OrientedBox, Frontier, NDArray[np.int64]]] = []
        for occluder in group:
            box = occluder.box
            centroid = occluder.points.mean(axis=0)
            if box is None:
                dropped.append({"cluster_centroid": centroid.tolist(), "reason": "no box fits the cluster"})
                continue
            face = _front_face(box, camera)
            if not occluder.observed(options.min_face_support):
                where = (
                    f"only {100 * occluder.support:.0f} % of it on the part's points"
                    if occluder.support < options.min_face_support
                    else "its centre is not on the part's points"
                )
                dropped.append(
                    {
                        "cluster_centroid": centroid.tolist(),
                        "frontier_centre": face.centre.tolist(),
                        "reason": "a part of a split cluster whose face toward the camera is not an observed "
                        f"surface ({where})",
                    }
                )
                continue
            boxes.append(box)
            frontiers.append(face)
            facing = _facing_faces(box, camera)
            occ = _occluded_voxels(m, unknown, step, camera, facing, table, box, options.min_region_height)
            members.append((occluder, box, face, occ))
        if not members:
            continue
        cluster = np.vstack([o.points for o, *_ in members])
        centroid = cluster.mean(axis=0)
        _, box, face, _ = max(members, key=lambda x: len(x[3]))  # the part casting most of the shadow
        occ = _union_outside(m, [x[3] for x in members], [x[1] for x in members], step)
        info = {"cluster_centroid": centroid.tolist(), "frontier_centre": face.centre.tolist()}
        if len(members) > 1:
            info["parts"] = len(members)
        if len(occ) < options.min_region_voxels:
            dropped.append({**info, "reason": f"too few occluded unknown voxels ({len(occ) * scale})"})
            continue
        mean = occ.mean(axis=0)
        cov = np.cov(occ.T, bias=True)
        if np.linalg.norm(mean - camera) <= np.linalg.norm(centroid - camera):
            dropped.append({**info, "reason": "the region's mean is not behind the occluder"})
            continue
        if np.linalg.eigvalsh(cov)[0] < 1e-8:
            dropped.append({**info, "reason": "degenerate covariance (a flat or thin region)"})
            continue
        regions.append(Region(mean, cov, len(occ) * scale, box, face, len(cluster)))
    lap("regions", t)
    seconds["total"] = round(time.perf_counter() - t0, 5)
    regions.sort(key=lambda r: -r.trace)
    for r in regions[options.regions :]:
        dropped.append(
            {"cluster_centroid": r.box.centre.tolist(), "reason": f"not among the {options.regions} largest"}
        )
    kept = tuple(regions[: options.regions])
    reason = ""
    if not kept:
        reason = "no occluded unknown space behind the clusters" if boxes else "no clusters above the table"
    return FrontierSet(camera, table, kept, tuple(frontiers), tuple(boxes), tuple(dropped), reason, seconds)


def find_occluders(
    m: TsdfMap,
    above: NDArray[np.float64],
    labels: NDArray[np.int_],
    table: Plane,
    camera: NDArray[np.float64],
    options: FrontierOptions,
    rng: np.random.Generator,
) -> list[list[Occluder]]:
    """The occluders among the clusters ``labels`` (N,) of the points ``above`` (N, 3) the table,
    one list per cluster within the size and height limits, in label order: the cluster whole, or
    (``split_clusters``) its parts (:func:`.segmentation.split_cluster`)."""
    split = SplitOptions(
        options.max_free_fraction,
        options.min_face_support,
        plane_threshold=options.plane_threshold,
        min_plane_points=options.min_plane_points,
        max_planes=options.max_planes,
        tolerance=options.cluster_tolerance,
        min_points=options.min_cluster_points,
    )
    free: NDArray[np.bool_] | None = None
    out: list[list[Occluder]] = []
    for label in range(int(labels.max(initial=-1)) + 1):
        cluster = above[labels == label]
        if not options.min_cluster_points <= len(cluster) <= options.max_cluster_points:
            continue
        if table.height(cluster.mean(axis=0)[None])[0] < options.min_cluster_height:
            continue
        if not options.split_clusters:
            out.append([Occluder(cluster, fit_box(cluster, options.box_method, table), 0.0, 1.0, False)])
            continue
        if free is None:
            free = m.free
        out.append(split_cluster(cluster, m, free, table, camera, options.box_method, split, rng))
    return out


def _with(fs: FrontierSet, *, reason: str, seconds: dict[str, float]) -> FrontierSet:
    seconds = dict(seconds)
    seconds.setdefault("total", round(sum(seconds.values()), 5))
    return FrontierSet(
        fs.camera_position, fs.table, fs.regions, fs.frontiers, fs.boxes, fs.dropped, reason, seconds
    )


def frontier_set_to_dict(fs: FrontierSet) -> dict[str, Any]:
    """The JSON form of a frontier set (the body of ``regions.json``)."""
    return {
        "camera_position": fs.camera_position.tolist(),
        "table": None if fs.table is None else fs.table.to_dict(),
        "regions": [r.to_dict() for r in fs.regions],
        "frontiers": [f.to_dict() for f in fs.frontiers],
        "boxes": [b.to_dict() for b in fs.boxes],
        "dropped": list(fs.dropped),
        "reason": fs.reason,
        "seconds": fs.seconds,
    }


def frontier_set_from_dict(doc: dict[str, Any]) -> FrontierSet:
    """A frontier set back from its JSON form (``regions.json``)."""

    def arr(x: Any) -> NDArray[np.float64]:
        return np.asarray(x, dtype=float)

    def box(d: dict[str, Any]) -> OrientedBox:
        return OrientedBox(arr(d["centre"]), arr(d["axes"]), arr(d["extent"]), d["method"])

    def face(d: dict[str, Any]) -> Frontier:
        return Frontier(arr(d["corners"]), arr(d["centre"]), arr(d["normal"]))

    t = doc.get("table")
    table = None if t is None else Plane(arr(t["normal"]), float(t["d"]), int(t["inliers"]))
    regions = tuple(
        Region(
            arr(r["mean"]),
            arr(r["covariance"]),
            int(r["voxels"]),
            box(r["box"]),
            face(r["frontier"]),
            int(r["cluster_points"]),
        )
        for r in doc["regions"]
    )
    return FrontierSet(
        arr(doc["camera_position"]),
        table,
        regions,
        tuple(face(f) for f in doc["frontiers"]),
        tuple(box(b) for b in doc["boxes"]),
        tuple(doc.get("dropped", ())),
        doc.get("reason", ""),
        dict(doc.get("seconds", {})),
    )
