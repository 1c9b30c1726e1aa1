"""Benchmark of grasp handle detection (``occlugrasp_cli.grasping.handles``): speed, precision, recall.

Run: ``.venv/bin/python bench/bench_handles.py [--quick] [--seeds N] [--repeats 5] [--voxel 0.005]
[--reveal-cache DIR] [--reveal-seen side|all] [--no-free-space] [--skip speed|accuracy|reveal]
[--before DIR]``

Every section detects with ``is_free = free_space_lookup(map)`` of the fused map (the free space
behind a handle, ``detect_handles`` step 6) unless ``--no-free-space``.

Sections (times are medians, the machine is shared and noisy):

1. **Speed** on the fused surface of a simulated kitchen trial (seed 0) over the table around the
   objects, at a voxel fine enough for ≥ 100 k points: ``detect_handles`` at the defaults,
   repeated, with its per-step split, also with the quadric blocks and k-d tree queries on one
   thread. Target (issue 17): ≤ 0.2 s per call on a quiet machine (0.435 s before it).
2. **Precision and recall** on simulated views where handles are visible, made without the robot:
   for each built-in scene and seed 0..N-1 (``Scene.perturbed``), cameras are placed 0.5–0.7 m
   from each true handle on a ring of azimuths and elevations, looking at it; the views that see
   the most pixels of that handle (``DepthRenderer.visible_counts``) are rendered with the scene's
   Kinect noise and fused into one ``TsdfMap`` over the objects; the detector runs on its surface
   cloud (points + TSDF normals). A detection *matches* a true handle when its centre is within
   2 cm of the handle's axis segment, its axis within 15° and its radius within 5 mm. Precision =
   matched detections / detections; recall = seen handles (≥ ``--min-pixels`` pixels in some view)
   with a match / seen handles. Detections on other cylinder parts of objects (a spatula's base,
   a brush's head) are counted in their own column; they are real cylinders but count as false
   positives. Targets: precision ≥ 0.9, recall ≥ 0.9, and at least 20 seen handles.
3. **Precision and recall on the robot's own views** (issue 7's measure): ``occlugrasp sim record
   --motion reveal`` sessions of each built-in scene and seed 0..N-1 (``bench/sessions.py``,
   cached in ``--reveal-cache``, else recorded into a new temp folder; a cache is reused as long
   as the occlugrasp version matches, so don't reuse one made before a change of the views),
   fused the way the ``grasp`` stage does (``fuse_session(open_session(path))`` at the default
   options, so a voxel of ~4.5–6 mm over the whole observed workspace) and detected on
   ``surface_cloud()`` points + normals. A true handle (``truth.json``) is *seen* with ≥
   ``--reveal-pixels`` (400) in ``seen_handles(path)``: pixels of its side (not its caps) in a
   frame that shows ≥ 5 cm of the side, each 5 mm slice over ≥ 90° of arc (the docstring there
   says why); ``--reveal-seen all`` counts every pixel of the part instead, caps included. The
   matching and the columns are those of section 2. For each miss the table says how much of the
   handle any one frame saw and what became of its shells; for each false positive, what it sits
   on; and it lists the handles only the other seen rule counts. Targets: precision ≥ 0.9,
   recall ≥ 0.9, ≥ 20 seen handles.

``--before DIR`` (or ``--baseline DIR``: a checkout of an earlier commit, e.g. ``git worktree add
/tmp/base <commit>``) runs that code's ``detect_handles`` beside the current one: in section 1 the
calls alternate and the table adds its split and the speed-up; in sections 2 and 3 it detects on the
same clouds, its precision, recall and median call (both timed ``--repeats`` times in turn on each
cloud) are printed with the speed-up, and targets ask
the precision and recall to equal the current code's and count the trials with the same handles
(centre, axis and radius to 1 µm, the same inlier count).

``--seeds N`` sets the trials per scene of sections 2 and 3 (defaults 4 and 6, ``--quick`` 2 and 2).

A final table lists every target with PASS/FAIL; the exit code is 1 if any target fails.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import tempfile
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sessions import frame_sightings, handle_sightings, reveal_sessions, seen_handles
from tables import fmt, med, table

import occlugrasp_cli  # first: preloads libusb for open3d
from occlugrasp_cli.grasping import clearance as clearance_module
from occlugrasp_cli.grasping import fitting as fitting_module
from occlugrasp_cli.grasping.handles import Handle, HandleDetection, HandleOptions, detect_handles
from occlugrasp_cli.grasping.score import free_space_lookup
from occlugrasp_cli.mapping import fuse_session
from occlugrasp_cli.mapping.tsdf import Bounds, TsdfMap
from occlugrasp_cli.robot import look_at
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import BUILTIN_SCENES, Scene, SimWorld, load_scene

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

TARGET_SECONDS = 0.2  # issue 17 (on a quiet machine; 0.435 s before it)
TARGET_PRECISION = 0.9
TARGET_RECALL = 0.9
MIN_SEEN = 20
MATCH_DIST = 0.02  # [m] centre to the true axis segment
MATCH_ANGLE = math.radians(15.0)
MATCH_RADIUS = 0.005  # [m]


@dataclass(frozen=True)
class Cylinder:
    """A true cylinder part of a scene object: handle or not."""

    object: str
    part: int
    handle: bool
    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    length: float

    @property
    def label(self) -> str:
        return f"{self.object}[{self.part}]"

    def matches(self, centre: NDArray[np.float64], axis: NDArray[np.float64], radius: float) -> bool:
        t = float(np.clip((centre - self.centre) @ self.axis, -self.length / 2, self.length / 2))
        dist = float(np.linalg.norm(centre - (self.centre + t * self.axis)))
        angle = math.acos(min(1.0, abs(float(axis @ self.axis))))
        return dist <= MATCH_DIST and angle <= MATCH_ANGLE and abs(radius - self.radius) <= MATCH_RADIUS


def cylinders(scene: Scene) -> list[Cylinder]:
    out = []
    for obj in scene.objects:
        T_wo = obj.T_world_object
        for i, part in enumerate(obj.parts):
            if part.shape == "cylinder":
                T = T_wo @ part.T_object_part
                assert part.radius is not None and part.height is not None
                out.append(
                    Cylinder(
                        obj.name, i, part.handle, T[:3, 3].copy(), T[:3, 2].copy(), part.radius, part.height
                    )
                )
    return out


def classify(
    det: HandleDetection, cyl: list[Cylinder]
) -> tuple[set[str], int, list[tuple[Handle, Cylinder | None]]]:
    """Match detections to the true cylinders: the labels of the true handles matched, how many
    detections matched one, and the rest with the non-handle cylinder part each lies on (or None)."""
    true_handles = [c for c in cyl if c.handle]
    matched: set[str] = set()
    n_matched = 0
    unmatched: list[tuple[Handle, Cylinder | None]] = []
    for h in det.handles:
        hit = [c for c in true_handles if c.matches(h.centre, h.axis, h.radius)]
        if hit:
            n_matched += 1
            matched.update(c.label for c in hit)
            continue
        other = [c for c in cyl if not c.handle and c.matches(h.centre, h.axis, h.radius)]
        unmatched.append((h, other[0] if other else None))
    return matched, n_matched, unmatched


Detect = Callable[..., HandleDetection]


def load_baseline(root: Path) -> Detect:
    """``detect_handles`` of the checkout at ``root`` (e.g. a worktree of an earlier commit), imported
    as the package ``occlugrasp_baseline`` beside the current one; the package ``__init__`` files
    are skipped (stub packages), so only the handle modules and what they import are loaded."""
    name = "occlugrasp_baseline"
    for pkg, sub in ((name, ""), (f"{name}.grasping", "/grasping")):
        stub = types.ModuleType(pkg)
        stub.__path__ = [str(root / f"occlugrasp_cli{sub}")]
        sys.modules[pkg] = stub
    detect: Detect = importlib.import_module(f"{name}.grasping.handles").detect_handles
    return detect


def same_handles(a: HandleDetection, b: Any) -> bool:
    """Whether two detections found the same handles (centre, axis, radius to 1 µm / 1e-6, inliers)."""
    return len(a.handles) == len(b.handles) and all(
        x.inliers == y.inliers
        and np.allclose(x.centre, y.centre, rtol=0, atol=1e-6)
        and np.allclose(x.axis, y.axis, rtol=0, atol=1e-6)
        and abs(x.radius - y.radius) <= 1e-6
        for x, y in zip(a.handles, b.handles, strict=True)
    )


@dataclass
class Tally:
    """Precision / recall counts of one detector over the trials, and its call times [s]."""

    det: int = 0
    match: int = 0
    found: int = 0
    seen: int = 0
    same: int = 0  # trials with the same handles as the current code
    times: list[float] | None = None

    def add(self, det: Any, cyl: list[Cylinder], seen: list[Cylinder], seconds: float, same: bool) -> None:
        matched_truth, n_match, _ = classify(det, cyl)
        self.det += len(det.handles)
        self.match += n_match
        self.seen += len(seen)
        self.found += sum(c.label in matched_truth for c in seen)
        self.same += same
        self.times = (self.times or []) + [seconds]

    def line(self, label: str, trials: int) -> str:
        p = self.match / self.det if self.det else math.nan
        r = self.found / self.seen if self.seen else math.nan
        return (
            f"{label}: precision {fmt(p, 3)} ({self.match}/{self.det}), recall {fmt(r, 3)} "
            f"({self.found}/{self.seen}), "
            + (f"the current code's handles in {self.same}/{trials} trials, " if label != "current" else "")
            + f"median call {med(self.times or [math.nan]) * 1000:.0f} ms"
        )


def views_of(world: SimWorld, handle: Cylinder, n_views: int) -> tuple[list[NDArray[np.float64]], int]:
    """The ``n_views`` candidate camera poses that see the most pixels of ``handle``, and the most
    pixels any of them sees."""
    mesh = world.parts.index((handle.object, handle.part))
    scored: list[tuple[int, int, NDArray[np.float64]]] = []
    for dist in (0.5, 0.6, 0.7):
        for elev in (20.0, 40.0, 60.0):
            for az in np.arange(0.0, 360.0, 45.0) + 22.5 * (dist == 0.6):
                e, a = math.radians(elev), math.radians(az)
                eye = handle.centre + dist * np.array(
                    [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]
                )
                T = look_at(eye, handle.centre)
                scored.append((int(world.renderer.visible_counts(T)[mesh]), len(scored), T))
    scored.sort(key=lambda s: (-s[0], s[1]))
    best = [s for s in scored[:n_views] if s[0] > 0]
    return [s[2] for s in best], (best[0][0] if best else 0)


def object_bounds(scene: Scene, margin: float = 0.2) -> Bounds:
    """A box around the graspable objects' cylinders, down to just below the table top."""
    cyl = [c for c in cylinders(scene) if scene.object(c.object).role == "graspable"]
    pts = np.array([c.centre for c in cyl])
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    lo[2] = max(lo[2], -0.01)
    return Bounds(tuple(lo), tuple(hi))


