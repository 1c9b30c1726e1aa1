"""Benchmark of Alg. 1 (``occlugrasp_cli.frontiers.extract_regions``): speed, growth and accuracy.

Run: ``.venv/bin/python bench/bench_frontiers.py [--quick] [--seeds 10] [--repeats 7] [--cache DIR] [--baseline DIR]``

``--baseline DIR`` (a checkout of earlier code, e.g. ``git worktree add /tmp/base <commit>``) imports
that checkout's ``occlugrasp_cli/frontiers`` beside this one (over this checkout's map code) and times
both interleaved on every map, both ways: section 1b gives before/after medians and ratios, 1c the
stage split before → after; every frontier set is compared to the last bit, and section 2e gives the
accuracy summary rows of both, judged on the same maps.

``--cache DIR`` keeps the recorded sessions in DIR between runs (default: a temporary folder
removed at the end); a session already there (with its ``truth.json``) is reused, not recorded again.

Sections (times are medians of repeated calls on the same map; the machine is shared and noisy):

1. **Speed** on the default map (``fuse_session`` at ``FuseOptions()``) of each sample session,
   extracted at the last fused camera with ``FrontierOptions()``: the first (cold) call, then
   ``--repeats`` calls each with ``surface_points`` passed precomputed (as ``run_frontiers`` does
   with ``surface.ply``) and without (the map extracts them), interleaved. Median, p90, the stage
   split from ``FrontierSet.seconds`` and the ratio to the original system's 9.6 s per call. The
   same is summarized over every recorded seed's map (section 2). The other sample sessions (the
   reveal motions) are timed too (speed only; issue 17's target: ≤ 50 ms median on every sample map,
   both ways).
2. **Accuracy** (simulated) on the three sample sessions and on sweeps of each built-in scene for
   seeds 0..N-1 recorded into a temp dir, against ``truth.json``:

   - a handle is *hidden* when no fused frame saw any pixel of it
     (``SimWorld(trial).visible_handle_pixels(q)`` at every fused frame's recorded joints); it is
     *hit* when its centre is within Mahalanobis distance 3 of one of the kept regions (the default
     ``regions=2``). Misses are diagnosed: the smallest Mahalanobis distance over all candidate
     regions (``regions=1000``), whether the centre lies in the map's unknown voxels and in the shadow
     pyramid of a frontier face from the extraction camera, and the extraction's ``dropped`` reasons;
   - every frontier face centre's distance to the true surface of each object (meshes built from
     the ``parts`` of ``truth.json``), reported as within 2 cm of a real object (role ``occluder`` or
     ``support``), of an ``occluder``-role object, and of any object. The issue's target ("every
     frontier face belongs to a real occluder") is read as the first: a real object that hides
     something, whatever its role in the scene file — a shelf's board or side (role ``support``)
     hides what stands behind or under it as an occluder does; a face in mid-air belongs to none.
     The ``occluder``-role rate is printed for information.
3. **Box methods** (``upright``, ``minimal``, ``pca``) on the same maps: the occluders are rebuilt
   the way Alg. 1 builds them (1 cm voxel filter of the surface points, points above the table the
   extraction found, DBSCAN with the options' tolerance, hollow or unobserved clusters split into
   parts by ``split_cluster`` and the parts whose face is not observed left out; checked against
   the extraction's own upright boxes), each cluster point is assigned to the nearest true object, the cluster is matched
   to its majority object (its *purity* = that object's share of points), and each method's box is
   compared with (a) the matched object's true box (its parts' axis-aligned box in the object frame)
   and (b) the upright box around every object holding ≥ 10 % of the cluster's points (what the
   cluster really covers when it merged objects): IoU (grid-sampled), centre error and extent error
   (mean over the true axes of |fitted width along the axis - true extent|). Then the downstream
   handle hit rate and frontier-face distances per method.
4. **Growth** of the extraction time with the voxel count: the kitchen sample session fused at
   several voxel sizes over its default bounds; a fitted exponent (time ∝ voxels^k).

A final table lists every target with its measured value and PASS/FAIL; the exit code is 1 if any
target fails.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib.util
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError
from tables import fmt, med, mem_available, pct, table

import occlugrasp_cli  # first: preloads libusb for open3d
from occlugrasp_cli.frontiers import (
    BOX_METHODS,
    FrontierError,
    FrontierOptions,
    FrontierSet,
    extract_regions,
    frontier_set_to_dict,
)
from occlugrasp_cli.frontiers.extract import Frontier, find_occluders, find_table
from occlugrasp_cli.frontiers.geometry import OrientedBox, Plane, fit_box
from occlugrasp_cli.mapping import FuseOptions, FuseResult, TsdfMap, fuse_session
from occlugrasp_cli.mapping import tsdf as tsdf_module
from occlugrasp_cli.mapping.surface import in_band, zero_crossings
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import BUILTIN_SCENES, Scene, SimWorld, load_scene, record_session

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sessions"
SCENES: tuple[str, ...] = tuple(BUILTIN_SCENES)
ROLES_REAL = ("occluder", "support")

# Targets (the issue text).
TARGET_MS = 200.0
TARGET17_MS = 50.0  # issue 17: median per sample map, both ways
ORIGINAL_S = (9.6, 11.7)  # the original system's seconds per extraction
TARGET_MAHALANOBIS = 3.0
TARGET_FACE_M = 0.02
UNION_SHARE = 0.10  # an object holding this share of a cluster's points counts as covered by it


# -- the code under test, and the baseline it is timed against ------------------------------------


@dataclass(frozen=True)
class Impl:
    """One implementation of Alg. 1: this checkout's (``new``) or another checkout's (``base``)."""

    label: str
    extract_regions: Callable[..., Any]
    options: Callable[..., Any]  # its FrontierOptions
    find_table: Callable[..., Any]
    find_occluders: Callable[..., Any]
    fit_box: Callable[..., Any]
    to_dict: Callable[..., dict[str, Any]]
    zero_crossings: Callable[..., Any] | None = None  # its mapping/surface.py's (None: this checkout's)


NEW = Impl("new", extract_regions, FrontierOptions, find_table, find_occluders, fit_box, frontier_set_to_dict)
BASE: Impl | None = None  # set by --baseline


def load_baseline(root: Path) -> Impl:
    """The frontiers package of another checkout (``root/occlugrasp_cli/frontiers``), imported as
    ``occlugrasp_cli._baseline_frontiers``: its own Alg. 1 over this checkout's map and shared helpers
    (``occlugrasp_cli.mapping``, ``.geometry``, ``.timing``), so the two are timed on the very same maps."""
    name = "occlugrasp_cli._baseline_frontiers"
    folder = root / "occlugrasp_cli" / "frontiers"
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    if spec is None or spec.loader is None or not folder.is_dir():
        raise SystemExit(f"--baseline {root}: no occlugrasp_cli/frontiers there")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    ex, ge = sys.modules[f"{name}.extract"], sys.modules[f"{name}.geometry"]
    surface = None
    path = root / "occlugrasp_cli" / "mapping" / "surface.py"
    spec = importlib.util.spec_from_file_location("occlugrasp_cli._baseline_surface", path)
    if spec is not None and spec.loader is not None and path.is_file():
        surface = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(surface)
    return Impl(
        "base",
        ex.extract_regions,
        ex.FrontierOptions,
        ex.find_table,
        ex.find_occluders,
        ge.fit_box,
        ex.frontier_set_to_dict,
        None if surface is None else surface.zero_crossings,
    )


@contextlib.contextmanager
def surface_of(impl: Impl) -> Iterator[None]:
    """The map's surface extraction (``TsdfMap.surface_points``) with ``impl``'s zero crossings while
    inside: the map way of the baseline times the baseline's surface code too."""
    if impl.zero_crossings is None:
        yield
        return
    mine = tsdf_module.zero_crossings
    tsdf_module.zero_crossings = impl.zero_crossings
    try:
        yield
    finally:
        tsdf_module.zero_crossings = mine


def same_result(a: FrontierSet, b: FrontierSet) -> bool:
    """Whether two frontier sets are the same to the last bit (their JSON, the seconds aside)."""
    da, db = frontier_set_to_dict(a), frontier_set_to_dict(b)
    da.pop("seconds", None)
    db.pop("seconds", None)
    return json.dumps(da) == json.dumps(db)


