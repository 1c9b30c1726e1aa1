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
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

import occlugrasp_cli  # noqa: F401  (first: preloads libusb for open3d)
from occlugrasp_cli import __version__
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import SimWorld, load_scene, record_session

__all__ = ["reveal_sessions", "seen_handles"]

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


def seen_handles(session: str | Path) -> dict[str, int]:
    """Most handle pixels of each graspable over the session's frames (noise-free render at the frame's joints)."""
    truth = json.loads((Path(session) / "truth.json").read_text())
    trial = load_scene(truth["scene"]).perturbed(np.random.default_rng(truth["seed"]))
    world = SimWorld(trial)
    best: dict[str, int] = {}
    for frame in open_session(session).frames():
        for name, px in world.visible_handle_pixels(frame.joints).items():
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
        print(f"{path.name:<20} " + ", ".join(f"{k} {v} px" for k, v in seen.items()))
    print(f"handles seen with ≥ 400 px in some frame: {visible} of {total}")
    return 0 if visible == total else 1


if __name__ == "__main__":
    sys.exit(main())
