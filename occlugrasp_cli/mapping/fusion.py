"""Fuse a session into a TSDF map: choose the workspace, integrate every posed frame, summarize."""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import FusionError
from ..session import DepthFrame, Session
from .tsdf import MAX_MAP_BYTES, PEAK_BYTES_PER_VOXEL, Bounds, TsdfMap, map_bytes_limit

__all__ = [
    "DEFAULT_RESOLUTION",
    "FuseOptions",
    "FuseResult",
    "choose_voxel_size",
    "frame_points",
    "fuse_session",
    "session_bounds",
]

# Voxels along the longest side of the workspace by default: 224³ voxels integrate a 640×480
# frame in ~18 ms on 2 cores (≥ 30 frames/s end to end) and take 540 MB (< 1 GiB).
DEFAULT_RESOLUTION = 224
MAX_TRUNCATION = 1.0  # [m] a TSDF band wider than this blurs every tabletop object into one
MIN_VOXEL = 0.002  # [m] finer than a depth camera resolves at tabletop range
_BOUNDS_SAMPLE_FRAMES = 60
_BOUNDS_OUTLIERS = 0.5  # [%] of the returns cut per axis and side when choosing the bounds
_BOUNDS_TRUNCATION = 0.02  # [m] truncation the bounds are padded for when none is given (2 of them)
_REACH_SAMPLES = 4000  # random joint states whose camera positions outline the reach
_REACH_MARGIN = 0.1  # [m] added to the farthest sampled camera position


@dataclass(frozen=True)
class FuseOptions:
    """How to fuse. ``None`` lets the session decide: bounds from the frusta, voxel size from the bounds.

    ``voxel_size`` and ``truncation`` [m]; ``truncation`` defaults to 4 voxels; ``max_frames``
    limits how many posed frames are fused; ``max_bytes`` caps the map's memory.
    """

    voxel_size: float | None = None
    bounds: Bounds | None = None
    truncation: float | None = None
    max_frames: int | None = None
    # The limit in force when the options are made (OCCLUGRASP_MAX_MAP_GIB raises it).
    max_bytes: int = field(default_factory=map_bytes_limit)

    def __post_init__(self) -> None:
        if self.voxel_size is not None:
            checks.number(self.voxel_size, "voxel size", FusionError, gt=0, unit="m")
        if self.bounds is not None and not isinstance(self.bounds, Bounds):
            raise FusionError(f"fuse bounds must be a Bounds, got {type(self.bounds).__name__}")
        if self.truncation is not None:
            checks.number(self.truncation, "truncation", FusionError, gt=0, le=MAX_TRUNCATION, unit="m")
        if self.max_frames is not None:
            checks.integer(self.max_frames, "max frames", FusionError, ge=1)
        checks.integer(self.max_bytes, "map memory limit max_bytes", FusionError, ge=1)

    def params(self) -> dict[str, Any]:
        """The options as cache parameters."""
        return {
            "voxel_size": self.voxel_size,
            "bounds": None if self.bounds is None else self.bounds.to_list(),
            "truncation": self.truncation,
            "max_frames": self.max_frames,
            # Only a raised or lowered limit is a parameter (it changes the default voxel size), so
            # that caches made under the default stay valid.
            **({} if self.max_bytes == MAX_MAP_BYTES else {"max_bytes": self.max_bytes}),
        }


@dataclass(frozen=True)
class FuseResult:
    """The fused ``map``, the poses of the frames used (``stamps_ns`` (F,), ``T_world_camera`` (F, 4, 4),
    ``joints`` (F, n) or None), and a JSON-ready ``summary``."""

    map: TsdfMap
    stamps_ns: NDArray[np.int64]
    T_world_camera: NDArray[np.float64]
    joints: NDArray[np.float64] | None
    summary: dict[str, Any]


def _reach_box(session: Session) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
    """AABB of the sphere the camera can reach (from random joint samples), for sessions on a robot."""
    robot = session.robot
    if session.pose_source != "joints" or robot is None:
        return None
    q = robot.limits.sample(np.random.default_rng(0), _REACH_SAMPLES)
    p = robot.T_world_camera(q)[:, :3, 3]
    centre = robot.T_world_frame(q[0], robot.joint_names[0])[:3, 3]  # the first joint doesn't move itself
    radius = float(np.max(np.linalg.norm(p - centre, axis=1))) + _REACH_MARGIN
    return centre - radius, centre + radius, radius


def frame_points(frame: DepthFrame, stride: int = 4) -> NDArray[np.float64]:
    """World points (N, 3) [m] of a posed frame's depth returns, every ``stride``-th pixel each way."""
    d = frame.depth[::stride, ::stride]
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    intr = frame.intrinsics
    cam = np.stack([(u * stride - intr.cx) / intr.fx * z, (v * stride - intr.cy) / intr.fy * z, z], axis=1)
    T = frame.T_world_camera
    return cam @ T[:3, :3].T + T[:3, 3]