# -- small helpers -------------------------------------------------------------------------------


def rate(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "0/0"


@dataclass
class Targets:
    """Rows of the final summary: target, measured, threshold, pass (None = informational)."""

    rows: list[tuple[str, str, str, bool | None]] = field(default_factory=list)

    def add(self, name: str, measured: str, threshold: str, ok: bool | None) -> None:
        self.rows.append((name, measured, threshold, ok))


# -- truth ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrueBox:
    """A box: ``centre`` (3,), ``axes`` (3, 3) as columns, ``extent`` (3,) full sizes [m]."""

    centre: NDArray[np.float64]
    axes: NDArray[np.float64]
    extent: NDArray[np.float64]

    @property
    def volume(self) -> float:
        return float(np.prod(self.extent))

    def contains(self, p: NDArray[np.float64]) -> NDArray[np.bool_]:
        local = (p - self.centre) @ self.axes
        return np.all(np.abs(local) <= 0.5 * self.extent + 1e-12, axis=1)

    def grid(self, n: int) -> NDArray[np.float64]:
        """n³ points at the centres of a regular n×n×n split of the box."""
        t = (np.arange(n) + 0.5) / n - 0.5
        g = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3) * self.extent
        return self.centre + g @ self.axes.T


def as_true_box(b: OrientedBox) -> TrueBox:
    return TrueBox(np.asarray(b.centre, float), np.asarray(b.axes, float), np.asarray(b.extent, float))


@dataclass
class TrueObject:
    """One object of ``truth.json``: its world vertices, a distance query and its true box."""

    name: str
    role: str
    vertices: NDArray[np.float64]
    scene: o3d.t.geometry.RaycastingScene
    box: TrueBox

    def distance(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unsigned distance [m] of points (N, 3) to the object's surface."""
        q = o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self.scene.compute_distance(q).numpy().astype(float)


@dataclass
class Truth:
    objects: list[TrueObject]
    handles: list[dict[str, Any]]

    def by_name(self, name: str) -> TrueObject:
        return next(o for o in self.objects if o.name == name)


def _part_mesh(part: dict[str, Any]) -> o3d.geometry.TriangleMesh:
    """A part of ``truth.json`` as a world mesh (box centred on its origin; cylinder along its z)."""
    if part["shape"] == "box":
        size = np.asarray(part["size"], float)
        mesh = o3d.geometry.TriangleMesh.create_box(*size)
        mesh.translate(-0.5 * size)
    elif part["shape"] == "cylinder":
        mesh = o3d.geometry.TriangleMesh.create_cylinder(part["radius"], part["height"], 48)
    else:
        mesh = o3d.io.read_triangle_mesh(part["path"])
        mesh.scale(float(part.get("scale", 1.0)), center=np.zeros(3))
    mesh.transform(np.asarray(part["T_world_part"], float))
    return mesh


def load_truth(path: Path) -> Truth:
    doc = json.loads(path.read_text())
    objects = []
    for o in doc["objects"]:
        meshes = [_part_mesh(p) for p in o["parts"]]
        rs = o3d.t.geometry.RaycastingScene()
        for mesh in meshes:
            rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        V = np.concatenate([np.asarray(m.vertices) for m in meshes])
        T = np.asarray(o["T_world_object"], float)
        R, t = T[:3, :3], T[:3, 3]
        local = (V - t) @ R
        lo, hi = local.min(axis=0), local.max(axis=0)
        box = TrueBox(R @ ((lo + hi) / 2) + t, R.copy(), hi - lo)
        objects.append(TrueObject(o["name"], o["role"], V, rs, box))
    return Truth(objects, doc["handles"])


def upright_box(points: NDArray[np.float64]) -> TrueBox:
    """The smallest z-up box around points (N, 3): rotating calipers on the xy hull, z from min to max."""
    xy = points[:, :2]
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        hull = xy
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)) if len(edges) else [0.0]
    best: tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None
    for a in angles:
        u = np.array([np.cos(a), np.sin(a)])
        v = np.array([-u[1], u[0]])
        pu, pv = hull @ u, hull @ v
        area = float(np.ptp(pu) * np.ptp(pv))
        if best is None or area < best[0]:
            best = (area, u, v, np.array([pu.min(), pu.max(), pv.min(), pv.max()]))
    assert best is not None
    _, u, v, r = best
    z0, z1 = float(points[:, 2].min()), float(points[:, 2].max())
    axes = np.array([[u[0], v[0], 0.0], [u[1], v[1], 0.0], [0.0, 0.0, 1.0]])
    c2 = u * (r[0] + r[1]) / 2 + v * (r[2] + r[3]) / 2
    return TrueBox(
        np.array([c2[0], c2[1], (z0 + z1) / 2]), axes, np.array([r[1] - r[0], r[3] - r[2], z1 - z0])
    )


def box_iou(a: TrueBox, b: TrueBox, n: int = 24) -> float:
    """IoU of two oriented boxes: the intersection estimated from an n³ grid in each box, averaged."""
    if a.volume <= 0 or b.volume <= 0:
        return 0.0
    inter = 0.5 * (np.mean(b.contains(a.grid(n))) * a.volume + np.mean(a.contains(b.grid(n))) * b.volume)
    return float(inter / (a.volume + b.volume - inter))


def extent_error(fit: TrueBox, truth: TrueBox) -> float:
    """Mean over the true box's axes of |width of the fitted box along the axis - true extent| [m]."""
    widths = np.abs(fit.axes.T @ truth.axes).T @ fit.extent  # (3,) fitted width along each true axis
    return float(np.mean(np.abs(widths - truth.extent)))


# -- one trial -------------------------------------------------------------------------------------------


def in_shadow(p: NDArray[np.float64], camera: NDArray[np.float64], face: Frontier) -> bool:
    """Whether p is inside the pyramid from the camera through the face's corners and behind the face."""
    c = face.corners
    for i in range(4):
        n = np.cross(c[i] - camera, c[(i + 1) % 4] - camera)
        if n @ (face.centre - camera) < 0:
            n = -n
        if (p - camera) @ n < 0:
            return False
    return bool((p - face.centre) @ face.normal < 0)


def voxel_filter(points: NDArray[np.float64], cell: float) -> NDArray[np.float64]:
    """One point (the mean) per occupied cell of ``cell`` [m] (Alg. 1's filter, rebuilt here)."""
    keys = np.floor(points / cell).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inv, points)
    return out / counts[:, None]


def rebuild_clusters(
    m: TsdfMap,
    surface: NDArray[np.float64],
    table: Plane,
    camera: NDArray[np.float64],
    opts: FrontierOptions,
    impl: Impl = NEW,
) -> list[NDArray[np.float64]]:
    """The occluders' points Alg. 1 fits boxes to, in its order (label order, size and height
    filters, hollow clusters split, parts whose face is not observed left out)."""
    pts = voxel_filter(surface, opts.cell)
    above = pts[table.height(pts) > opts.table_threshold]
    if len(above) < opts.min_cluster_points:
        return []
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above))
    labels = np.asarray(cloud.cluster_dbscan(opts.cluster_tolerance, 4))
    # The extraction's generator, drawn as it draws it: the table's RANSAC first, then the splits.
    rng = np.random.default_rng(0)
    impl.find_table(pts, opts, rng, np.array([0.0, 0.0, 1.0]))
    groups = impl.find_occluders(m, above, labels, table, camera, opts, rng)
    return [o.points for g in groups for o in g if o.box is not None and o.observed(opts.min_face_support)]


@dataclass
class HandleResult:
    trial: str
    scene: str
    seed: int
    obj: str
    centre: NDArray[np.float64]
    max_pixels: int  # most pixels of the handle any fused frame saw
    in_view: int  # fused frames whose frustum and depth range hold the handle centre
    mahal: dict[str, float]  # method → min Mahalanobis over kept regions (inf: no region)
    mahal_all: float  # upright, over every candidate region (regions=1000)
    unknown: bool  # the centre's voxel is unknown in the map
    shadowed: bool  # in the shadow of some frontier face from the extraction camera
    in_box: bool  # inside a fitted (upright) box: Alg. 1 leaves those voxels out of every region
    nearest_mean: float  # distance to the nearest kept region's mean [m]

    @property
    def hidden(self) -> bool:
        return self.max_pixels == 0


