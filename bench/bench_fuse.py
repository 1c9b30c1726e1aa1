"""Benchmark of TSDF fusion (``occlugrasp_cli.mapping``): speed, growth, accuracy and real-data consistency.

Run: ``.venv/bin/python bench/bench_fuse.py [--quick] [--repeats 5] [--rounds 3] [--skip SECTION]``

Sections (every ratio is against a baseline measured in the same run, because the machine is
shared and noisy; times are medians):

1. **Speed** on a simulated kitchen session recorded into a temp dir with a joint-waypoint motion
   (≥ 60 frames of 640×480; ``--quick``: the 21-frame sweep). ``fuse_session`` at the default
   settings, repeated: end-to-end frames/s of the frame loop (read, decode, pose, integrate) and its
   split from the summary's ``seconds``, plus the whole stage (``open_session`` + bounds + loop +
   class counts) and the cached CLI stage ``run_fuse`` with its artifact writes. Baseline: raw
   open3d ``UniformTSDFVolume.integrate`` (same length, resolution, truncation and origin as our map;
   RGBD image and extrinsic built beforehand from the same depth) against ``TsdfMap.integrate`` on the
   same pre-decoded frames, interleaved frame by frame, order alternating; ratio ours / raw.
   With ``--baseline DIR`` (a checkout of the code before a change, e.g. a git worktree), section 1c
   times that tree against this one in the same run (whole stage, frame loop and integrate,
   interleaved) and checks that both fuse bit-identical grids.
2. **Growth** over the same bounds at several resolutions (voxels along the longest side):
   integrate ms/frame (ours and raw, interleaved), class-count extraction, surface points and mesh
   extraction, volume memory (``TsdfMap.nbytes`` and measured RSS growth from ``/proc/self/statm``),
   ratios against the smallest resolution and a fitted exponent (time ∝ voxels^k).
3. **Accuracy** on the three sample sessions plus more seeds per built-in scene recorded into a temp
   dir (sweep), against ``truth_mesh.ply``: distance of ``TsdfMap.surface_points()`` (what
   ``surface.ply`` holds) to the true surface (``RaycastingScene.compute_distance``) in m and voxels;
   the fraction of free voxels whose centres lie inside a true part. ``truth_mesh.ply`` is a union of
   closed part meshes that overlap where parts touch, so ray-parity occupancy on the merged mesh is
   unreliable: the mesh is split into its connected components (one closed mesh per part) and each
   part is tested on its own (the merged-mesh count is printed beside it to show the difference).
   Repeated at finer voxels over explicit bounds around the objects to show the trend.
4. **Real data** (3dmatch-studyroom, 5 Kinect frames posed by /tf): fuse at the defaults (and at a
   finer voxel when memory allows), render depth from ``TsdfMap.mesh()`` at each frame's pose with
   pinhole rays through pixel centres ``x = (u - cx) / fx`` (the convention of open3d's integrator,
   which rounds ``u = fx·x/z + cx`` to the nearest pixel) and compare with the measured depth over
   pixels with both.

A final table lists every target with its measured value and PASS/FAIL; the exit code is 1 if any
target fails.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import math
import os
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tables import fmt, med, mem_available, table

import occlugrasp_cli  # first: preloads libusb for open3d
from occlugrasp_cli.mapping import FuseOptions, fuse_session
from occlugrasp_cli.mapping.fusion import DEFAULT_RESOLUTION, FuseResult
from occlugrasp_cli.mapping.tsdf import BLOCK, BYTES_PER_VOXEL, Bounds, TsdfMap
from occlugrasp_cli.session import DepthFrame, Intrinsics, open_session
from occlugrasp_cli.sim import BUILTIN_SCENES, SimWorld, load_scene, record_session
from occlugrasp_cli.transforms import invert

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sessions"
REAL = Path("/work/shared/data/real/3dmatch-studyroom")
SCENES = ("bathroom", "kitchen", "shelf")

# Targets (the issue text; issue 17: the frame loop ≥ 60 frames/s, the whole stage ≥ 30).
TARGET_FPS = 60.0
TARGET_STAGE_FPS = 30.0
TARGET_RATIO = 1.25
TARGET_MEDIAN_VOX = 0.5
TARGET_P95_VOX = 2.0
TARGET_FREE_INSIDE = 0.001  # fraction
TARGET_REAL_VOX = 2.0


# -- small helpers -------------------------------------------------------------------------------


def rss_bytes() -> int:
    """Resident set size of this process now [B] (``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def reset_peak_rss() -> bool:
    """Reset this process's peak RSS (``VmHWM``) to its current RSS; False if the kernel won't."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_bytes() -> int:
    """Peak resident set size since start or the last :func:`reset_peak_rss` [B] (``VmHWM``)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


@dataclass
class Targets:
    """Rows of the final summary: target, measured, threshold, pass (None = informational)."""

    rows: list[tuple[str, str, str, bool | None]] = field(default_factory=list)

    def add(self, name: str, measured: str, threshold: str, ok: bool | None) -> None:
        self.rows.append((name, measured, threshold, ok))


class Pinhole:
    """Raw open3d inputs for a camera: the intrinsic object and a black colour image."""

    def __init__(self, intr: Intrinsics) -> None:
        self.intr = intr
        self.o3d = o3d.camera.PinholeCameraIntrinsic(
            intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy
        )
        self.color = o3d.geometry.Image(np.zeros((intr.height, intr.width, 3), dtype=np.uint8))

    def rgbd(self, depth: NDArray[np.float32]) -> o3d.geometry.RGBDImage:
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            self.color,
            o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32)),
            depth_scale=1.0,
            depth_trunc=1e6,
            convert_rgb_to_intensity=False,
        )