def fuse_views(
    world: SimWorld, poses: list[NDArray[np.float64]], bounds: Bounds, voxel: float, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64], TsdfMap]:
    """The views rendered with noise and fused: surface points (N, 3) [m], normals (N, 3), the map."""
    m = TsdfMap(bounds, voxel, max_bytes=2 << 30)
    intr = world.scene.camera.intrinsics
    for T in poses:
        m.integrate_depth(world.renderer.render(T, rng), intr, T)
    cloud = m.surface_cloud()
    return np.asarray(cloud.points), np.asarray(cloud.normals), m


# -- 1. speed ------------------------------------------------------------------------------------------


def single_threaded(detect: Detect) -> Detect:
    """``detect`` with the current code's quadric blocks and k-d tree queries on one thread."""

    def run(*args: Any, **kwargs: Any) -> HandleDetection:
        workers = fitting_module._WORKERS, clearance_module._WORKERS
        fitting_module._WORKERS, clearance_module._WORKERS = 1, 1
        try:
            return detect(*args, **kwargs)
        finally:
            fitting_module._WORKERS, clearance_module._WORKERS = workers

    return run


class QueryClock:
    """Times the k-d tree neighbour queries (``knn``) of the handle modules of a package: those of
    step 1 (the neighbourhoods) and of step 4 (the clearance), seconds per call of the detector."""

    def __init__(self, package: str) -> None:
        self.modules = (
            sys.modules[f"{package}.grasping.handles"],
            sys.modules[f"{package}.grasping.clearance"],
        )
        self.spent: dict[str, list[float]] = {"neighbourhoods": [], "clearance": []}

    def run(self, detect: Detect, *args: Any, **kwargs: Any) -> HandleDetection:
        """``detect(*args, **kwargs)`` with its queries timed."""
        knn = self.modules[1].knn
        spent = dict.fromkeys(self.spent, 0.0)

        def timed(step: str) -> Callable[..., Any]:
            def query(*a: Any, **k: Any) -> Any:
                t = time.perf_counter()
                try:
                    return knn(*a, **k)
                finally:
                    spent[step] += time.perf_counter() - t

            return query

        self.modules[0].knn, self.modules[1].knn = timed("neighbourhoods"), timed("clearance")
        try:
            return detect(*args, **kwargs)
        finally:
            self.modules[0].knn = self.modules[1].knn = knn
            for step, seconds in spent.items():
                self.spent[step].append(seconds)