def session_bounds(session: Session, truncation_hint: float = _BOUNDS_TRUNCATION) -> tuple[Bounds, str]:
    """The workspace a session observes: camera centres and returns of (up to 60 spread) frames,
    without the 0.5 % outliers per axis, padded, clipped to the camera's reach on a robot."""
    poses = session.poses
    posed = np.flatnonzero(poses.valid)
    if len(posed) == 0:
        raise FusionError("no frame of the session has a pose; see `occlugrasp info` for why")
    pick = set(
        np.linspace(0, len(posed) - 1, min(_BOUNDS_SAMPLE_FRAMES, len(posed))).round().astype(int).tolist()
    )
    chosen = {int(posed[i]) for i in pick}
    centres = poses.T_world_camera[posed, :3, 3]
    pts = [centres]
    index = -1
    for frame in _prefetched(session.frames()):
        index += 1
        k = int(posed[index])
        if k not in chosen:
            continue
        pts.append(frame_points(frame))
    allp = np.concatenate(pts)
    if len(allp) <= len(centres):
        raise FusionError("no depth returns in the session's posed frames: nothing to fuse")
    p_lo, p_hi = np.percentile(allp, [_BOUNDS_OUTLIERS, 100 - _BOUNDS_OUTLIERS], axis=0)  # one pass
    lo = np.minimum(p_lo, centres.min(axis=0))
    hi = np.maximum(p_hi, centres.max(axis=0))
    pad = 2 * truncation_hint
    if len(chosen) < len(posed):
        # Frames between the samples saw a little more: pad by the largest camera step between samples.
        order = sorted(chosen)
        steps = np.linalg.norm(np.diff(poses.T_world_camera[order, :3, 3], axis=0), axis=1)
        pad += float(np.max(steps, initial=0.0))
    lo, hi = lo - pad, hi + pad
    why = "the camera centres and depth returns of the session's frames (0.5–99.5 percentile), padded"
    reach = _reach_box(session)
    if reach is not None:
        r_lo, r_hi, radius = reach
        lo, hi = np.maximum(lo, r_lo), np.minimum(hi, r_hi)
        why += f", clipped to the camera's reach ({radius:.2f} m around the robot's first joint)"
    return Bounds(tuple(lo.round(4)), tuple(hi.round(4))), why


def choose_voxel_size(bounds: Bounds, max_bytes: int | None = None) -> tuple[float, str]:
    """A voxel size for ``bounds``: the longest side over ``DEFAULT_RESOLUTION``, no finer than 2 mm,
    coarser if the map would not fit ``max_bytes`` (default: the limit in force)."""
    max_bytes = map_bytes_limit() if max_bytes is None else max_bytes
    side = float(np.max(bounds.extent))
    voxel = max(side / DEFAULT_RESOLUTION, MIN_VOXEL)
    why = f"the longest side ({side:.3f} m) over {DEFAULT_RESOLUTION} voxels, the resolution that keeps ≥ 30 frames/s"
    if voxel == MIN_VOXEL:
        why = f"{MIN_VOXEL * 1000:.0f} mm, the finest useful for a depth camera (the workspace is small)"
    max_res = int((max_bytes / PEAK_BYTES_PER_VOXEL) ** (1 / 3))
    if math.ceil(side / voxel) > max_res:
        voxel = side / max_res
        why = f"the longest side ({side:.3f} m) over {max_res} voxels, the most that fit in {max_bytes / 2**30:.2f} GiB"
    # Round up, never down: a voxel a hair smaller would need one more voxel a side than planned.
    return math.ceil(voxel * 1e6) / 1e6, why


@dataclass
class _Integrated:
    """What integrating the frames gathered: per used frame its stamp [ns], pose and joints, the
    frames without a depth return, and the time spent [s]."""

    stamps: list[int] = field(default_factory=list)
    T_world_camera: list[NDArray[np.float64]] = field(default_factory=list)
    joints: list[NDArray[np.float64]] = field(default_factory=list)
    invalid: int = 0
    integrate_seconds: float = 0.0
    loop_seconds: float = 0.0

    @property
    def used(self) -> int:
        return len(self.stamps)


def _grid(session: Session, options: FuseOptions) -> tuple[Bounds, str, float, str]:
    """Bounds and voxel size [m] of the map, each with why (given, or chosen from the session)."""
    if options.bounds is not None:
        bounds, bounds_why = options.bounds, "given with --bounds"
    else:
        bounds, bounds_why = session_bounds(session, options.truncation or _BOUNDS_TRUNCATION)
    if options.voxel_size is not None:
        voxel, voxel_why = options.voxel_size, "given with --voxel-size"
    else:
        voxel, voxel_why = choose_voxel_size(bounds, options.max_bytes)
    return bounds, bounds_why, voxel, voxel_why