def raw_volume(m: TsdfMap) -> o3d.pipelines.integration.UniformTSDFVolume:
    """open3d's dense cube around ``m``'s bounds (the store before the block grid): the same voxel,
    truncation and origin, ``max(m.shape)`` voxels a side."""
    side = max(m.shape)
    return o3d.pipelines.integration.UniformTSDFVolume(
        side * m.voxel_size,
        side,
        m.truncation,
        o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        m.origin.reshape(3, 1),
    )


def interleaved(
    variants: dict[str, Callable[[int], object]], n_frames: int, rounds: int
) -> dict[str, list[float]]:
    """Per-frame wall times [s] of each variant: every frame runs every variant in turn, the order
    reversed on every other frame, so a slow spell of the machine hits them alike."""
    names = list(variants)
    times: dict[str, list[float]] = {n: [] for n in names}
    k = 0
    for _ in range(rounds):
        for i in range(n_frames):
            order = names if k % 2 == 0 else names[::-1]
            k += 1
            for name in order:
                t = time.perf_counter()
                variants[name](i)
                times[name].append(time.perf_counter() - t)
    return times


# -- sessions ----------------------------------------------------------------------------------------


def waypoint_motion(scene_name: str, path: Path, min_frames: int) -> tuple[Path, float]:
    """A joint-waypoint motion file for ``scene_name`` (base yaw left and right, then a wrist and
    elbow tilt, then back), long enough for ``min_frames`` camera frames at 5 cm/s. Returns the
    file and the camera path length [m] from the nominal start."""
    scene = load_scene(scene_name)
    robot = SimWorld(scene).robot
    q0 = np.asarray(scene.start_joints, dtype=float)
    rate = scene.camera.rate_hz
    scale = 1.0
    for _ in range(8):
        a, b, c = q0.copy(), q0.copy(), q0.copy()
        a[0] += 0.2 * scale
        b[0] -= 0.2 * scale
        c[3] += 0.15 * scale
        c[5] -= 0.15 * scale
        pts = [q0, a, b, c, q0]
        length = 0.0
        for p, q in itertools.pairwise(pts):
            s = np.linspace(0.0, 1.0, 41)[:, None]
            xyz = robot.T_world_camera(p + s * (q - p))[:, :3, 3]
            length += float(np.sum(np.linalg.norm(np.diff(xyz, axis=0), axis=1)))
        if length / 0.05 * rate >= min_frames + 5:
            break
        scale *= 1.25
    pts = np.clip(np.asarray(pts[1:]), robot.limits.lower + 0.05, robot.limits.upper - 0.05)
    path.write_text(json.dumps({"waypoints": pts.tolist(), "speed": 0.05}))
    return path, length


def record(scene: str, out: Path, seed: int, motion: str) -> tuple[Path, int, float]:
    t = time.perf_counter()
    rec = record_session(load_scene(scene), out, seed=seed, motion=motion, overwrite=True)
    return rec.path, rec.frames, time.perf_counter() - t


# -- 1. speed ---------------------------------------------------------------------------------------


def bench_baseline(args: argparse.Namespace, path: Path, tmp: Path, targets: Targets) -> None:
    """Section 1c: this tree against the checkout ``args.baseline``, and the issue's targets on it."""
    from fuse_ab import bench_before_after

    ab = bench_before_after(path, tmp, args.baseline, args.ab_repeats, args.rounds)
    for key, label, target in (
        ("loop_fps", "frame loop frames/s", TARGET_FPS),
        ("whole_fps", "whole stage frames/s (open+bounds+loop+extract+writing)", TARGET_STAGE_FPS),
    ):
        a, b = ab[f"after_{key}"], ab[f"before_{key}"]
        targets.add(
            f"before/after: {label}", f"{b:.1f} -> {a:.1f} (×{a / b:.2f})", f"≥ {target:g}", a >= target
        )
    a, b = ab["after_integrate_ms"], ab["before_integrate_ms"]
    targets.add(
        "before/after: integrate ms/frame (pre-decoded)",
        f"{b:.2f} -> {a:.2f} (×{a / b:.2f})",
        "info",
        None,
    )
    targets.add(
        "before/after: grids bit-identical",
        "yes" if ab["identical"] else "no",
        "yes",
        bool(ab["identical"]),
    )