def bench_speed(args: argparse.Namespace, targets: list[tuple[str, str, str, bool | None]]) -> None:
    scene = load_scene("kitchen").perturbed(np.random.default_rng(0))
    world = SimWorld(scene)
    poses: list[NDArray[np.float64]] = []
    for c in cylinders(scene):
        if c.handle:
            poses += views_of(world, c, 3)[0]
    b = object_bounds(scene, margin=0.25)
    t = time.perf_counter()
    P, N, m = fuse_views(world, poses, b, args.speed_voxel, np.random.default_rng(1))
    free = free_space_lookup(m) if args.free_space else None
    t_fuse = time.perf_counter() - t
    print(
        f"\nspeed cloud: kitchen seed 0, {len(poses)} views fused at {args.speed_voxel * 1000:g} mm over "
        f"{np.round(b.extent, 2).tolist()} m in {t_fuse:.1f} s: {len(P):,} surface points"
    )
    # The variants timed in turn, call by call (the machine's load drifts: ratios hold).
    variants: dict[str, Detect] = {
        "current": detect_handles,
        "current, 1 thread": single_threaded(detect_handles),
    }
    if args.baseline_detect is not None:
        variants = {"baseline": args.baseline_detect, **variants}
    for detect in variants.values():
        detect(P, N, rng=np.random.default_rng(0), is_free=free)  # warm-up
    runs: dict[str, list[Any]] = {k: [] for k in variants}
    walls: dict[str, list[float]] = {k: [] for k in variants}
    clocks = {k: QueryClock("occlugrasp_baseline" if k == "baseline" else "occlugrasp_cli") for k in variants}
    for k in range(args.repeats):
        for name, detect in variants.items():
            t = time.perf_counter()
            runs[name].append(clocks[name].run(detect, P, N, rng=np.random.default_rng(k), is_free=free))
            walls[name].append(time.perf_counter() - t)
    steps = list(runs["current"][0].seconds)
    rows = [[s, *(med([r.seconds[s] for r in runs[v]]) * 1000 for v in variants)] for s in steps]
    for q, step in (("neighbourhoods", "sample"), ("clearance", "clearance")):
        rows.append(
            [
                f"  of which k-d tree queries, {q} ({step})",
                *(med(clocks[v].spent[q]) * 1000 for v in variants),
            ]
        )
    rows.append(["wall time of the call", *(med(walls[v]) * 1000 for v in variants)])
    note = "counts (first call): " + ", ".join(f"{k} {fmt(v)}" for k, v in runs["current"][0].counts.items())
    if "baseline" in variants:
        same = sum(same_handles(a, b) for a, b in zip(runs["current"], runs["baseline"], strict=True))
        ratios = [med(walls["baseline"]) / med(walls[v]) for v in variants]
        rows.append(["speed-up (baseline / variant)", *ratios])
        note += f"\nbaseline {args.baseline}: the same handles in {same}/{args.repeats} calls"
        for v in variants:
            if v != "baseline":
                targets.append(
                    (f"speed: {v} vs baseline", f"{ratios[list(variants).index(v)]:.2f}×", "", None)
                )
    table(
        f"1. detect_handles speed on {len(P):,} points, median of {args.repeats} calls [ms], load "
        f"{os.getloadavg()[0]:.2f}",
        ["step", *variants],
        rows,
        note=note,
    )
    wall = med(walls["current"])
    targets.append(
        (
            f"speed: median call on {len(P):,} points",
            f"{wall:.3f} s",
            f"≤ {TARGET_SECONDS} s",
            wall <= TARGET_SECONDS,
        )
    )
    if len(P) < 100_000:
        targets.append(("speed: cloud size", f"{len(P):,}", "~100 k", None))


