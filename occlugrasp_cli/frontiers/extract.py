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

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from .. import checks
from ..errors import OcclugraspError
from ..geometry import voxel_filter
from ..mapping import TsdfMap
from ..timing import Stopwatch
from .geometry import BOX_METHODS, Frontier, OrientedBox, Plane, fit_box, fit_plane, front_face
from .segmentation import Occluder, SplitOptions, split_cluster
from .shadows import facing_faces, occluded_voxels, union_outside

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
# Options that are lengths > 0 [m].
_LENGTHS = ("cell", "table_threshold", "cluster_tolerance", "region_cell", "plane_threshold")
_DBSCAN_MIN_POINTS = 4  # points within cluster_tolerance of a DBSCAN core point: few, thin walls stay one
_TABLE_PLANES = 4  # planes peeled off looking for the table (its top and the occluders' tops)
_TABLE_MIN_SHARE = 0.05  # a plane is large with at least this share of the surface points ...
_TABLE_MIN_POINTS = 30  # ... and at least this many (also: stop peeling with fewer left)
_MIN_EIGENVALUE = 1e-8  # [m²] a region's covariance needs this variance in every direction (not flat or thin)
_DIGITS = 5  # decimals of the recorded seconds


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
        checks.integer(self.regions, "frontier option regions", FrontierError, ge=1)
        for name in _LENGTHS:
            checks.number(getattr(self, name), f"frontier option {name}", FrontierError, gt=0, unit="m")
        checks.number(
            self.table_max_tilt_deg, "frontier option table_max_tilt_deg", FrontierError, unit="deg"
        )
        for name in ("min_cluster_height", "min_region_height"):
            checks.number(getattr(self, name), f"frontier option {name}", FrontierError, unit="m")
        for name in ("max_free_fraction", "min_face_support"):
            checks.number(getattr(self, name), f"frontier option {name}", FrontierError, ge=0, le=1)
        for name, low in (("min_cluster_points", 0), ("max_cluster_points", 0), ("min_region_voxels", 0)):
            checks.integer(getattr(self, name), f"frontier option {name}", FrontierError, ge=low)
        checks.integer(self.min_plane_points, "frontier option min_plane_points", FrontierError, ge=3)
        checks.integer(self.max_planes, "frontier option max_planes", FrontierError, ge=0)
        checks.choice(self.box_method, "frontier option box_method", BOX_METHODS, FrontierError)
        checks.flag(self.split_clusters, "frontier option split_clusters", FrontierError)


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

    Planes are peeled off by RANSAC one after another (up to :data:`_TABLE_PLANES`); a plane counts
    as large with at least :data:`_TABLE_MIN_SHARE` of the points (and :data:`_TABLE_MIN_POINTS`).
    Without ``up``, the largest plane.
    """
    if up is None:
        return fit_plane(pts, options.table_threshold, rng)
    planes: list[Plane] = []
    rest = pts
    for _ in range(_TABLE_PLANES):
        plane = fit_plane(rest, options.table_threshold, rng, up=up, max_tilt_deg=options.table_max_tilt_deg)
        if plane is None or plane.inliers < max(_TABLE_MIN_POINTS, _TABLE_MIN_SHARE * len(pts)):
            break
        planes.append(plane)
        rest = rest[np.abs(plane.height(rest)) >= options.table_threshold]
        if len(rest) < _TABLE_MIN_POINTS:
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
    watch = Stopwatch(digits=_DIGITS)

    def nothing(reason: str, table: Plane | None = None) -> FrontierSet:
        return FrontierSet(
            camera_position=camera,
            table=table,
            regions=(),
            frontiers=(),
            boxes=(),
            reason=reason,
            seconds=watch.total(),
        )

    surface = m.surface_points() if surface_points is None else np.asarray(surface_points, dtype=float)
    pts = voxel_filter(surface, options.cell)
    watch.lap("surface")
    if len(pts) < 3:
        return nothing("the map has no surface")
    table = find_table(pts, options, rng, up) if table is None else table
    watch.lap("table")
    if table is None:
        return nothing("no table plane (no near-horizontal plane in the surface)")
    if table.height(camera[None])[0] < 0:
        table = Plane(-table.normal, -table.d, table.inliers)  # the camera is above the table
    h = table.height(pts)
    above = pts[h > options.table_threshold]
    if len(above) < options.min_cluster_points:
        return nothing("no clusters above the table", table)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
    labels = np.asarray(cloud.cluster_dbscan(options.cluster_tolerance, _DBSCAN_MIN_POINTS))
    watch.lap("clusters")
    occluders = find_occluders(m, above, labels, table, camera, options, rng)
    watch.lap("split")
    regions, frontiers, boxes, dropped = _regions(m, occluders, table, camera, options)
    watch.lap("regions")
    seconds = watch.total()
    regions.sort(key=lambda r: -r.trace)
    for r in regions[options.regions :]:
        dropped.append(
            {"cluster_centroid": r.box.centre.tolist(), "reason": f"not among the {options.regions} largest"}
        )
    kept = tuple(regions[: options.regions])
    reason = ""
    if not kept:
        reason = "no occluded unknown space behind the clusters" if boxes else "no clusters above the table"
    return FrontierSet(
        camera_position=camera,
        table=table,
        regions=kept,
        frontiers=tuple(frontiers),
        boxes=tuple(boxes),
        dropped=tuple(dropped),
        reason=reason,
        seconds=seconds,
    )


# One part of an occluder with a region: the part, its box, its frontier and its occluded voxels (N, 3).
_Member = tuple[Occluder, OrientedBox, Frontier, NDArray[np.int64]]


def _regions(
    m: TsdfMap,
    occluders: list[list[Occluder]],
    table: Plane,
    camera: NDArray[np.float64],
    options: FrontierOptions,
) -> tuple[list[Region], list[Frontier], list[OrientedBox], list[dict[str, Any]]]:
    """The regions (unsorted) of the occluders, one per cluster, as in Alg. 1: the union of its
    parts' shadows when it was split; the kept parts' frontiers and boxes, and what was dropped."""
    unknown = m.unknown
    step = max(1, round(options.region_cell / m.voxel_size))
    regions: list[Region] = []
    frontiers: list[Frontier] = []
    boxes: list[OrientedBox] = []
    dropped: list[dict[str, Any]] = []
    for group in occluders:
        members: list[_Member] = []
        for occluder in group:
            member = _member(occluder, camera, options, dropped)
            if member is None:
                continue
            box, face = member
            boxes.append(box)
            frontiers.append(face)
            facing = facing_faces(box, camera)
            occ = occluded_voxels(m, unknown, step, camera, facing, table, box, options.min_region_height)
            members.append((occluder, box, face, occ))
        if members:
            region = _region(m, members, step, camera, options, dropped)
            if region is not None:
                regions.append(region)
    return regions, frontiers, boxes, dropped


def _member(
    occluder: Occluder, camera: NDArray[np.float64], options: FrontierOptions, dropped: list[dict[str, Any]]
) -> tuple[OrientedBox, Frontier] | None:
    """The box and frontier of an occluder that has both; else None, the reason in ``dropped``."""
    box = occluder.box
    centroid = occluder.points.mean(axis=0)
    if box is None:
        dropped.append({"cluster_centroid": centroid.tolist(), "reason": "no box fits the cluster"})
        return None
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
        return None
    return box, face


def _region(
    m: TsdfMap,
    members: list[_Member],
    step: int,
    camera: NDArray[np.float64],
    options: FrontierOptions,
    dropped: list[dict[str, Any]],
) -> Region | None:
    """The region of one cluster's parts; None when too small, not behind or degenerate (then the
    reason is in ``dropped``)."""
    cluster = np.vstack([o.points for o, *_ in members])
    centroid = cluster.mean(axis=0)
    _, box, face, _ = max(members, key=lambda x: len(x[3]))  # the part casting most of the shadow
    occ = union_outside(m, [x[3] for x in members], [x[1] for x in members], step)
    info = {"cluster_centroid": centroid.tolist(), "frontier_centre": face.centre.tolist()}
    if len(members) > 1:
        info["parts"] = len(members)
    scale = step**3
    if len(occ) < options.min_region_voxels:
        dropped.append({**info, "reason": f"too few occluded unknown voxels ({len(occ) * scale})"})
        return None
    mean = occ.mean(axis=0)
    cov = np.cov(occ.T, bias=True)
    if np.linalg.norm(mean - camera) <= np.linalg.norm(centroid - camera):
        dropped.append({**info, "reason": "the region's mean is not behind the occluder"})
        return None
    if np.linalg.eigvalsh(cov)[0] < _MIN_EIGENVALUE:
        dropped.append({**info, "reason": "degenerate covariance (a flat or thin region)"})
        return None
    return Region(mean, cov, len(occ) * scale, box, face, len(cluster))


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
        # The free grid is read at the few lattice points tested, not built (a pass over the map).
        out.append(split_cluster(cluster, m, None, table, camera, options.box_method, split, rng))
    return out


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