def bench_speed(args: argparse.Namespace, tmp: Path, targets: Targets) -> tuple[FuseResult, list[DepthFrame]]:
    if args.quick:
        path, n, dt = record("kitchen", tmp / "speed_kitchen", 0, "sweep")
        motion = "sweep"
    else:
        mfile, length = waypoint_motion("kitchen", tmp / "waypoints.json", args.min_frames)
        path, n, dt = record("kitchen", tmp / "speed_kitchen", 0, str(mfile))
        motion = f"waypoints ({length:.2f} m camera path)"
    print(f"\nspeed session: kitchen seed 0, {motion}: {n} frames 640×480 recorded in {dt:.1f} s")

    # Warm up (imports, first allocations), not counted.
    fuse_session(open_session(path), FuseOptions(max_frames=3))

    reps: list[dict[str, float]] = []
    result: FuseResult | None = None
    for _ in range(args.repeats):
        gc.collect()
        t0 = time.perf_counter()
        session = open_session(path)
        t1 = time.perf_counter()
        res = fuse_session(session)
        t2 = time.perf_counter()
        s = res.summary
        used = s["frames"]["used"]
        sec = s["seconds"]
        reps.append(
            {
                "fps": s["fps"],
                "rdp_ms": 1000 * sec["read_decode_pose"] / used,
                "int_ms": 1000 * sec["integrate"] / used,
                "open_s": t1 - t0,
                "bounds_s": sec["bounds"],
                "loop_s": sec["read_decode_pose"] + sec["integrate"],
                "extract_s": sec["extract"],
                "stage_s": t2 - t0,
                "stage_fps": used / (t2 - t0),
                "other_s": (t2 - t1) - sum(sec.values()),
            }
        )
        result = res
        del session
    assert result is not None
    m = result.map
    used = result.summary["frames"]["used"]

    # The cached CLI stage (forced), with its artifact writes.
    cli: list[float] = []
    cli_err = ""
    try:
        from occlugrasp_cli.pipeline import run_fuse

        for _ in range(args.cli_repeats):
            t = time.perf_counter()
            run_fuse(path, workdir=tmp / "work_speed", force=True)
            cli.append(time.perf_counter() - t)
    except Exception as err:  # the pipeline module is being edited by others; report, don't die
        cli_err = f"{type(err).__name__}: {err}"

    def col(key: str) -> float:
        return med([r[key] for r in reps])

    rows = [
        ["frames fused", used, "", ""],
        ["end-to-end frames/s (read+decode+pose+integrate)", col("fps"), f"≥ {TARGET_FPS:g}", ""],
        ["  read + decode + pose [ms/frame]", col("rdp_ms"), "", ""],
        ["  integrate [ms/frame]", col("int_ms"), "", ""],
        ["open_session (index, joints, FK poses) [s]", col("open_s"), "", ""],
        ["bounds (session_bounds + map alloc) [s]", col("bounds_s"), "", ""],
        ["frame loop [s]", col("loop_s"), "", ""],
        ["class counts (extract) [s]", col("extract_s"), "", ""],
        ["whole stage: open + fuse_session [s]", col("stage_s"), "", ""],
        ["  whole stage frames/s", col("stage_fps"), "", ""],
        ["  fuse_session time outside its summary [s]", col("other_s"), "", ""],
        [
            "run_fuse --force (+ writes tsdf.npz, ply, png) [s]",
            med(cli) if cli else math.nan,
            "",
            f"{len(cli)} runs" if cli else cli_err[:60],
        ],
    ]
    table(
        f"1a. fuse_session at the defaults, median of {args.repeats} runs "
        f"(voxel {m.voxel_size * 1000:.2f} mm, map {m.shape} in {m.blocks} blocks of {BLOCK}³)",
        ["", "value", "target", "note"],
        rows,
        note="per-run frames/s: " + ", ".join(f"{r['fps']:.1f}" for r in reps),
    )
    targets.add(
        "speed: end-to-end frames/s (640×480, defaults)",
        f"{col('fps'):.1f}",
        f"≥ {TARGET_FPS:g}",
        col("fps") >= TARGET_FPS,
    )
    targets.add(
        "speed: open + fuse_session frames/s (open+bounds+loop+extract)",
        f"{col('stage_fps'):.1f}",
        "info",
        None,
    )
    if args.baseline is not None:
        bench_baseline(args, path, tmp, targets)

    # Raw open3d vs ours on the same pre-decoded frames.
    frames = list(open_session(path).frames())
    ours = TsdfMap(m.bounds, m.voxel_size, m.truncation)
    raw = raw_volume(ours)
    cam = Pinhole(frames[0].intrinsics)
    rgbds = [cam.rgbd(f.depth) for f in frames]
    extrinsics = [invert(f.T_world_camera) for f in frames]

    def build(i: int) -> None:
        cam.rgbd(frames[i].depth)
        invert(frames[i].T_world_camera)

    variants: dict[str, Callable[[int], object]] = {
        "ours": lambda i: ours.integrate(frames[i]),
        "raw": lambda i: raw.integrate(rgbds[i], cam.o3d, extrinsics[i]),
        "build": build,
    }
    times = interleaved(variants, len(frames), args.rounds)
    o, r, b = (np.asarray(times[k]) * 1000 for k in ("ours", "raw", "build"))
    ratio = med(o) / med(r)
    rdp_ms = col("rdp_ms")
    paired = med(o / r)
    ratio_b = med(o) / (med(r) + med(b))
    # Same result as raw open3d? (same frames, same number of times)
    side = max(ours.shape)
    tw = np.asarray(raw.extract_volume_tsdf(), dtype=np.float32).reshape(side, side, side, 2)
    nx, ny, nz = ours.shape
    # The cube's distance runs along the ray, ours along the optical axis: they differ off-centre.
    seen = (tw[:nx, :ny, :nz, 1] > 0) == (ours.weight > 0)
    dt = np.abs(tw[:nx, :ny, :nz, 0] - ours.tsdf)[(ours.weight > 0) & (tw[:nx, :ny, :nz, 1] > 0)]
    same = (float(np.mean(seen)), float(np.median(dt)), float(np.percentile(dt, 99)))
    table(
        f"1b. integrate: TsdfMap.integrate vs raw open3d UniformTSDFVolume.integrate, {len(frames)} pre-decoded "
        f"frames × {args.rounds} rounds, interleaved",
        ["variant", "median ms", "p90 ms", "ratio ours/raw", "target"],
        [
            [
                "raw open3d integrate (RGBD + extrinsic prebuilt)",
                med(r),
                float(np.percentile(r, 90)),
                1.0,
                "",
            ],
            [
                "TsdfMap.integrate (builds RGBD + inverts pose)",
                med(o),
                float(np.percentile(o, 90)),
                ratio,
                f"≤ {TARGET_RATIO}",
            ],
            ["  (paired per-frame median of ours/raw)", "", "", paired, ""],
            ["RGBD image + pose inverse alone", med(b), float(np.percentile(b, 90)), "", ""],
            ["ours vs raw + building its inputs", "", "", ratio_b, ""],
            ["frames/s if integrate ran at raw speed", 1000 / (rdp_ms + med(r)), "", "", ""],
            ["frames/s at our integrate speed here", 1000 / (rdp_ms + med(o)), "", "", ""],
        ],
        note=(
            f"vs the cube after all rounds: same observed voxels {same[0]:.2%}, |Δtsdf| median {same[1]:.2g}, "
            f"p99 {same[2]:.2g}\n"
            f"cube {side}³ = {side**3 / 1e6:.1f} M voxels, of which the map (bounds) uses "
            f"{np.prod(ours.shape) / 1e6:.1f} M ({np.prod(ours.shape) / side**3:.0%}); "
            f"the cube updates all of them every frame, ours the blocks in view"
        ),
    )
    targets.add(
        "speed: integrate ours/raw open3d (median)",
        f"{ratio:.3f}",
        f"≤ {TARGET_RATIO}",
        ratio <= TARGET_RATIO,
    )
    return result, frames  # the volumes are freed here