# -- 2. precision / recall -------------------------------------------------------------------------------


def compare(
    args: argparse.Namespace,
    tallies: tuple[Tally, Tally],
    det: HandleDetection,
    inputs: tuple[NDArray[np.float64], NDArray[np.float64], int, Any],
    cyl: list[Cylinder],
    seen: list[Cylinder],
    seconds: float,
) -> None:
    """Tally the current detection and, with ``--before``, the before-code's on the same inputs
    (points, normals, seed, is_free; its default options: the current ``HandleOptions`` is another
    class there). With it, both are timed again ``--repeats`` times, call by call in turn (the
    machine's load drifts), and their median calls are tallied."""
    if args.baseline_detect is None:
        tallies[0].add(det, cyl, seen, seconds, True)
        return
    P, N, seed, free = inputs
    walls: tuple[list[float], list[float]] = ([], [])
    for _ in range(args.repeats):
        t = time.perf_counter()
        base = args.baseline_detect(P, N, None, rng=np.random.default_rng(seed), is_free=free)
        walls[1].append(time.perf_counter() - t)
        t = time.perf_counter()
        detect_handles(P, N, rng=np.random.default_rng(seed), is_free=free)
        walls[0].append(time.perf_counter() - t)
    tallies[0].add(det, cyl, seen, med(walls[0]), True)
    tallies[1].add(base, cyl, seen, med(walls[1]), same_handles(det, base))