@dataclass
class FaceResult:
    trial: str
    scene: str
    method: str
    d_real: float  # to the nearest occluder- or support-role object [m]
    d_occluder: float  # to the nearest occluder-role object [m]
    d_any: float  # to the nearest object of any role [m]
    nearest: str
    coverage: float  # share of the face within 2 cm of a real object's surface


@dataclass
class BoxResult:
    trial: str
    scene: str
    method: str
    obj: str
    role: str
    purity: float
    covered: str
    points: int
    iou_obj: float
    iou_union: float
    centre_err: float
    extent_err: float
    volume_ratio: float  # fitted / union truth


@dataclass
class TrialResult:
    name: str
    scene: str
    seed: int
    source: str
    handles: list[HandleResult]
    faces: list[FaceResult]
    boxes: list[BoxResult]
    ms_surface: list[float]  # extraction ms with surface_points passed
    ms_map: list[float]  # extraction ms without (the map extracts them)
    cold_ms: float
    stages: dict[str, float]
    regions: int
    frontiers: int
    clusters_checked: str
    dropped: list[str]
    reason: str
    error: str = ""
    fs: FrontierSet | None = None
    table_tilt: float = math.nan  # angle of the table normal from up [deg]
    table_height: float = math.nan  # the table's height at the cluster/camera xy [m]
    regions_by_method: dict[str, int] = field(default_factory=dict)
    ms: dict[str, list[float]] = field(default_factory=dict)  # "<impl>/<surf|map>" → ms per call
    split: dict[str, dict[str, float]] = field(default_factory=dict)  # impl → median stage seconds
    identical: bool | None = None  # the baseline's regions the same to the last bit (None: no baseline)
    base: TrialResult | None = None  # the baseline's accuracy on the same map