# -- 2. growth ----------------------------------------------------------------------------------------


def bench_growth(
    args: argparse.Namespace, bounds: Bounds, frames: list[DepthFrame], targets: Targets
) -> None:
    side = float(np.max(bounds.extent))
    resolutions = [128, 192, 224] if args.quick else [128, 192, 224, 256]
    frames = frames[: args.growth_frames]
    cam = Pinhole(frames[0].intrinsics)
    rgbds = [cam.rgbd(f.depth) for f in frames]
    extr = [invert(f.T_world_camera) for f in frames]
    rows = []
    base: dict[str, float] = {}
    fits: dict[str, list[tuple[float, float]]] = {"int": [], "ext": []}
    for R in resolutions:
        gc.collect()
        voxel = side / R
        r0 = rss_bytes()
        t = time.perf_counter()
        m = TsdfMap(bounds, voxel, max_bytes=4 << 30)
        t_alloc = time.perf_counter() - t
        # Reserved, not yet touched: the memory grows as blocks are fused.
        r1 = rss_bytes()
        raw = raw_volume(m)
        times = interleaved(
            {
                "ours": lambda i, m=m: m.integrate(frames[i]),
                "raw": lambda i, raw=raw: raw.integrate(rgbds[i], cam.o3d, extr[i]),
            },
            len(frames),
            args.rounds,
        )
        del raw
        gc.collect()
        ext = []
        peak = math.nan
        for k in range(3):
            m.integrate(frames[k % len(frames)])  # invalidates the cached grids
            gc.collect()
            r_before = rss_bytes()
            can_peak = reset_peak_rss()
            t = time.perf_counter()
            m.class_counts()
            ext.append(time.perf_counter() - t)
            if k == 0 and can_peak:
                peak = peak_rss_bytes() - r_before
        grids = m.tsdf.nbytes + m.weight.nbytes
        t = time.perf_counter()
        n_pts = len(m.surface_points())
        t_pts = time.perf_counter() - t
        t = time.perf_counter()
        n_tri = len(m.mesh().triangles)
        t_mesh = time.perf_counter() - t
        oi, ri = med(times["ours"]) * 1000, med(times["raw"]) * 1000
        vox = int(np.prod(m.shape))
        cur = {"vox": vox, "int": oi, "ext": med(ext) * 1000, "mem": m.nbytes}
        if not base:
            base = cur
        fits["int"].append((math.log(vox), math.log(oi)))
        fits["ext"].append((math.log(vox), math.log(cur["ext"])))
        rows.append(
            [
                f"{R}",
                voxel * 1000,
                f"{'×'.join(map(str, m.shape))}={vox / 1e6:.1f}M",
                oi,
                ri,
                oi / ri,
                t_alloc * 1000,
                ext[0] * 1000,
                cur["ext"],
                t_pts * 1000,
                t_mesh * 1000,
                m.nbytes / 2**20,
                (r1 - r0) / 2**20,
                peak / 2**20,
                grids / 2**20,
                vox / base["vox"],
                oi / base["int"],
                cur["ext"] / base["ext"],
                f"{n_pts:,}/{n_tri:,}",
            ]
        )
        del m
        gc.collect()

    def slope(pts: list[tuple[float, float]]) -> float:
        x, y = np.array(pts).T
        return float(np.polyfit(x, y, 1)[0])

    k_int, k_ext = slope(fits["int"]), slope(fits["ext"])
    table(
        f"2. growth with voxel count (same bounds, longest side {side:.3f} m; {len(frames)} frames × {args.rounds} rounds interleaved; medians)",
        [
            "voxels/side",
            "voxel mm",
            "cube",
            "ours ms/fr",
            "raw ms/fr",
            "ours/raw",
            "alloc ms",
            "1st extract ms",
            "extract ms",
            "surf pts ms",
            "mesh ms",
            "nbytes MiB",
            "RSS Δ MiB",
            "extract peak Δ",
            "grids MiB",
            "× voxels",
            "× integrate",
            "× extract",
            "points/tris",
        ],
        rows,
        note=(
            f"fit: integrate time ∝ voxels^{k_int:.2f}, extract time ∝ voxels^{k_ext:.2f}; "
            f"nbytes = {BYTES_PER_VOXEL} B × voxels of the blocks; RSS Δ = resident growth on constructing the map; "
            "extract peak Δ = peak RSS above the map during the first class-count extraction (VmHWM; the changed\n"
            "blocks are copied into the dense mirror); grids = the tsdf + weight mirror handed out;\n"
            "alloc = TsdfMap construction (blocks reserved, not touched); 1st extract = first class counts of the map "
            "(fresh pages), extract = median of 3"
        ),
    )
    targets.add("growth: integrate time ∝ voxels^k", f"k = {k_int:.2f}", "info (≈1 = linear)", None)