def baseline_note(args: argparse.Namespace, tallies: tuple[Tally, Tally], trials: int) -> str:
    if args.baseline_detect is None:
        return ""
    return (
        "\n"
        + tallies[0].line("current", trials)
        + "\n"
        + tallies[1].line(f"baseline {args.baseline}", trials)
        + "\nspeed-up of the median call (baseline / current): "
        + f"{med(tallies[1].times or [math.nan]) / med(tallies[0].times or [math.nan]):.2f}×"
    )


def baseline_targets(
    args: argparse.Namespace,
    tallies: tuple[Tally, Tally],
    targets: list[tuple[str, str, str, bool | None]],
    prefix: str,
) -> None:
    """With ``--baseline``: precision and recall the same as the baseline's (a target)."""
    if args.baseline_detect is None:
        return
    cur, base = tallies
    same = (cur.match, cur.det, cur.found, cur.seen) == (base.match, base.det, base.found, base.seen)
    measured = (
        f"{cur.match}/{cur.det}, {cur.found}/{cur.seen} vs {base.match}/{base.det}, {base.found}/{base.seen}"
    )
    targets.append((f"{prefix}precision and recall as the baseline's", measured, "equal", same))
    n = len(cur.times or [])
    targets.append((f"{prefix}trials with the baseline's handles", f"{base.same}/{n}", "", None))
    ratio = med(base.times or [math.nan]) / med(cur.times or [math.nan])
    targets.append((f"{prefix}median call vs the baseline's", f"{ratio:.2f}× faster", "", None))


def bench_accuracy(args: argparse.Namespace, targets: list[tuple[str, str, str, bool | None]]) -> None:
    rows = []
    n_det = n_match = n_other = n_seen = n_found = 0
    misses: list[str] = []
    false_pos: list[str] = []
    times = []
    options = HandleOptions()
    tallies = (Tally(), Tally())
    for name in BUILTIN_SCENES:
        for seed in range(args.seeds):
            scene = load_scene(name).perturbed(np.random.default_rng(seed))
            world = SimWorld(scene)
            cyl = cylinders(scene)
            true_handles = [c for c in cyl if c.handle]
            poses: list[NDArray[np.float64]] = []
            seen: list[Cylinder] = []
            for c in true_handles:
                views, pixels = views_of(world, c, args.views)
                poses += views
                if pixels >= args.min_pixels:
                    seen.append(c)
            P, N, m = fuse_views(
                world, poses, object_bounds(scene), args.voxel, np.random.default_rng(1000 + seed)
            )
            t = time.perf_counter()
            free = free_space_lookup(m) if args.free_space else None
            det = detect_handles(P, N, options, rng=np.random.default_rng(seed), is_free=free)
            times.append(time.perf_counter() - t)
            compare(args, tallies, det, (P, N, seed, free), cyl, seen, times[-1])
            matched_truth, det_match, unmatched = classify(det, cyl)
            det_other = sum(other is not None for _, other in unmatched)
            for h, other in unmatched:
                if other is not None:
                    false_pos.append(f"{name}/{seed} {h.id} on {other.label} (r {h.radius * 1000:.1f} mm)")
                else:
                    false_pos.append(
                        f"{name}/{seed} {h.id} at {np.round(h.centre, 3).tolist()} axis "
                        f"{np.round(h.axis, 2).tolist()} r {h.radius * 1000:.1f} mm"
                    )
            found_seen = [c for c in seen if c.label in matched_truth]
            for c in seen:
                if c.label not in matched_truth:
                    misses.append(f"{name}/{seed} {c.label} (r {c.radius * 1000:.0f} mm)")
            n_det += len(det.handles)
            n_match += det_match
            n_other += det_other
            n_seen += len(seen)
            n_found += len(found_seen)
            rows.append(
                [
                    f"{name} seed {seed}",
                    len(poses),
                    len(P),
                    det.counts["shells"],
                    len(true_handles),
                    len(seen),
                    len(found_seen),
                    len(det.handles),
                    det_match,
                    det_other,
                    len(det.handles) - det_match - det_other,
                    times[-1] * 1000,
                ]
            )
    precision = n_match / n_det if n_det else math.nan
    recall = n_found / n_seen if n_seen else math.nan
    rows.append(
        [
            "total",
            "",
            "",
            "",
            "",
            n_seen,
            n_found,
            n_det,
            n_match,
            n_other,
            n_det - n_match - n_other,
            med(times) * 1000,
        ]
    )
    table(
        f"2. precision / recall on fused simulated views ({args.views} views per handle, voxel "
        f"{args.voxel * 1000:g} mm)",
        [
            "trial",
            "views",
            "points",
            "shells",
            "handles",
            "seen",
            "found",
            "detections",
            "matched",
            "other cyl.",
            "other FP",
            "ms",
        ],
        rows,
        note=(
            f"precision {fmt(precision, 3)} = matched / detections; recall {fmt(recall, 3)} = found / seen "
            f"(seen: ≥ {args.min_pixels} pixels of the handle in its best view); last row ms = median.\n"
            "other cyl. = detections on a non-handle cylinder part (counted as false positives)."
            + ("\nmissed: " + "; ".join(misses) if misses else "")
            + ("\nfalse positives: " + "; ".join(false_pos) if false_pos else "")
            + baseline_note(args, tallies, len(times))
        ),
    )
    baseline_targets(args, tallies, targets, "")
    targets.append(("precision", fmt(precision, 3), f"≥ {TARGET_PRECISION}", precision >= TARGET_PRECISION))
    targets.append(("recall", fmt(recall, 3), f"≥ {TARGET_RECALL}", recall >= TARGET_RECALL))
    targets.append(("seen handles", str(n_seen), f"≥ {MIN_SEEN}", n_seen >= MIN_SEEN))