def frames_in_view(trial_scene: Scene, fused: FuseResult, p: NDArray[np.float64]) -> int:
    """Fused frames whose image and depth range hold the point p (3,) (occlusion aside)."""
    cam, intr = trial_scene.camera, trial_scene.camera.intrinsics
    T = fused.T_world_camera
    local = np.einsum("fji,fj->fi", T[:, :3, :3], p - T[:, :3, 3])  # R^T (p - t) per frame
    z = local[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * local[:, 0] / z + intr.cx
        v = intr.fy * local[:, 1] / z + intr.cy
    ok = (
        (z >= cam.min_range)
        & (z <= cam.max_range)
        & (u >= 0)
        & (u < intr.width)
        & (v >= 0)
        & (v < intr.height)
    )
    return int(np.count_nonzero(ok))


def face_coverage(face: Frontier, objects: list[TrueObject], n: int = 11) -> float:
    """Share of an n×n grid over the face within 2 cm of a real (occluder or support) object's surface."""
    c = face.corners
    s = np.linspace(0.0, 1.0, n)
    a, b = np.meshgrid(s, s, indexing="ij")
    a, b = a.reshape(-1, 1), b.reshape(-1, 1)
    pts = (1 - a) * (1 - b) * c[0] + a * (1 - b) * c[1] + a * b * c[2] + (1 - a) * b * c[3]
    real = [o for o in objects if o.role in ROLES_REAL]
    if not real:
        return 0.0
    d = np.min(np.stack([o.distance(pts) for o in real]), axis=0)
    return float(np.mean(d <= TARGET_FACE_M))


def visibility(trial_scene: Scene, fused: FuseResult) -> dict[str, int]:
    """Most pixels of each graspable object's handle seen in any fused frame."""
    world = SimWorld(trial_scene)
    best: dict[str, int] = defaultdict(int)
    assert fused.joints is not None, "simulated sessions carry joints"
    for q in fused.joints:
        for name, n in world.visible_handle_pixels(q).items():
            best[name] = max(best[name], n)
    return dict(best)


def time_extraction(
    m: TsdfMap, camera: NDArray[np.float64], surface: NDArray[np.float64], repeats: int
) -> tuple[dict[str, list[float]], dict[str, list[dict[str, float]]]]:
    """ms per call, keyed ``<impl>/surf`` (``surface_points`` passed) and ``<impl>/map`` (the map
    extracts them), for this checkout and the baseline (when given), all interleaved (the order
    rotating each round), and each implementation's stage split (``FrontierSet.seconds``) of its
    calls with the surface passed, also as the process's CPU time (``<key>/cpu``); with a baseline
    also the surface extraction alone (``<impl>/zc``,
    and ``same/zc``: 1.0 when both give the same points and normals to the bit)."""
    impls = [NEW] + ([BASE] if BASE is not None else [])
    runs = [(impl, way) for impl in impls for way in ("surf", "map")]
    ms: dict[str, list[float]] = {f"{i.label}/{w}{c}": [] for i, w in runs for c in ("", "/cpu")}
    split: dict[str, list[dict[str, float]]] = {i.label: [] for i in impls}
    for k in range(repeats):
        for impl, way in runs[k % len(runs) :] + runs[: k % len(runs)]:
            with surface_of(impl):
                t, cpu = time.perf_counter(), time.process_time()
                fs = impl.extract_regions(m, camera, surface_points=surface if way == "surf" else None)
                ms[f"{impl.label}/{way}"].append(1000 * (time.perf_counter() - t))
                # CPU time of the process (every thread): what the code costs, less the waiting
                # for a core on a loaded machine.
                ms[f"{impl.label}/{way}/cpu"].append(1000 * (time.process_time() - cpu))
            if way == "surf":
                split[impl.label].append(dict(fs.seconds))
    # The surface extraction alone (zero crossings, normals off, as surface_points), on the map's grids.
    if BASE is not None and BASE.zero_crossings is not None:
        tsdf = np.ascontiguousarray(m.tsdf)
        band = in_band(tsdf, np.ascontiguousarray(m.weight))
        fns = {"new": zero_crossings, "base": BASE.zero_crossings}
        ms["new/zc"], ms["base/zc"] = [], []
        for k in range(repeats):
            for label in ("new", "base")[:: 1 if k % 2 else -1]:
                t = time.perf_counter()
                fns[label](tsdf, band, normals=False)
                ms[f"{label}/zc"].append(1000 * (time.perf_counter() - t))
        a, b = zero_crossings(tsdf, band), BASE.zero_crossings(tsdf, band)
        same = (
            np.array_equal(a[0], b[0])
            and a[1] is not None
            and b[1] is not None
            and np.array_equal(a[1], b[1])
        )
        ms["same/zc"] = [float(same)]
    return ms, split


def median_split(splits: list[dict[str, float]]) -> dict[str, float]:
    """The median seconds of each stage over calls."""
    return {k: med([s.get(k, 0.0) for s in splits]) for k in (splits[0] if splits else {})}


def judge(
    impl: Impl,
    name: str,
    scene_name: str,
    seed: int,
    source: str,
    fused: FuseResult,
    truth: Truth,
    seen: dict[str, int],
    trial_scene: Scene,
) -> TrialResult:
    """The accuracy of one implementation on one fused map (handles, faces, boxes, table)."""
    m = fused.map
    camera = fused.T_world_camera[-1, :3, 3].copy()
    surface = m.surface_points()
    opts = impl.options()
    try:
        t = time.perf_counter()
        fs = impl.extract_regions(m, camera, opts, surface_points=surface)
        cold = 1000 * (time.perf_counter() - t)
        by_method = {"upright": fs}
        for method in BOX_METHODS:
            if method != "upright":
                by_method[method] = impl.extract_regions(
                    m, camera, impl.options(box_method=method), surface_points=surface
                )
        fs_all = impl.extract_regions(m, camera, impl.options(regions=1000), surface_points=surface)
    except FrontierError as err:
        return TrialResult(
            name, scene_name, seed, source, [], [], [], [], [], math.nan, {}, 0, 0, "", [], "", error=str(err)
        )

    # Handles.
    unknown = m.unknown
    handles = []
    for h in truth.handles:
        c = np.asarray(h["centre"], float)
        mahal = {
            meth: min((r.mahalanobis(c) for r in f.regions), default=math.inf)
            for meth, f in by_method.items()
        }
        ijk = m.world_to_index(c[None])
        unk = bool(m.in_map(ijk)[0] and unknown[tuple(ijk[0])])
        handles.append(
            HandleResult(
                name,
                scene_name,
                seed,
                h["object"],
                c,
                int(seen.get(h["object"], 0)),
                frames_in_view(trial_scene, fused, c),
                mahal,
                min((r.mahalanobis(c) for r in fs_all.regions), default=math.inf),
                unk,
                any(in_shadow(c, camera, f) for f in fs.frontiers),
                any(bool(b.contains(c[None])[0]) for b in fs.boxes),
                min((float(np.linalg.norm(r.mean - c)) for r in fs.regions), default=math.inf),
            )
        )

    # Frontier faces.
    faces = []
    for meth, f in by_method.items():
        for face in f.frontiers:
            d = {o.name: float(o.distance(face.centre[None])[0]) for o in truth.objects}
            role = {o.name: o.role for o in truth.objects}
            nearest = min(d, key=lambda k: d[k])
            faces.append(
                FaceResult(
                    name,
                    scene_name,
                    meth,
                    min((v for k, v in d.items() if role[k] in ROLES_REAL), default=math.inf),
                    min((v for k, v in d.items() if role[k] == "occluder"), default=math.inf),
                    d[nearest],
                    nearest,
                    face_coverage(face, truth.objects),
                )
            )

    # Boxes: rebuild the clusters, check them against the extraction's upright boxes, compare methods.
    boxes: list[BoxResult] = []
    clusters = rebuild_clusters(m, surface, fs.table, camera, opts, impl) if fs.table is not None else []
    ok = len(clusters) == len(fs.boxes) and all(
        (b2 := impl.fit_box(c, "upright", fs.table)) is not None
        and np.allclose(b2.centre, b.centre, atol=1e-9)
        for c, b in zip(clusters, fs.boxes, strict=False)
    )
    checked = f"{len(clusters)}/{len(fs.boxes)} {'ok' if ok else 'MISMATCH'}"
    for c in clusters:
        dist = np.stack([o.distance(c) for o in truth.objects], axis=1)
        owner = np.argmin(dist, axis=1)
        share = np.bincount(owner, minlength=len(truth.objects)) / len(c)
        major = truth.objects[int(np.argmax(share))]
        covered = [o for o, s in zip(truth.objects, share, strict=True) if s >= UNION_SHARE]
        union = major.box if len(covered) == 1 else upright_box(np.concatenate([o.vertices for o in covered]))
        centroid = c.mean(axis=0)
        for meth, f in by_method.items():
            if not f.boxes:
                continue
            if ok and len(f.boxes) == len(clusters):
                fit = f.boxes[next(i for i, cc in enumerate(clusters) if cc is c)]
            else:  # a method failed on a cluster: the box nearest the cluster's centroid
                fit = min(f.boxes, key=lambda b, p=centroid: float(np.linalg.norm(b.centre - p)))
            tb = as_true_box(fit)
            boxes.append(
                BoxResult(
                    name,
                    scene_name,
                    meth,
                    major.name,
                    major.role,
                    float(share.max()),
                    "+".join(o.name for o in covered),
                    len(c),
                    box_iou(tb, major.box),
                    box_iou(tb, union),
                    float(np.linalg.norm(tb.centre - union.centre)),
                    extent_error(tb, union),
                    tb.volume / union.volume,
                )
            )
    stages = dict(fs.seconds)
    result = TrialResult(
        name,
        scene_name,
        seed,
        source,
        handles,
        faces,
        boxes,
        [],
        [],
        cold,
        stages,
        len(fs.regions),
        len(fs.frontiers),
        checked,
        [str(d["reason"]) for d in fs.dropped],
        fs.reason,
        fs=fs,
        regions_by_method={meth: len(f.regions) for meth, f in by_method.items()},
    )
    if fs.table is not None:
        n = fs.table.normal
        result.table_tilt = float(np.degrees(np.arccos(min(1.0, abs(float(n[2]))))))
        # Where the table is under the camera's look: on the plane, straight below/above the camera
        # (a vertical "table" has no such point: nan).
        if abs(n[2]) > 1e-3:
            result.table_height = float(-(fs.table.d + n[0] * camera[0] + n[1] * camera[1]) / n[2])
    return result


def evaluate(
    name: str,
    scene_name: str,
    seed: int,
    source: str,
    session_path: Path,
    truth_path: Path,
    trial_scene: Scene,
    repeats: int,
) -> TrialResult:
    """Fuse the session, judge this checkout (and the baseline, as ``.base``) and time both."""
    fused = fuse_session(open_session(session_path), FuseOptions())
    truth = load_truth(truth_path)
    seen = visibility(trial_scene, fused)
    args = (name, scene_name, seed, source, fused, truth, seen, trial_scene)
    result = judge(NEW, *args)
    if BASE is not None:
        result.base = judge(BASE, *args)
        if result.fs is not None and result.base.fs is not None:
            result.identical = same_result(result.fs, result.base.fs)
    if not result.error:
        m = fused.map
        result.ms, split = time_extraction(
            m, fused.T_world_camera[-1, :3, 3].copy(), m.surface_points(), repeats
        )
        result.ms_surface, result.ms_map = result.ms["new/surf"], result.ms["new/map"]
        result.split = {k: median_split(v) for k, v in split.items()}
    del fused
    gc.collect()
    return result


# -- sections ----------------------------------------------------------------------------------------


def sample_trials(repeats: int) -> list[TrialResult]:
    out = []
    for scene in SCENES:
        folder = SAMPLES / scene
        mcap = next(folder.glob("*.mcap"), None)
        if mcap is None or not (folder / "truth.json").exists():
            print(f"  (no sample session in {folder}: skipped)")
            continue
        doc = json.loads((folder / "truth.json").read_text())
        seed = int(doc.get("seed", 0))
        trial = load_scene(scene).perturbed(np.random.default_rng(seed))  # as record_session draws it
        same = all(
            np.allclose(h.centre, d["centre"], atol=1e-9)
            for h, d in zip(trial.handles(), doc["handles"], strict=True)
        )
        if not same:
            print(
                f"  WARNING: {scene} sample's handles differ from load_scene({scene!r}) perturbed by seed {seed}"
            )
        out.append(
            evaluate(f"{scene}/sample", scene, seed, "sample", mcap, folder / "truth.json", trial, repeats)
        )
    return out


def other_samples(repeats: int) -> list[TrialResult]:
    """Speed (and, with a baseline, sameness) on the sample sessions not named after a built-in
    scene (the reveal motions): every sample map is timed; their accuracy is not in section 2."""
    out = []
    for folder in sorted(p for p in SAMPLES.iterdir() if p.is_dir() and p.name not in SCENES):
        mcap = next(folder.glob("*.mcap"), None)
        if mcap is None:
            continue
        fused = fuse_session(open_session(mcap), FuseOptions())
        m, camera = fused.map, fused.T_world_camera[-1, :3, 3].copy()
        surface = m.surface_points()
        r = TrialResult(
            f"{folder.name}/sample",
            folder.name,
            0,
            "sample",
            [],
            [],
            [],
            [],
            [],
            math.nan,
            {},
            0,
            0,
            "",
            [],
            "",
        )
        try:
            t = time.perf_counter()
            fs = extract_regions(m, camera, surface_points=surface)
            r.cold_ms, r.stages, r.fs = 1000 * (time.perf_counter() - t), dict(fs.seconds), fs
            r.regions, r.frontiers = len(fs.regions), len(fs.frontiers)
            if BASE is not None:
                r.identical = same_result(fs, BASE.extract_regions(m, camera, surface_points=surface))
        except FrontierError as err:
            r.error = str(err)
        if not r.error:
            r.ms, split = time_extraction(m, camera, surface, repeats)
            r.ms_surface, r.ms_map = r.ms["new/surf"], r.ms["new/map"]
            r.split = {k: median_split(v) for k, v in split.items()}
        out.append(r)
        del fused, m
        gc.collect()
    return out


def recorded_trials(seeds: int, repeats: int, tmp: Path, keep: bool = False) -> list[TrialResult]:
    """Record (or, with ``keep``, reuse from ``tmp``) and evaluate every scene × seed."""
    out = []
    for scene in SCENES:
        base = load_scene(scene)
        for seed in range(seeds):
            t = time.perf_counter()
            folder = tmp / f"{scene}_{seed}"
            if keep and (folder / "truth.json").exists() and any(folder.glob("*.mcap")):
                path, trial, how = folder, base.perturbed(np.random.default_rng(seed)), "reused"
                frames = "cached"
            else:
                rec = record_session(base, folder, seed=seed, overwrite=True)
                path, trial, how, frames = rec.path, rec.scene, "recorded", str(rec.frames)
            t_rec = time.perf_counter() - t
            r = evaluate(
                f"{scene}/{seed}", scene, seed, "recorded", path, path / "truth.json", trial, repeats
            )
            if not keep:
                shutil.rmtree(path, ignore_errors=True)
            hid = [h for h in r.handles if h.hidden]
            print(
                f"  {scene:8s} seed {seed:2d}: {how} {frames} frames in {t_rec:.1f} s; "
                f"{r.regions} region(s), {r.frontiers} frontier(s); hidden handles "
                f"{sum(h.mahal['upright'] <= TARGET_MAHALANOBIS for h in hid)}/{len(hid)} hit"
                + (f"; ERROR {r.error}" if r.error else ""),
                flush=True,
            )
            out.append(r)
    return out


def report_speed(samples: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    rows = []
    for r in samples:
        st = r.stages
        rows.append(
            [
                r.name,
                r.cold_ms,
                min(r.ms_surface),
                med(r.ms_surface),
                pct(r.ms_surface, 90),
                med(r.ms_map),
                pct(r.ms_map, 90),
                f"{1000 * ORIGINAL_S[0] / med(r.ms_surface):.0f}× / {1000 * ORIGINAL_S[0] / med(r.ms_map):.0f}×",
                " ".join(f"{k[:4]} {1000 * v:.1f}" for k, v in st.items() if k != "total"),
            ]
        )
    for scene in SCENES:
        rs = [r for r in recorded if r.scene == scene and r.ms_surface]
        if not rs:
            continue
        a = [x for r in rs for x in r.ms_surface]
        b = [x for r in rs for x in r.ms_map]
        rows.append(
            [
                f"{scene}/seeds ×{len(rs)}",
                med([r.cold_ms for r in rs]),
                min(a),
                med(a),
                pct(a, 90),
                med(b),
                pct(b, 90),
                f"{1000 * ORIGINAL_S[0] / med(a):.0f}× / {1000 * ORIGINAL_S[0] / med(b):.0f}×",
                "",
            ]
        )
    reps = len(samples[0].ms_surface) if samples else 0
    table(
        f"1. SPEED of extract_regions on default maps, last fused camera, FrontierOptions() ({reps} calls/map)",
        [
            "map",
            "cold ms",
            "min ms (surf)",
            "median ms (surf)",
            "p90",
            "median ms (map)",
            "p90",
            "vs 9.6 s (surf/map)",
            "stages of the cold call [ms]",
        ],
        rows,
        note=(
            "(surf) = surface_points passed precomputed, as run_frontiers does with surface.ply;\n"
            "(map) = without: the map extracts its surface points (open3d extract_point_cloud + crop) on every call.\n"
            "Stages: surf(ace), tabl(e), clus(ters), regi(ons). Seed rows pool every seed's calls."
        ),
    )
    if samples:
        worst_s = max(med(r.ms_surface) for r in samples)
        worst_m = max(med(r.ms_map) for r in samples)
        targets.add(
            "speed: median ms/extraction, sample maps, surface passed (worst scene)",
            f"{worst_s:.0f} ms ({1000 * ORIGINAL_S[0] / worst_s:.0f}× faster than 9.6 s)",
            f"≤ {TARGET_MS:.0f} ms",
            worst_s <= TARGET_MS,
        )
        targets.add(
            "speed: median ms/extraction, sample maps, map extracts surface (worst)",
            f"{worst_m:.0f} ms",
            f"≤ {TARGET_MS:.0f} ms",
            worst_m <= TARGET_MS,
        )
    if recorded:
        allp = [x for r in recorded for x in r.ms_map]
        targets.add(
            "speed: p90 ms over every recorded seed's map (map extracts surface)",
            f"{pct(allp, 90):.0f} ms over {len(allp)} calls",
            f"≤ {TARGET_MS:.0f} ms",
            pct(allp, 90) <= TARGET_MS,
        )


def before_after_row(name: str, rs: list[TrialResult]) -> list[Any]:
    """One row of table 1b: the medians over the maps ``rs`` (wall and CPU ms), ratios, sameness."""
    t = {
        k: med([x for r in rs for x in r.ms.get(k, [])])
        for k in (f"{i}/{w}{c}" for i in ("base", "new") for w in ("surf", "map") for c in ("", "/cpu"))
    }
    same = [r.identical for r in rs if r.identical is not None]
    return [
        name,
        t["base/surf"],
        t["new/surf"],
        f"×{t['base/surf'] / t['new/surf']:.2f}",
        t["base/map"],
        t["new/map"],
        f"×{t['base/map'] / t['new/map']:.2f}",
        f"{t['base/surf/cpu']:.1f} → {t['new/surf/cpu']:.1f} (×{t['base/surf/cpu'] / t['new/surf/cpu']:.2f})",
        f"{t['base/map/cpu']:.1f} → {t['new/map/cpu']:.1f} (×{t['base/map/cpu'] / t['new/map/cpu']:.2f})",
        f"{sum(same)}/{len(same)}" if same else "-",
    ]


def report_before_after(maps: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    """This checkout against the baseline, timed interleaved on the same maps: medians, ratios and
    the stage split of each (issue 17's target: ≤ 50 ms median on every sample map, both ways)."""
    rows, split_rows = [], []
    pooled = [
        (f"{sc}/seeds ×{len(rs)}", rs)
        for sc in SCENES
        if (rs := [r for r in recorded if r.scene == sc and r.ms])
    ]
    for name, rs in [(r.name, [r]) for r in maps if r.ms] + pooled:
        rows.append(before_after_row(name, rs))
        if len(rs) == 1 and "base" in rs[0].split:
            b, n = rs[0].split["base"], rs[0].split["new"]
            split_rows.append(
                [name]
                + [
                    f"{1000 * b.get(k, 0):.1f} → {1000 * n.get(k, 0):.1f} (×{b.get(k, 0) / max(n.get(k, 0), 1e-9):.1f})"
                    for k in n
                ]
            )
    if BASE is None:
        print("\n(no --baseline: no before/after table)")
    else:
        table(
            "1b. BEFORE/AFTER: extract_regions median ms, baseline (--baseline) vs this checkout, interleaved",
            [
                "map",
                "base (surf)",
                "new (surf)",
                "ratio",
                "base (map)",
                "new (map)",
                "ratio",
                "CPU ms (surf)",
                "CPU ms (map)",
                "same regions",
            ],
            rows,
            note="same regions = frontier sets equal to the last bit (JSON, seconds aside); seeds rows pool every call; "
            "CPU ms = the process's CPU time per call (every thread), base → new: less sensitive to a loaded machine.",
        )
        keys = list(next((r.split["new"] for r in maps if r.split), {}))
        table(
            "1c. STAGE SPLIT before → after (median ms of the timed calls with the surface passed; ratio)",
            ["map", *keys],
            split_rows,
            note="surf(ace) = the 1 cm voxel filter (+ the map's extraction in the map way, not in this split); "
            "split = hollow clusters split into parts; regions = shadows and Gaussians.",
        )
    sample_maps = [r for r in maps if r.ms]
    for way, label in (("surf", "surface passed"), ("map", "map extracts its surface")):
        worst = max(sample_maps, key=lambda r: med(r.ms[f"new/{way}"]), default=None)
        if worst is None:
            continue
        w = med(worst.ms[f"new/{way}"])
        extra = ""
        if BASE is not None:
            ratios = [med(r.ms[f"base/{way}"]) / med(r.ms[f"new/{way}"]) for r in sample_maps]
            cpu = [med(r.ms[f"base/{way}/cpu"]) / med(r.ms[f"new/{way}/cpu"]) for r in sample_maps]
            extra = (
                f"; ratio to baseline {min(ratios):.2f}–{max(ratios):.2f} (CPU {min(cpu):.2f}–{max(cpu):.2f})"
            )
        targets.add(
            f"speed (issue 17): median ms, every sample map ({len(sample_maps)}), {label} (worst)",
            f"{w:.0f} ms ({worst.name}){extra}",
            f"≤ {TARGET17_MS:.0f} ms",
            w <= TARGET17_MS,
        )
    if BASE is not None:
        same = [r.identical for r in maps + recorded if r.identical is not None]
        targets.add(
            "before/after: frontier sets identical to the baseline's",
            rate(sum(same), len(same)),
            "100 %",
            all(same),
        )
    report_surface(maps, targets)


def report_surface(maps: list[TrialResult], targets: Targets) -> None:
    """The map's surface extraction alone, the baseline's against this checkout's (with --baseline)."""
    zc = [r for r in maps if "new/zc" in r.ms]
    if not zc:
        return
    table(
        "1d. SURFACE before → after: the map's zero crossings (surface_points' part in the map way), median ms",
        ["map", "base", "new", "ratio", "same points and normals"],
        [
            [
                r.name,
                med(r.ms["base/zc"]),
                med(r.ms["new/zc"]),
                f"×{med(r.ms['base/zc']) / med(r.ms['new/zc']):.2f}",
                "yes" if r.ms["same/zc"][0] else "NO",
            ]
            for r in zc
        ],
        note="mapping/surface.zero_crossings of each checkout on the map's grids; the map way of 1b times each "
        "checkout's own (TsdfMap.surface_points with its zero crossings).",
    )
    same_zc = [bool(r.ms["same/zc"][0]) for r in zc]
    targets.add(
        "before/after: surface points and normals identical to the baseline's",
        rate(sum(same_zc), len(same_zc)),
        "100 %",
        all(same_zc),
    )


def report_accuracy_before_after(
    samples: list[TrialResult], recorded: list[TrialResult], targets: Targets
) -> None:
    """Section 2–3's summary rows for the baseline (computed on the same maps, tables not printed)
    beside this checkout's."""
    if BASE is None:
        return
    before = Targets()
    bs = [r.base for r in samples if r.base is not None]
    br = [r.base for r in recorded if r.base is not None]
    with contextlib.redirect_stdout(io.StringIO()):
        report_handles(bs, br, before)
        report_faces(bs, br, before)
        report_tables(bs, br, before)
        report_boxes(bs, br, before)
    after = {n: v for n, v, *_ in targets.rows}
    rows = []
    for name, value, *_ in before.rows:
        if name.startswith(("accuracy", "boxes")):
            rows.append(
                [name, value, after.get(name, "-"), "same" if after.get(name) == value else "CHANGED"]
            )
    table(
        "2e. ACCURACY before/after (the baseline judged on the same maps)",
        ["row", "baseline", "this checkout", ""],
        rows,
    )
    targets.add(
        "before/after: accuracy rows unchanged",
        rate(sum(r[3] == "same" for r in rows), len(rows)),
        "100 %",
        all(r[3] == "same" for r in rows),
    )


def report_handles(samples: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    trials = samples + recorded
    rows = []
    groups: list[tuple[str, list[TrialResult]]] = [("samples (seed 0)", samples)]
    groups += [
        (f"{s} seeds 0..{max((r.seed for r in recorded), default=0)}", [r for r in recorded if r.scene == s])
        for s in SCENES
    ]
    groups.append(("all recorded", recorded))
    for label, rs in groups:
        hs = [h for r in rs for h in r.handles]
        hid = [h for h in hs if h.hidden]
        hits = [h for h in hid if h.mahal["upright"] <= TARGET_MAHALANOBIS]
        seen_hits = [h for h in hs if not h.hidden and h.mahal["upright"] <= TARGET_MAHALANOBIS]
        rows.append(
            [
                label,
                len(rs),
                sum(bool(r.error) for r in rs),
                sum(r.regions == 0 for r in rs if not r.error),
                len(hs),
                len(hid),
                sum(h.in_view == 0 for h in hid),
                sum(h.in_box for h in hid),
                sum(h.shadowed for h in hid),
                rate(len(hits), len(hid)),
                med([h.mahal["upright"] for h in hid]),
                max((h.mahal["upright"] for h in hid), default=math.nan),
                rate(sum(h.mahal_all <= TARGET_MAHALANOBIS for h in hid), len(hid)),
                rate(len(seen_hits), len(hs) - len(hid)),
            ]
        )
    table(
        "2a. HIDDEN HANDLES inside the 3σ ellipsoid of a kept region (default options: upright, regions=2)",
        [
            "trials",
            "n",
            "errors",
            "no region",
            "handles",
            "hidden",
            "never in view",
            "inside a box",
            "in a shadow",
            "hit (d_M ≤ 3)",
            "median d_M",
            "max d_M",
            "hit, any candidate region",
            "seen handles d_M ≤ 3",
        ],
        rows,
        note=(
            "hidden = no fused frame saw a pixel of the handle (SimWorld.visible_handle_pixels at each fused frame);\n"
            "never in view = its centre was outside every fused frame's image or depth range (hidden by the view, not\n"
            "an occluder); inside a box = inside a fitted box, whose voxels Alg. 1 leaves out of the regions;\n"
            "in a shadow = inside the shadow pyramid (camera through a frontier face's corners, behind the face);\n"
            "d_M = smallest Mahalanobis distance of the handle centre to a kept region; 'any candidate' = regions=1000."
        ),
    )
    by_scene = Counter()
    for r in trials:
        for h in r.handles:
            if not h.hidden:
                by_scene[(r.scene, h.obj)] += 1
    if by_scene:
        print(
            "  handles seen in some fused frame (not counted): "
            + ", ".join(f"{s}/{o} ×{n}" for (s, o), n in sorted(by_scene.items()))
        )
    misses = [h for r in trials for h in r.handles if h.hidden and h.mahal["upright"] > TARGET_MAHALANOBIS]
    if misses:
        tr = {r.name: r for r in trials}
        table(
            "2b. MISSED hidden handles (diagnosis)",
            [
                "trial",
                "object",
                "frames in view",
                "d_M kept",
                "d_M any",
                "|c - mean| m",
                "unknown",
                "in a shadow",
                "in a box",
                "regions",
                "table tilt°",
                "table z m",
                "dropped",
            ],
            [
                [
                    h.trial,
                    h.obj,
                    h.in_view,
                    h.mahal["upright"],
                    h.mahal_all,
                    h.nearest_mean,
                    h.unknown,
                    h.shadowed,
                    h.in_box,
                    tr[h.trial].regions,
                    tr[h.trial].table_tilt,
                    tr[h.trial].table_height,
                    "; ".join(f"{n}× {k}" for k, n in Counter(tr[h.trial].dropped).items())
                    or tr[h.trial].reason
                    or "-",
                ]
                for h in misses
            ],
        )
    for label, rs in [("samples", samples), ("recorded seeds", recorded)]:
        hid = [h for r in rs for h in r.handles if h.hidden]
        k = sum(h.mahal["upright"] <= TARGET_MAHALANOBIS for h in hid)
        if hid:
            targets.add(
                f"accuracy: hidden handles in a 3σ region, {label}", rate(k, len(hid)), "100 %", k == len(hid)
            )
    for s in SCENES:
        hid = [h for r in recorded if r.scene == s for h in r.handles if h.hidden]
        k = sum(h.mahal["upright"] <= TARGET_MAHALANOBIS for h in hid)
        n_seeds = len({r.seed for r in recorded if r.scene == s})
        if hid:
            targets.add(
                f"accuracy: hidden handles in a 3σ region, {s} ({n_seeds} seeds)",
                rate(k, len(hid)),
                "100 %",
                k == len(hid),
            )


def report_tables(samples: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    trials = samples + recorded
    rows = []
    for label, rs in [("samples", samples), *((s, [r for r in recorded if r.scene == s]) for s in SCENES)]:
        ok = [r for r in rs if not r.error]
        tilted = [r for r in ok if not r.table_tilt <= FrontierOptions().table_max_tilt_deg]
        flat = [r.table_height for r in ok if r.table_tilt <= FrontierOptions().table_max_tilt_deg]
        rows.append(
            [
                label,
                len(ok),
                rate(len(tilted), len(ok)),
                ", ".join(f"{r.name} {r.table_tilt:.0f}°" for r in tilted) or "-",
                med(flat),
                min(flat, default=math.nan),
                max(flat, default=math.nan),
            ]
        )
    table(
        "2d. TABLE planes found by the extraction (tilt of the normal from up; height below the camera)",
        [
            "trials",
            "n",
            f"tilted > {FrontierOptions().table_max_tilt_deg:.0f}°",
            "which",
            "median z m",
            "min",
            "max",
        ],
        rows,
        note=(
            "true support tops: bathroom counter 0.35 m (the open box's floor 0.36 m), kitchen table 0.00 m, shelf: the\n"
            "table 0.00 m (the objects stand on boards at 0.21 and 0.46 m)."
        ),
    )
    ok = [r for r in trials if not r.error]
    bad = [r for r in ok if not r.table_tilt <= FrontierOptions().table_max_tilt_deg]
    targets.add(
        f"accuracy: table plane within table_max_tilt_deg ({FrontierOptions().table_max_tilt_deg:.0f}°) of up",
        rate(len(ok) - len(bad), len(ok)),
        "100 %",
        not bad,
    )


def report_faces(samples: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    trials = samples + recorded
    rows = []
    for label, rs in [
        ("samples", samples),
        *((s, [r for r in recorded if r.scene == s]) for s in SCENES),
        ("all recorded", recorded),
    ]:
        fs = [f for r in rs for f in r.faces if f.method == "upright"]
        rows.append(
            [
                label,
                len(fs),
                rate(sum(f.d_real <= TARGET_FACE_M for f in fs), len(fs)),
                rate(sum(f.d_occluder <= TARGET_FACE_M for f in fs), len(fs)),
                rate(sum(f.d_any <= TARGET_FACE_M for f in fs), len(fs)),
                100 * med([f.d_real for f in fs]),
                100 * max((f.d_real for f in fs), default=math.nan),
                med([f.coverage for f in fs]),
                ", ".join(f"{k} {n}" for k, n in Counter(f.nearest for f in fs).most_common()),
            ]
        )
    table(
        "2c. FRONTIER FACES: face centre's distance to the true surface (default upright boxes, every frontier)",
        [
            "trials",
            "faces",
            "≤ 2 cm real (occl./support)",
            "≤ 2 cm occluder-role",
            "≤ 2 cm any object",
            "median cm",
            "max cm",
            "face area ≤ 2 cm",
            "nearest object",
        ],
        rows,
        note="face area ≤ 2 cm = median share of an 11×11 grid over the face within 2 cm of a real object's surface.",
    )
    bad = [f for r in trials for f in r.faces if f.method == "upright" and f.d_real > TARGET_FACE_M]
    if bad:
        print(
            "  faces > 2 cm from every real object: "
            + ", ".join(
                f"{f.trial} {100 * f.d_real:.1f} cm (nearest {f.nearest} {100 * f.d_any:.1f} cm)" for f in bad
            )
        )
    fs = [f for r in recorded + samples for f in r.faces if f.method == "upright"]
    k_real = sum(f.d_real <= TARGET_FACE_M for f in fs)
    k_occ = sum(f.d_occluder <= TARGET_FACE_M for f in fs)
    targets.add(
        "accuracy: frontier face centres ≤ 2 cm from a real object (occluder/support)",
        rate(k_real, len(fs)),
        "100 %",
        k_real == len(fs),
    )
    targets.add(
        "accuracy: frontier face centres ≤ 2 cm from an occluder-role object",
        rate(k_occ, len(fs)),
        "100 %",
        k_occ == len(fs),
    )


def report_boxes(samples: list[TrialResult], recorded: list[TrialResult], targets: Targets) -> None:
    trials = samples + recorded
    checks = Counter("ok" if r.clusters_checked.endswith("ok") else "mismatch" for r in trials if not r.error)
    bs = [b for r in trials for b in r.boxes]
    rows = []
    for meth in BOX_METHODS:
        mine = [b for b in bs if b.method == meth]
        rows.append(
            [
                meth,
                len(mine),
                med([b.iou_obj for b in mine]),
                med([b.iou_union for b in mine]),
                pct([b.iou_union for b in mine], 10),
                100 * med([b.centre_err for b in mine]),
                100 * med([b.extent_err for b in mine]),
                med([b.volume_ratio for b in mine]),
            ]
        )
    table(
        "3a. BOX METHODS vs the truth, every cluster of every trial",
        [
            "method",
            "clusters",
            "IoU vs majority object",
            "IoU vs covered objects",
            "p10",
            "centre err cm",
            "extent err cm",
            "volume / true",
        ],
        rows,
        note=(
            f"clusters rebuilt and matched to the extraction's upright boxes: {dict(checks)}; 'covered objects' = the\n"
            f"objects holding ≥ {100 * UNION_SHARE:.0f} % of the cluster's points (their upright hull box when several);"
            " errors are vs that box."
        ),
    )
    # Per scene and matched object (the upright method's cluster list).
    rows = []
    keyfn = {}
    for b in bs:
        keyfn.setdefault((b.scene, b.covered), []).append(b)
    for (scene, covered), group in sorted(keyfn.items()):
        row: list[Any] = [
            f"{scene}: {covered}",
            len({b.trial for b in group}),
            med([b.purity for b in group if b.method == "upright"]),
        ]
        for meth in BOX_METHODS:
            row.append(med([b.iou_union for b in group if b.method == meth]))
        for meth in BOX_METHODS:
            row.append(100 * med([b.extent_err for b in group if b.method == meth]))
        rows.append(row)
    table(
        "3b. BOX METHODS per scene and covered object(s): median IoU and extent error [cm]",
        [
            "cluster covers",
            "trials",
            "purity",
            *(f"IoU {m}" for m in BOX_METHODS),
            *(f"ext {m}" for m in BOX_METHODS),
        ],
        rows,
    )
    # Per-cluster wins and downstream rates.
    wins: Counter[str] = Counter()
    per_cluster: dict[tuple[str, str, int], dict[str, float]] = defaultdict(dict)
    for b in bs:
        per_cluster[(b.trial, b.covered, b.points)][b.method] = b.iou_union
    for d in per_cluster.values():
        if len(d) == len(BOX_METHODS):
            wins[max(d, key=lambda k: d[k])] += 1
    rows = []
    for meth in BOX_METHODS:
        hid = [h for r in trials for h in r.handles if h.hidden]
        k = sum(h.mahal[meth] <= TARGET_MAHALANOBIS for h in hid)
        fs = [f for r in trials for f in r.faces if f.method == meth]
        rows.append(
            [
                meth,
                wins[meth],
                rate(k, len(hid)),
                med([h.mahal[meth] for h in hid]),
                rate(sum(f.d_real <= TARGET_FACE_M for f in fs), len(fs)),
                100 * med([f.d_real for f in fs]),
                med([f.coverage for f in fs]),
                rate(sum(r.regions_by_method.get(meth, 0) > 0 for r in trials), len(trials)),
            ]
        )
    table(
        "3c. BOX METHODS downstream (samples + recorded seeds)",
        [
            "method",
            "best IoU (clusters)",
            "hidden handles hit",
            "median d_M",
            "faces ≤ 2 cm real",
            "face median cm",
            "face area ≤ 2 cm",
            "trials with a region",
        ],
        rows,
    )
    for meth in BOX_METHODS:
        miss = [h for r in trials for h in r.handles if h.hidden and h.mahal[meth] > TARGET_MAHALANOBIS]
        if miss:
            print(f"  {meth} misses: " + ", ".join(f"{h.trial} {h.obj} {h.mahal[meth]:.1f}" for h in miss))
    best = max(BOX_METHODS, key=lambda m: med([b.iou_union for b in bs if b.method == m]))
    targets.add(
        "boxes: closest to the truth (median IoU vs covered objects)",
        f"{best} ({', '.join(f'{m} {med([b.iou_union for b in bs if b.method == m]):.2f}' for m in BOX_METHODS)})",
        "info",
        None,
    )
    for meth in BOX_METHODS:
        hid = [h for r in trials for h in r.handles if h.hidden]
        k = sum(h.mahal[meth] <= TARGET_MAHALANOBIS for h in hid)
        targets.add(f"boxes: hidden handles in 3σ with box_method={meth}", rate(k, len(hid)), "info", None)


def bench_growth(args: argparse.Namespace, targets: Targets) -> None:
    scene = "kitchen"
    mcap = next((SAMPLES / scene).glob("*.mcap"))
    session = open_session(mcap)
    sizes: list[float | None] = (
        [0.012, 0.008, None] if args.quick else [0.016, 0.011, 0.008, None, 0.0045, 0.004]
    )
    truth = load_truth(SAMPLES / scene / "truth.json")
    rows = []
    xs, ys_s, ys_m = [], [], []
    # The finest maps need more than the default 1 GiB cap; allow up to half the available memory.
    max_bytes = max(1 << 30, min(4 << 30, mem_available() // 2))
    for v in sizes:
        try:
            t = time.perf_counter()
            fused = fuse_session(session, FuseOptions(voxel_size=v, max_bytes=max_bytes))
            t_fuse = time.perf_counter() - t
        except Exception as err:  # a refused map (memory) is reported, not fatal
            rows.append([fmt(v, 4), "-", "-", "-", "-", "-", "-", "-", "-", f"refused: {err}"])
            continue
        m = fused.map
        camera = fused.T_world_camera[-1, :3, 3]
        surface = m.surface_points()
        fs = extract_regions(m, camera, surface_points=surface)
        ms, _ = time_extraction(m, camera, surface, args.repeats)
        ms_s, ms_m = ms["new/surf"], ms["new/map"]
        n_vox = int(np.prod(m.shape))
        d_m = [
            min((r.mahalanobis(np.asarray(h["centre"])) for r in fs.regions), default=math.inf)
            for h in truth.handles
        ]
        hit = sum(d <= TARGET_MAHALANOBIS for d in d_m)
        xs.append(n_vox)
        ys_s.append(med(ms_s))
        ys_m.append(med(ms_m))
        rows.append(
            [
                f"{m.voxel_size * 1000:.2f}" + (" (default)" if v is None else ""),
                "×".join(map(str, m.shape)),
                n_vox,
                fused.summary["voxels"]["unknown"],
                len(surface),
                f"{m.nbytes / 2**30:.2f}",
                t_fuse,
                med(ms_s),
                med(ms_m),
                " ".join(f"{k[:4]} {1000 * s:.1f}" for k, s in fs.seconds.items() if k != "total"),
                f"{len(fs.boxes)} box, {len(fs.regions)} reg, {hit}/{len(truth.handles)} in 3σ, d_M "
                + "/".join(f"{d:.1f}" for d in d_m),
            ]
        )
        del fused, m, surface, fs
        gc.collect()
    note = ""
    if len(xs) >= 3:
        k_s = float(np.polyfit(np.log(xs), np.log(ys_s), 1)[0])
        k_m = float(np.polyfit(np.log(xs), np.log(ys_m), 1)[0])
        note = (
            f"fitted time ∝ voxels^k: k = {k_s:.2f} with surface passed, {k_m:.2f} without "
            f"(voxels ×{xs[-1] / xs[0]:.0f} → time ×{ys_s[-1] / ys_s[0]:.1f} / ×{ys_m[-1] / ys_m[0]:.1f})"
        )
        targets.add(
            "growth: time ∝ voxels^k (surface passed / map extracts it)",
            f"k = {k_s:.2f} / {k_m:.2f}",
            "info",
            None,
        )
        worst = max(ys_m)
        targets.add(
            f"growth: slowest median ms at the finest map ({xs[int(np.argmax(ys_m))]:,} voxels, map extracts surface)",
            f"{worst:.0f} ms",
            "info",
            None,
        )
    table(
        f"4. GROWTH with voxel count: {scene} sample session, default bounds, {args.repeats} calls per map",
        [
            "voxel mm",
            "shape",
            "voxels",
            "unknown",
            "surface pts",
            "volume GiB",
            "fuse s",
            "median ms (surf)",
            "median ms (map)",
            "stages [ms]",
            "result",
        ],
        rows,
        note=note,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run: 3 seeds, 5 calls, 3 voxel sizes")
    parser.add_argument(
        "--seeds", type=int, default=None, help="recorded seeds per built-in scene (default 10, quick 3)"
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed calls per map and variant (default 7, quick 5)"
    )
    parser.add_argument(
        "--cache", type=Path, default=None, help="keep the recorded sessions here between runs (reused)"
    )
    parser.add_argument(
        "--skip", action="append", default=[], choices=["samples", "seeds", "growth"], help="skip a part"
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="a checkout of the code before (e.g. a git worktree of an earlier commit): its frontiers package is "
        "timed interleaved with this one's on the same maps, and judged beside it",
    )
    args = parser.parse_args()
    args.seeds = args.seeds if args.seeds is not None else (3 if args.quick else 10)
    args.repeats = args.repeats or (5 if args.quick else 7)
    if args.seeds < 0 or args.repeats < 1:
        parser.error("--seeds must be ≥ 0 and --repeats ≥ 1")

    global BASE
    if args.baseline is not None:
        BASE = load_baseline(args.baseline.resolve())
    t_all = time.perf_counter()
    print(
        f"bench_frontiers: occlugrasp {occlugrasp_cli.__version__}, open3d {o3d.__version__}, {os.cpu_count()} CPUs, "
        f"load {os.getloadavg()[0]:.2f}; FrontierOptions() = {FrontierOptions()}; "
        f"{args.seeds} seeds per scene, {args.repeats} timed calls per map{' (--quick)' if args.quick else ''}; "
        f"baseline {args.baseline or 'none'}"
    )
    targets = Targets()
    samples: list[TrialResult] = []
    others: list[TrialResult] = []
    recorded: list[TrialResult] = []
    if "samples" not in args.skip:
        print("\nsample sessions ...", flush=True)
        samples = sample_trials(args.repeats)
        others = other_samples(args.repeats)
    if "seeds" not in args.skip and args.seeds > 0:
        print(f"\nrecording {len(SCENES)} scenes × {args.seeds} seeds (sweep) ...", flush=True)
        if args.cache is not None:
            args.cache.mkdir(parents=True, exist_ok=True)
            recorded = recorded_trials(args.seeds, args.repeats, args.cache, keep=True)
        else:
            with tempfile.TemporaryDirectory(prefix="bench_frontiers_") as td:
                recorded = recorded_trials(args.seeds, args.repeats, Path(td))
        # The recorded seed 0 must reproduce the sample session.
        for s in samples:
            r0 = next((r for r in recorded if r.scene == s.scene and r.seed == s.seed), None)
            if r0 is not None and s.fs is not None and r0.fs is not None:
                same = len(s.fs.regions) == len(r0.fs.regions) and all(
                    np.allclose(a.mean, b.mean, atol=1e-6)
                    for a, b in zip(s.fs.regions, r0.fs.regions, strict=True)
                )
                print(
                    f"  {s.scene}: recorded seed {s.seed} {'reproduces' if same else 'DIFFERS FROM'} the sample session's regions"
                )
    if samples or recorded:
        report_speed(samples + others, recorded, targets)
        report_before_after(samples + others, recorded, targets)
        report_handles(samples, recorded, targets)
        report_faces(samples, recorded, targets)
        report_tables(samples, recorded, targets)
        report_boxes(samples, recorded, targets)
        report_accuracy_before_after(samples, recorded, targets)
    if "growth" not in args.skip:
        bench_growth(args, targets)

    table(
        "SUMMARY",
        ["target", "measured", "threshold", "result"],
        [[n, v, th, "info" if ok is None else ("PASS" if ok else "FAIL")] for n, v, th, ok in targets.rows],
        note=f"total {time.perf_counter() - t_all:.0f} s; load {os.getloadavg()[0]:.2f}",
    )
    sys.exit(1 if any(ok is False for *_, ok in targets.rows) else 0)


if __name__ == "__main__":
    main()