# -- 3. accuracy -------------------------------------------------------------------------------------


@dataclass
class Truth:
    """The true geometry of a session: the merged mesh scene (distances) and one closed scene per part."""

    merged: o3d.t.geometry.RaycastingScene
    parts: list[tuple[NDArray[np.float64], NDArray[np.float64], o3d.t.geometry.RaycastingScene]]
    watertight: bool
    objects_lo: NDArray[np.float64]
    objects_hi: NDArray[np.float64]

    @classmethod
    def load(cls, mesh_path: Path) -> Truth:
        mesh = o3d.io.read_triangle_mesh(str(mesh_path))
        merged = o3d.t.geometry.RaycastingScene()
        merged.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        labels, _, _ = mesh.cluster_connected_triangles()
        labels = np.asarray(labels)
        V, T = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        parts = []
        ok = True
        los, his = [], []
        for k in range(int(labels.max()) + 1):
            tri = T[labels == k]
            used, inv = np.unique(tri, return_inverse=True)
            part = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(V[used]),
                o3d.utility.Vector3iVector(inv.reshape(-1, 3).astype(np.int32)),
            )
            ok = ok and part.is_watertight()
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(part))
            lo, hi = V[used].min(axis=0), V[used].max(axis=0)
            parts.append((lo, hi, scene))
            if np.max(hi - lo) < 1.0:  # not the table slab: an object or shelf part
                los.append(lo)
                his.append(hi)
        return cls(merged, parts, ok, np.min(los, axis=0), np.max(his, axis=0))

    def object_bounds(self, within: Bounds, pad: float = 0.05) -> Bounds:
        """Box around every part smaller than 1 m (the objects, not the table), padded, inside ``within``."""
        lo = np.maximum(self.objects_lo - pad, within.lo)
        hi = np.minimum(self.objects_hi + pad, within.hi)
        return Bounds(tuple(lo.round(4)), tuple(hi.round(4)))  # type: ignore[arg-type]

    def inside(self, points: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """Which points lie inside some part, and how deep [m] (0 outside), part by part."""
        inside = np.zeros(len(points), dtype=bool)
        depth = np.zeros(len(points))
        for lo, hi, scene in self.parts:
            sel = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
            if len(sel) == 0:
                continue
            q = o3d.core.Tensor(points[sel].astype(np.float32))
            occ = scene.compute_occupancy(q).numpy() > 0.5
            sd = scene.compute_signed_distance(q).numpy()
            inside[sel[occ]] = True
            depth[sel[occ]] = np.maximum(depth[sel[occ]], -sd[occ])
        return inside, depth


def evaluate(m: TsdfMap, truth: Truth) -> dict[str, float]:
    pts = m.surface_points()
    d = truth.merged.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy().astype(float)
    centres = m.index_to_world(np.argwhere(m.free))
    inside, depth = truth.inside(centres)
    merged_occ = truth.merged.compute_occupancy(o3d.core.Tensor(centres.astype(np.float32))).numpy() > 0.5
    v = m.voxel_size
    n_free = max(len(centres), 1)
    return {
        "voxel": v,
        "points": len(pts),
        "median_m": float(np.median(d)),
        "p95_m": float(np.percentile(d, 95)),
        "median_vox": float(np.median(d)) / v,
        "p95_vox": float(np.percentile(d, 95)) / v,
        "free": len(centres),
        "inside": int(inside.sum()),
        "frac": float(inside.sum()) / n_free,
        "deep": int(np.count_nonzero(depth > 0.5 * v)),
        "max_depth_vox": float(depth.max(initial=0.0)) / v,
        "frac_merged": float(merged_occ.sum()) / n_free,
    }


def bench_accuracy(args: argparse.Namespace, tmp: Path, targets: Targets) -> None:
    sessions: list[tuple[str, int, Path]] = [(s, 0, SAMPLES / s) for s in SCENES]
    seeds = [] if args.quick else list(range(1, 1 + args.seeds))
    t = time.perf_counter()
    for s in SCENES:
        assert s in BUILTIN_SCENES
        for seed in seeds:
            path, _, _ = record(s, tmp / f"acc_{s}_{seed}", seed, "sweep")
            sessions.append((s, seed, path))
    if seeds:
        print(
            f"\naccuracy: recorded {len(SCENES) * len(seeds)} more sweeps (seeds {seeds}) in {time.perf_counter() - t:.1f} s"
        )
    fine_voxels = [0.004] if args.quick else [0.004, 0.003]
    configs = ["default", *[f"{v * 1000:g} mm, object bounds" for v in fine_voxels]]
    results: dict[str, list[dict[str, float]]] = {c: [] for c in configs}
    rows = []
    for scene, seed, path in sessions:
        truth = Truth.load(path / "truth_mesh.ply")
        session = open_session(path)
        res = fuse_session(session)
        runs = [("default", res.map)]
        for v, c in zip(fine_voxels, configs[1:], strict=True):
            b = truth.object_bounds(res.map.bounds)
            need = TsdfMap.bytes_needed(b, v)
            runs.append(
                (
                    c,
                    fuse_session(
                        session, FuseOptions(voxel_size=v, bounds=b, max_bytes=max(need, 1 << 30))
                    ).map,
                )
            )
        for c, m in runs:
            e = evaluate(m, truth)
            results[c].append(e)
            ok = (
                e["median_vox"] <= TARGET_MEDIAN_VOX
                and e["p95_vox"] <= TARGET_P95_VOX
                and e["frac"] < TARGET_FREE_INSIDE
            )
            rows.append(
                [
                    f"{scene} seed {seed}" if c == "default" else "",
                    c,
                    e["voxel"] * 1000,
                    f"{'×'.join(map(str, m.shape))}",
                    e["points"],
                    e["median_m"] * 1000,
                    e["p95_m"] * 1000,
                    e["median_vox"],
                    e["p95_vox"],
                    e["free"],
                    f"{e['frac'] * 100:.4f}",
                    e["deep"],
                    e["max_depth_vox"],
                    f"{e['frac_merged'] * 100:.3f}",
                    "PASS" if ok else "FAIL",
                ]
            )
            del m
        del res, runs, session
        gc.collect()
    table(
        "3. accuracy against truth_mesh.ply (surface points = TsdfMap.surface_points(), i.e. surface.ply)",
        [
            "session",
            "map",
            "voxel mm",
            "shape",
            "points",
            "med mm",
            "p95 mm",
            "med vox",
            "p95 vox",
            "free voxels",
            "free in obj %",
            ">½vox deep",
            "max depth vox",
            "merged-mesh %",
            "pass",
        ],
        rows,
        note=(
            f"targets: median ≤ {TARGET_MEDIAN_VOX} voxel, p95 ≤ {TARGET_P95_VOX} voxels, free voxels inside a true "
            f"part < {TARGET_FREE_INSIDE * 100:g} %.\n"
            "free in obj % = free voxel centres inside a true part (occupancy tested per closed part mesh); "
            ">½vox deep = how many of those lie more than half a voxel inside; max depth vox = deepest one.\n"
            "merged-mesh % = the same test with RaycastingScene.compute_occupancy on the merged truth mesh "
            "(overlapping parts break its ray-parity count; shown to justify the per-part test)."
        ),
    )
    trend = []
    for c in configs:
        es = results[c]
        trend.append(
            [
                c,
                med([e["voxel"] for e in es]) * 1000,
                med([e["median_m"] for e in es]) * 1000,
                med([e["p95_m"] for e in es]) * 1000,
                max(e["median_vox"] for e in es),
                max(e["p95_vox"] for e in es),
                f"{max(e['frac'] for e in es) * 100:.4f}",
            ]
        )
        worst_med = max(e["median_vox"] for e in es)
        worst_p95 = max(e["p95_vox"] for e in es)
        worst_frac = max(e["frac"] for e in es)
        label = f"accuracy [{c}, {len(es)} sessions]"
        targets.add(
            f"{label}: worst median",
            f"{worst_med:.3f} vox",
            f"≤ {TARGET_MEDIAN_VOX} vox",
            worst_med <= TARGET_MEDIAN_VOX,
        )
        targets.add(
            f"{label}: worst p95",
            f"{worst_p95:.3f} vox",
            f"≤ {TARGET_P95_VOX} vox",
            worst_p95 <= TARGET_P95_VOX,
        )
        targets.add(
            f"{label}: worst free-in-object",
            f"{worst_frac * 100:.4f} %",
            f"< {TARGET_FREE_INSIDE * 100:g} %",
            worst_frac < TARGET_FREE_INSIDE,
        )
    table(
        f"3b. accuracy trend with voxel size (over {len(sessions)} sessions)",
        [
            "map",
            "median voxel mm",
            "median of medians mm",
            "median of p95 mm",
            "worst median vox",
            "worst p95 vox",
            "worst free in obj %",
        ],
        trend,
    )
    print(f"  truth meshes: every connected component watertight: {fmt(truth.watertight)}")


# -- 4. real data ------------------------------------------------------------------------------------


def render_depth(
    scene: o3d.t.geometry.RaycastingScene,
    intr: Intrinsics,
    T_world_camera: NDArray[np.float64],
    half: bool = False,
) -> NDArray[np.float32]:
    """z-depth (H, W) [m] (inf = miss) of the mesh seen from ``T_world_camera``, rays through pixel
    centres ``x = (u - cx) / fx`` (``half``: through ``u + 0.5``, open3d's create_rays_pinhole)."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
    if half:
        u, v = u + 0.5, v + 0.5
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays = np.concatenate([np.broadcast_to(t, d.shape), d @ R.T], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # along unit-z directions: z-depth
    return hit.reshape(intr.height, intr.width)


def bench_real(args: argparse.Namespace, targets: Targets) -> None:
    if not REAL.exists():
        print(f"\n4. real data: {REAL} not found; skipped")
        targets.add("real: mesh depth vs measured", "not run", f"≤ {TARGET_REAL_VOX} vox", False)
        return
    session = open_session(REAL)
    frames = list(session.frames())
    configs: list[tuple[str, FuseOptions]] = [("defaults", FuseOptions())]
    fine = 0.02
    if not args.quick:
        res0 = fuse_session(session)
        need = TsdfMap.bytes_needed(res0.map.bounds, fine)
        del res0
        if 2.5 * need < mem_available():
            configs.append(("finer", FuseOptions(voxel_size=fine, max_bytes=need + (64 << 20))))
        else:
            print(
                f"\n4. real data: {fine} m voxels need {need / 2**30:.2f} GiB; not enough free memory, skipped"
            )
    rows = []
    for name, opts in configs:
        gc.collect()
        r0 = rss_bytes()
        t = time.perf_counter()
        res = fuse_session(session, opts)
        t_fuse = time.perf_counter() - t
        r1 = rss_bytes()
        m = res.map
        t = time.perf_counter()
        mesh = m.mesh()
        t_mesh = time.perf_counter() - t
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        v = m.voxel_size
        per_frame = []
        for k, f in enumerate(frames):
            rend = render_depth(scene, f.intrinsics, f.T_world_camera)
            rend_h = render_depth(scene, f.intrinsics, f.T_world_camera, half=True)
            meas = f.depth
            both = (meas > 0) & np.isfinite(rend)
            both_h = (meas > 0) & np.isfinite(rend_h)
            diff = np.abs(rend[both] - meas[both])
            diff_h = np.abs(rend_h[both_h] - meas[both_h])
            md = float(np.median(diff))
            per_frame.append(md / v)
            rows.append(
                [
                    name if k == 0 else "",
                    f"{k}",
                    f"{float(meas[meas > 0].min()):.2f}-{float(meas.max()):.2f}",
                    f"{both.sum() / max((meas > 0).sum(), 1):.1%}",
                    md * 1000,
                    float(np.percentile(diff, 90)) * 1000,
                    md / v,
                    float(np.median(diff_h)) / v,
                    "PASS" if md / v <= TARGET_REAL_VOX else "FAIL",
                ]
            )
        print(
            f"\n4. real [{name}]: {len(frames)} frames, voxel {v * 1000:.1f} mm, map {m.shape} in {m.blocks} blocks "
            f"({m.nbytes / 2**30:.2f} GiB; RSS +{(r1 - r0) / 2**30:.2f} GiB), fuse {t_fuse:.2f} s, "
            f"mesh {len(mesh.triangles):,} triangles in {t_mesh:.2f} s"
        )
        worst = max(per_frame)
        targets.add(
            f"real 3dmatch [{name}, {v * 1000:.1f} mm voxels]: worst per-frame median |Δdepth|",
            f"{worst:.3f} vox",
            f"≤ {TARGET_REAL_VOX:g} vox",
            worst <= TARGET_REAL_VOX,
        )
        del res, m, mesh, scene
        gc.collect()
    table(
        "4. real data (3dmatch-studyroom): depth rendered from the fused mesh at each frame's pose vs measured",
        [
            "map",
            "frame",
            "measured m",
            "pixels w/ both",
            "median |Δ| mm",
            "p90 |Δ| mm",
            "median vox",
            "(u+½ rays) vox",
            "pass",
        ],
        rows,
        note=(
            "pixels w/ both = share of measured pixels whose ray hits the mesh; "
            "(u+½ rays) = the same with rays through u + 0.5 (open3d create_rays_pinhole's convention), "
            "a half-pixel shift the integrator does not use"
        ),
    )


# -- main --------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run: fewer frames, repeats and sessions")
    parser.add_argument(
        "--repeats", type=int, default=None, help="fuse_session runs for speed (default 5, quick 2)"
    )
    parser.add_argument(
        "--rounds", type=int, default=None, help="interleaved rounds raw vs ours (default 3, quick 1)"
    )
    parser.add_argument(
        "--min-frames", type=int, default=100, help="frames of the speed session (not --quick)"
    )
    parser.add_argument("--seeds", type=int, default=2, help="extra sweep seeds per scene for accuracy")
    parser.add_argument(
        "--growth-frames", type=int, default=None, help="frames per resolution (default 30, quick 10)"
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="a checkout of occlugrasp before the change: its fuse stage is timed against this tree's (section 1c)",
    )
    parser.add_argument(
        "--ab-repeats", type=int, default=None, help="runs per tree in 1c (default 4, quick 2)"
    )
    parser.add_argument(
        "--skip",
        action="append",
        default=[],
        choices=["speed", "growth", "accuracy", "real"],
        help="skip a section",
    )
    args = parser.parse_args()
    args.repeats = args.repeats or (2 if args.quick else 5)
    args.rounds = args.rounds or (1 if args.quick else 3)
    args.cli_repeats = 1 if args.quick else 2
    args.ab_repeats = args.ab_repeats or (2 if args.quick else 4)
    args.growth_frames = args.growth_frames or (10 if args.quick else 30)
    if args.repeats < 1 or args.rounds < 1 or args.min_frames < 1 or args.growth_frames < 1:
        parser.error("counts must be ≥ 1")

    t_all = time.perf_counter()
    print(
        f"bench_fuse: occlugrasp {occlugrasp_cli.__version__}, open3d {o3d.__version__}, {os.cpu_count()} CPUs, "
        f"load {os.getloadavg()[0]:.2f}, {mem_available() / 2**30:.1f} GiB available, "
        f"default resolution {DEFAULT_RESOLUTION}{' (--quick)' if args.quick else ''}"
    )
    targets = Targets()
    with tempfile.TemporaryDirectory(prefix="bench_fuse_") as td:
        tmp = Path(td)
        result: FuseResult | None = None
        frames: list[DepthFrame] = []
        if "speed" not in args.skip or "growth" not in args.skip:
            result, frames = bench_speed(args, tmp, targets)
        if "growth" not in args.skip and result is not None:
            bounds = result.map.bounds
            del result
            gc.collect()
            bench_growth(args, bounds, frames, targets)
        del frames
        gc.collect()
        if "accuracy" not in args.skip:
            bench_accuracy(args, tmp, targets)
        if "real" not in args.skip:
            bench_real(args, targets)

    table(
        "SUMMARY",
        ["target", "measured", "threshold", "result"],
        [[n, v, th, "info" if ok is None else ("PASS" if ok else "FAIL")] for n, v, th, ok in targets.rows],
        note=(
            f"total {time.perf_counter() - t_all:.0f} s; peak RSS "
            f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB; load {os.getloadavg()[0]:.2f}"
        ),
    )
    failed = [n for n, _, _, ok in targets.rows if ok is False]
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