# -- 3. precision / recall on reveal sessions ----------------------------------------------------------


def truth_cylinders(truth: dict) -> list[Cylinder]:
    """The cylinder parts of a session's ``truth.json``, in world coordinates."""
    out = []
    for obj in truth["objects"]:
        for i, part in enumerate(obj["parts"]):
            if part["shape"] == "cylinder":
                T = np.asarray(part["T_world_part"], dtype=float)
                out.append(
                    Cylinder(
                        obj["name"],
                        i,
                        bool(part["handle"]),
                        T[:3, 3],
                        T[:3, 2],
                        part["radius"],
                        part["height"],
                    )
                )
    return out


def nearest_part(truth: dict, point: NDArray[np.float64]) -> str:
    """``object[part] shape`` of the truth part whose surface is nearest ``point``, with the distance."""
    best = (math.inf, "nothing")
    for obj in truth["objects"]:
        for i, part in enumerate(obj["parts"]):
            T = np.asarray(part["T_world_part"], dtype=float)
            q = T[:3, :3].T @ (point - T[:3, 3])  # in the part's frame
            if part["shape"] == "box":
                half = np.asarray(part["size"], dtype=float) / 2
                out = np.maximum(np.abs(q) - half, 0.0)
                d = float(np.linalg.norm(out)) if out.any() else -float(np.min(half - np.abs(q)))
            elif part["shape"] == "cylinder":
                rho, h = math.hypot(q[0], q[1]), part["height"] / 2
                d = float(np.hypot(max(rho - part["radius"], 0.0), max(abs(q[2]) - h, 0.0)))
                if rho < part["radius"] and abs(q[2]) < h:
                    d = -min(part["radius"] - rho, h - abs(q[2]))
            else:
                continue
            if abs(d) < abs(best[0]):
                best = (d, f"{obj['name']}[{i}] {part['shape']}")
    return f"{best[1]} ({best[0] * 1000:+.0f} mm from its surface)"


def miss_reason(c: Cylinder, det: HandleDetection, options: HandleOptions) -> str:
    """What became of a missed handle's shells."""
    near = [h for h in det.handles if c.matches(h.centre, h.axis, c.radius)]
    if near:
        return f"detected with radius {near[0].radius * 1000:.1f} mm"
    shells = [s for s in det.shells if c.matches(s.centre, s.axis, s.radius)]
    if not shells:
        return "no shell on it passed the quadric, circle and clearance tests"
    t = np.array([(s.centre - c.centre) @ c.axis for s in shells])
    span = float(np.ptp(t)) + options.neighbourhood_radius
    if len(shells) >= options.min_inliers and span < options.min_length:
        return (
            f"{len(shells)} shells spanning {span * 100:.1f} cm (with the neighbourhood), shorter than "
            f"min_length {options.min_length * 100:g} cm"
        )
    return f"{len(shells)} shells on it, not {options.min_inliers} aligned"