def _integrate(
    session: Session,
    tsdf_map: TsdfMap,
    total: int,
    skipped: Counter[str],
    progress: Callable[[int, int], None] | None,
) -> _Integrated:
    """Fuse the first ``total`` posed frames with a depth return; count the others in ``skipped``."""
    out = _Integrated()
    t0 = time.perf_counter()
    for frame in _prefetched(session.frames(max_frames=total)):
        if not np.any(frame.depth > 0):
            out.invalid += 1
            skipped["no valid depth pixel"] += 1
        else:
            ti = time.perf_counter()
            tsdf_map.integrate(frame)
            out.integrate_seconds += time.perf_counter() - ti
            out.stamps.append(frame.stamp_ns)
            out.T_world_camera.append(frame.T_world_camera)
            if frame.joints is not None:
                out.joints.append(frame.joints)
        if progress is not None:
            progress(out.used + out.invalid, total)
    out.loop_seconds = time.perf_counter() - t0
    return out


_PREFETCH = 2  # frames read and decoded ahead of the one being fused
_DONE = object()


def _prefetched(frames: Iterator[DepthFrame]) -> Iterator[DepthFrame]:
    """``frames``, read and decoded by a thread of their own while the caller fuses the previous
    ones (open3d's integration releases the GIL); the reader's errors are raised here, in order."""
    q: queue.Queue[Any] = queue.Queue(maxsize=_PREFETCH)
    stop = threading.Event()

    def read() -> None:
        try:
            for frame in frames:
                while not stop.is_set():
                    try:
                        q.put(frame, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(_DONE)
        except BaseException as err:  # handed to the caller, who raises it
            q.put(err)

    thread = threading.Thread(target=read, name="fuse-reader", daemon=True)
    thread.start()
    try:
        while (item := q.get()) is not _DONE:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while thread.is_alive():  # let it see the stop (it may be waiting on a full queue)
            with contextlib.suppress(queue.Empty):
                q.get_nowait()
            thread.join(timeout=0.05)


def fuse_session(
    session: Session,
    options: FuseOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> FuseResult:
    """Integrate every posed frame of ``session`` into a new :class:`TsdfMap`."""
    options = options or FuseOptions()
    t_start = time.perf_counter()
    bounds, bounds_why, voxel, voxel_why = _grid(session, options)
    tsdf_map = TsdfMap(bounds, voxel, options.truncation, max_bytes=options.max_bytes)
    t_bounds = time.perf_counter() - t_start

    poses = session.poses
    n_posed = int(poses.valid.sum())
    total = n_posed if options.max_frames is None else min(n_posed, options.max_frames)
    if total == 0:
        raise FusionError(
            "no usable frame: "
            + ("; ".join(f"{n} skipped: {r}" for r, n in poses.skipped.items()) or "no frames")
        )
    skipped = Counter(poses.skipped)
    done = _integrate(session, tsdf_map, total, skipped, progress)
    if done.used == 0:
        raise FusionError(f"no usable frame: all {done.invalid} posed frames have no valid depth pixel")
    if n_posed > total:
        skipped["beyond --max-frames"] += n_posed - total
    te = time.perf_counter()
    counts = tsdf_map.class_counts()
    t_extract = time.perf_counter() - te
    t_loop, t_int, used = done.loop_seconds, done.integrate_seconds, done.used
    summary: dict[str, Any] = {
        "frames": {
            "total": len(poses.valid),
            "posed": n_posed,
            "used": used,
            "skipped": dict(skipped),
        },
        "fps": used / t_loop if t_loop > 0 else None,
        "seconds": {
            "bounds": round(t_bounds, 4),
            "read_decode_pose": round(t_loop - t_int, 4),
            "integrate": round(t_int, 4),
            "extract": round(t_extract, 4),
        },
        "integrate_ms_per_frame": 1000 * t_int / used,
        "bounds": {"value": bounds.to_list(), "why": bounds_why},
        "voxel_size": {"value": voxel, "why": voxel_why},
        "truncation": tsdf_map.truncation,
        "shape": list(tsdf_map.shape),
        "blocks": list(tsdf_map.blocks),
        "voxels": counts,
        "memory_bytes": tsdf_map.nbytes,
        "peak_memory_bytes": tsdf_map.bytes_needed(tsdf_map.bounds, tsdf_map.voxel_size),
        "intrinsics": session.intrinsics.to_dict(),
        "pose_source": session.pose_source,
        "world_frame": session.world_frame,
    }
    return FuseResult(
        map=tsdf_map,
        stamps_ns=np.asarray(done.stamps, dtype=np.int64),
        T_world_camera=np.asarray(done.T_world_camera, dtype=float).reshape(-1, 4, 4),
        joints=np.asarray(done.joints, dtype=float) if done.joints else None,
        summary=summary,
    )
