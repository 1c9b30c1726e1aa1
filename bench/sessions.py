"""Simulated sessions shared by the benchmarks: ``reveal`` sessions whose frames see the handles.

``reveal_sessions(cache_dir)`` records one ``occlugrasp sim record --motion reveal`` session per
(built-in scene, seed) into ``cache_dir`` once and reuses it afterwards (a cached session is
re-recorded when it was made by another occlugrasp version). Each session ends holding still at a
view of every graspable's handle in turn (see ``docs/scenes.md``, "Motions").

Run on its own to fill a cache and print which handles each session sees:

    .venv/bin/python bench/sessions.py --cache /tmp/occlugrasp-bench-sessions [--seeds 4]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

import occlugrasp_cli  # noqa: F401  (first: preloads libusb for open3d)
from occlugrasp_cli import __version__
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import SimWorld, load_scene, record_session

__all__ = ["HandleSight", "frame_sightings", "handle_sightings", "reveal_sessions", "seen_handles"]

SCENES = ("kitchen", "bathroom", "shelf")


def _cached(path: Path, scene: str, seed: int) -> bool:
    truth = path / "truth.json"
    if not truth.exists():
        return False
    try:
        doc = json.loads(truth.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return (
        doc.get("scene") == scene
        and doc.get("seed") == seed
        and doc.get("motion") == "reveal"
        and doc.get("occlugrasp_version") == __version__
    )


def reveal_sessions(
    cache_dir: str | Path,
    scenes: Sequence[str] = SCENES,
    seeds: Iterable[int] = range(4),
) -> list[Path]:
    """Paths of ``{scene}-reveal-{seed}`` sessions in ``cache_dir`` (recorded when missing), scene-major order."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    seeds = list(seeds)
    out = []
    for scene in scenes:
        for seed in seeds:
            path = cache / f"{scene}-reveal-{seed}"
            if _cached(path, scene, seed):
                print(f"  session {path.name}: cached", flush=True)
            else:
                t0 = time.perf_counter()
                rec = record_session(load_scene(scene), path, seed=seed, motion="reveal", overwrite=True)
                size = sum(f.stat().st_size for f in path.iterdir()) / 1e6
                print(
                    f"  session {path.name}: recorded {rec.frames} frames ({rec.duration_s:.1f} s, "
                    f"{size:.1f} MB) in {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            out.append(path)
    return out


class HandleSight(NamedTuple):
    """What one frame (or the best frames of a session) shows of one true handle, from noise-free
    casts at the frames' joints.

    ``pixels``: pixels of the handle part (end caps included) within the depth range.
    ``side_pixels``: pixels of its *side* (not a cap) that return depth (in range and within the
    sensor's grazing cutoff). ``side_length`` [m]: how much of the axis the side *shows* along:
    ``SIDE_BIN`` slices of the axis whose side pixels span at least ``SIDE_ARC`` around it,
    times the slice (a sliver of the side past an occluder's edge or at a grazing angle shows
    no curvature to fit, so it doesn't count).
    """

    pixels: int
    side_pixels: int
    side_length: float


SIDE_BIN = 0.005  # [m] axial bins of the visible side length
SIDE_ARC = math.radians(90.0)  # [rad] least arc of the side a slice must show
CAP_MARGIN = 0.001  # [m] exact hits this near a cap's plane are on the cap
MIN_SIDE_LENGTH = 0.05  # [m] = the handle detector's HandleOptions.min_length


def _arcs(group: NDArray[np.int64], theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per distinct ``group`` value: the arc [rad] its angles ``theta`` span, 2π minus the widest gap."""
    if len(group) == 0:
        return np.zeros(0)
    order = np.lexsort((theta, group))
    g, th = group[order], theta[order]
    start = np.r_[True, g[1:] != g[:-1]]
    first = np.flatnonzero(start)
    last = np.r_[first[1:] - 1, len(g) - 1]
    gaps = np.diff(th)
    gaps[~(g[1:] == g[:-1])] = 0.0  # between groups
    widest = np.maximum.reduceat(np.r_[gaps, 0.0], first) if len(gaps) else np.zeros(len(first))
    widest = np.maximum(widest, th[first] + 2 * math.pi - th[last])  # around through ±π
    return np.where(last > first, 2 * math.pi - widest, 0.0)


def frame_sightings(session: str | Path) -> Iterator[dict[str, HandleSight]]:
    """Per frame of the session: a :class:`HandleSight` of each handle of ``truth.json``, by object name."""
    truth = json.loads((Path(session) / "truth.json").read_text())
    world = SimWorld(load_scene(truth["scene"]).perturbed(np.random.default_rng(truth["seed"])))
    renderer = world.renderer
    intr = world.scene.camera.intrinsics
    lo, hi = renderer.noise.min_range, renderer.noise.max_range
    cos_grazing = math.cos(math.radians(renderer.noise.grazing_deg))
    h, w = renderer.shape
    v_px, u_px = np.mgrid[0:h, 0:w]
    rays = np.stack([(u_px - intr.cx) / intr.fx, (v_px - intr.cy) / intr.fy, np.ones((h, w))], axis=-1)
    handles = [(hd, world.parts.index((hd["object"], hd["part"]))) for hd in truth["handles"]]
    for frame in open_session(session).frames():
        T = world.T_world_camera(frame.joints)
        hits = renderer.cast(T)
        in_range = (hits.depth >= lo) & (hits.depth <= hi)
        out = {}
        for hd, mesh in handles:
            m = in_range & (hits.geometry == mesh)
            pixels = int(m.sum())
            m &= hits.cos_incidence >= cos_grazing
            axis, half = np.asarray(hd["axis"], dtype=float), hd["length"] / 2
            rel = (rays[m] * hits.depth[m, None]) @ T[:3, :3].T + T[:3, 3] - np.asarray(hd["centre"])
            t = rel @ axis
            side = np.abs(t) < half - CAP_MARGIN
            u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
            u /= np.linalg.norm(u)
            theta = np.arctan2(rel[side] @ np.cross(axis, u), rel[side] @ u)
            slices = np.floor((t[side] + half) / SIDE_BIN).astype(np.int64)
            n_shown = int(np.count_nonzero(_arcs(slices, theta) >= SIDE_ARC))
            out[hd["object"]] = HandleSight(pixels, int(side.sum()), n_shown * SIDE_BIN)
        yield out


def handle_sightings(
    session: str | Path, frames: Sequence[dict[str, HandleSight]] | None = None
) -> dict[str, HandleSight]:
    """Per handle: the most of each field of :class:`HandleSight` over the frames (each its own best
    frame). ``frames``: the session's :func:`frame_sightings`, when already at hand (they render
    every frame)."""
    best: dict[str, HandleSight] = {}
    for frame in frames if frames is not None else frame_sightings(session):
        for name, s in frame.items():
            b = best.get(name, HandleSight(0, 0, 0.0))
            best[name] = HandleSight(
                max(b.pixels, s.pixels), max(b.side_pixels, s.side_pixels), max(b.side_length, s.side_length)
            )
    return best


def seen_handles(
    session: str | Path, side_only: bool = True, frames: Sequence[dict[str, HandleSight]] | None = None
) -> dict[str, int]:
    """How well each graspable's handle shows in the session, as pixels of its best frame.

    ``side_only`` (default): the most pixels of the handle's **side** returning depth in one frame,
    among the frames that show at least ``MIN_SIDE_LENGTH`` (5 cm) of the side along the axis; 0
    if none does. The benchmarks call a handle *seen* at ≥ 400 px.

    Why this rule: a detector finds a handle from its side, as a run of curved patches along the
    axis. An end cap is a flat disc and shows no cylinder, and a run shorter than the detector's
    ``min_length`` (5 cm) is a rim or a stub it deliberately does not report, so a handle whose
    views show its cap and the top few cm of its side is not one a detector can be asked to find,
    however many pixels the cap fills. Pixels beyond the sensor's grazing cutoff return no depth
    and don't count. Length and pixels come from one frame, so a single view shows a detectable
    handle (the fused map of all frames holds at least that). 400 px are ~35 cm² at 0.5 m.

    ``side_only=False``: the former count, the most pixels of the whole handle part (caps
    included) within the depth range in one frame (``SimWorld.visible_handle_pixels``).
    ``frames`` as in :func:`handle_sightings`.
    """
    best: dict[str, int] = {}
    for frame in frames if frames is not None else frame_sightings(session):
        for name, s in frame.items():
            shows_side = s.side_length >= MIN_SIDE_LENGTH - 1e-9
            px = (s.side_pixels if shows_side else 0) if side_only else s.pixels
            best[name] = max(best.get(name, 0), px)
    return best


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, required=True, help="folder holding the cached sessions")
    ap.add_argument("--seeds", type=int, default=4, help="seeds 0 .. N-1 per scene")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    args = ap.parse_args(argv)
    paths = reveal_sessions(args.cache, args.scenes, range(args.seeds))
    visible = total = 0
    for path in paths:
        seen = seen_handles(path)
        total += len(seen)
        visible += sum(px >= 400 for px in seen.values())
        print(f"{path.name:<20} " + ", ".join(f"{k} {v} side px" for k, v in seen.items()))
    print(f"handles seen (≥ 400 side px in a frame showing ≥ 5 cm of side): {visible} of {total}")
    return 0 if visible == total else 1


if __name__ == "__main__":
    sys.exit(main())