def bench_reveal(args: argparse.Namespace, targets: list[tuple[str, str, str, bool | None]]) -> None:
    cache = args.reveal_cache or Path(tempfile.mkdtemp(prefix="bench-reveal-"))
    print(f"\nreveal sessions in {cache}:")
    paths = reveal_sessions(cache, tuple(BUILTIN_SCENES), range(args.reveal_seeds))
    side_only = args.reveal_seen == "side"
    options = HandleOptions()
    rows = []
    n_det = n_match = n_other = n_seen = n_found = 0
    misses: list[str] = []
    false_pos: list[str] = []
    not_seen: list[str] = []  # handles the other rule counts as seen, this one doesn't
    times = []
    tallies = (Tally(), Tally())
    for path in paths:
        truth = json.loads((path / "truth.json").read_text())
        fused = fuse_session(open_session(path))
        cloud = fused.map.surface_cloud()
        P, N = np.asarray(cloud.points), np.asarray(cloud.normals)
        t = time.perf_counter()
        free = free_space_lookup(fused.map) if args.free_space else None
        det = detect_handles(P, N, options, rng=np.random.default_rng(truth["seed"]), is_free=free)
        times.append(time.perf_counter() - t)
        cyl = truth_cylinders(truth)
        true_handles = [c for c in cyl if c.handle]
        frames = list(frame_sightings(path))  # renders every frame: once for all three uses
        pixels = seen_handles(path, side_only=side_only, frames=frames)
        seen = [c for c in true_handles if pixels.get(c.object, 0) >= args.reveal_pixels]
        compare(args, tallies, det, (P, N, truth["seed"], free), cyl, seen, times[-1])
        matched_truth, det_match, unmatched = classify(det, cyl)
        det_other = sum(other is not None for _, other in unmatched)
        for h, other in unmatched:
            where = f"{path.name} {h.id} at {np.round(h.centre, 3).tolist()} r {h.radius * 1000:.1f} mm, " + (
                f"{h.length * 100:.0f} cm, {h.inliers} shells"
            )
            if other is not None:
                false_pos.append(f"{where}: on the non-handle cylinder {other.label}")
            else:
                false_pos.append(f"{where}: on {nearest_part(truth, h.centre)}")
        found_seen = [c for c in seen if c.label in matched_truth]
        missed = [c for c in seen if c.label not in matched_truth]
        other_rule = seen_handles(path, side_only=not side_only, frames=frames)
        unseen = [
            c for c in true_handles if c not in seen and other_rule.get(c.object, 0) >= args.reveal_pixels
        ]
        if missed or unseen:
            sights = handle_sightings(path, frames)
            for c in missed + unseen:
                s = sights[c.object]
                line = (
                    f"{path.name} {c.label} (r {c.radius * 1000:.0f} mm, {c.length * 100:.0f} cm; at most "
                    f"{s.pixels} px of the part, {s.side_pixels} px of its side and {s.side_length * 100:.1f} "
                    f"cm of side in a frame): "
                )
                if c in missed:
                    misses.append(line + miss_reason(c, det, options))
                else:
                    not_seen.append(line + ("detected" if c.label in matched_truth else "not detected"))
        n_det += len(det.handles)
        n_match += det_match
        n_other += det_other
        n_seen += len(seen)
        n_found += len(found_seen)
        rows.append(
            [
                path.name,
                fused.summary["frames"]["used"],
                fused.map.voxel_size * 1000,
                len(P),
                det.counts["shells"],
                len(true_handles),
                len(seen),
                len(found_seen),
                len(det.handles),
                det_match,
                det_other,
                len(det.handles) - det_match - det_other,
                times[-1] * 1000,
            ]
        )
    precision = n_match / n_det if n_det else math.nan
    recall = n_found / n_seen if n_seen else math.nan
    n_fp = n_det - n_match - n_other
    rows.append(
        ["total", "", "", "", "", "", n_seen, n_found, n_det, n_match, n_other, n_fp, med(times) * 1000]
    )
    rule = (
        f"≥ {args.reveal_pixels} side pixels in a frame that shows ≥ 5 cm of the side (5 mm slices over ≥ 90°)"
        if side_only
        else f"≥ {args.reveal_pixels} pixels of the handle part, caps included, in some frame"
    )
    table(
        f"3. precision / recall on reveal sessions fused at the defaults ({len(paths)} sessions, seeds "
        f"0-{args.reveal_seeds - 1})",
        [
            "session",
            "frames",
            "voxel mm",
            "points",
            "shells",
            "handles",
            "seen",
            "found",
            "detections",
            "matched",
            "other cyl.",
            "other FP",
            "ms",
        ],
        rows,
        note=(
            f"precision {fmt(precision, 3)} = matched / detections; recall {fmt(recall, 3)} = found / seen "
            f"(seen: {rule}; seen_handles(side_only={side_only})); last row ms = median.\n"
            "other cyl. = detections on a non-handle cylinder part (counted as false positives)."
            + ("\nmissed:\n  " + "\n  ".join(misses) if misses else "")
            + ("\nfalse positives:\n  " + "\n  ".join(false_pos) if false_pos else "")
            + (
                f"\nseen by the other rule (side_only={not side_only}) only, not counted:\n  "
                + "\n  ".join(not_seen)
                if not_seen
                else ""
            )
            + baseline_note(args, tallies, len(times))
        ),
    )
    baseline_targets(args, tallies, targets, "reveal: ")
    targets.append(
        ("reveal: precision", fmt(precision, 3), f"≥ {TARGET_PRECISION}", precision >= TARGET_PRECISION)
    )
    targets.append(("reveal: recall", fmt(recall, 3), f"≥ {TARGET_RECALL}", recall >= TARGET_RECALL))
    targets.append(("reveal: seen handles", str(n_seen), f"≥ {MIN_SEEN}", n_seen >= MIN_SEEN))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run: fewer seeds and repeats")
    parser.add_argument(
        "--seeds", type=int, default=None, help="trials per scene (default 4 in section 2, 6 in 3; quick 2)"
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="calls timed for speed, and per cloud with --before (default 5, quick 3)",
    )
    parser.add_argument("--views", type=int, default=3, help="views per handle")
    parser.add_argument("--voxel", type=float, default=0.005, help="TSDF voxel for accuracy [m]")
    parser.add_argument("--speed-voxel", type=float, default=0.003, help="TSDF voxel of the speed cloud [m]")
    parser.add_argument("--min-pixels", type=int, default=200, help="pixels for a handle to count as seen")
    parser.add_argument(
        "--reveal-cache",
        type=Path,
        default=None,
        help="folder of cached reveal sessions, recorded there when missing (default: a new temp folder)",
    )
    parser.add_argument(
        "--reveal-seen",
        choices=["side", "all"],
        default="side",
        help="section 3's seen rule: side pixels over ≥ 5 cm of side (default), or every handle pixel",
    )
    parser.add_argument(
        "--reveal-pixels", type=int, default=400, help="pixels for a handle to count as seen in section 3"
    )
    parser.add_argument(
        "--no-free-space",
        dest="free_space",
        action="store_false",
        help="detect on points and normals alone (no is_free lookup of the fused map)",
    )
    parser.add_argument(
        "--before",
        "--baseline",
        dest="baseline",
        type=Path,
        default=None,
        help="a checkout of an earlier commit (e.g. a git worktree): its detect_handles is timed and "
        "scored beside the current one",
    )
    parser.add_argument(
        "--skip", action="append", default=[], choices=["speed", "accuracy", "reveal"], help="skip a section"
    )
    args = parser.parse_args()
    args.reveal_seeds = args.seeds or (2 if args.quick else 6)
    args.seeds = args.seeds or (2 if args.quick else 4)
    args.repeats = args.repeats or (3 if args.quick else 5)
    args.baseline_detect = None if args.baseline is None else load_baseline(args.baseline.resolve())
    if args.seeds < 1 or args.repeats < 1 or args.views < 1:
        parser.error("counts must be ≥ 1")
    t_all = time.perf_counter()
    print(
        f"bench_handles: occlugrasp {occlugrasp_cli.__version__}, open3d {o3d.__version__}, {os.cpu_count()} CPUs, "
        f"load {os.getloadavg()[0]:.2f}{' (--quick)' if args.quick else ''}"
    )
    targets: list[tuple[str, str, str, bool | None]] = []
    if "speed" not in args.skip:
        bench_speed(args, targets)
    if "accuracy" not in args.skip:
        bench_accuracy(args, targets)
    if "reveal" not in args.skip:
        bench_reveal(args, targets)
    if args.quick:
        targets = [
            t if not t[0].endswith("seen handles") else (t[0], t[1], t[2] + " (full run)", None)
            for t in targets
        ]
    table(
        "SUMMARY",
        ["target", "measured", "threshold", "result"],
        [[n, v, th, "info" if ok is None else ("PASS" if ok else "FAIL")] for n, v, th, ok in targets],
        note=f"total {time.perf_counter() - t_all:.0f} s; load {os.getloadavg()[0]:.2f}",
    )
    sys.exit(1 if any(ok is False for *_, ok in targets) else 0)


if __name__ == "__main__":
    main()
