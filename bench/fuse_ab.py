"""Before/after of the fuse stage in one run: this tree against a baseline checkout of occlugrasp.

The baseline's ``occlugrasp_cli`` is imported a second time under another name
(``occlugrasp_base``), so both run in one process on the same frames, interleaved, and the
machine's load hits them alike. Used by ``bench_fuse.py --baseline DIR``.
"""

from __future__ import annotations

import gc
import importlib
import importlib.util
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from tables import med, table

import occlugrasp_cli
from occlugrasp_cli.mapping import fuse_session
from occlugrasp_cli.session import open_session

BASE = "occlugrasp_base"


def load_baseline(root: Path) -> ModuleType:
    """The baseline checkout's package ``root/occlugrasp_cli`` as module ``occlugrasp_base``."""
    pkg = root / "occlugrasp_cli"
    if not (pkg / "__init__.py").is_file():
        raise SystemExit(f"--baseline {root}: no occlugrasp_cli/ there")
    if BASE not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            BASE, pkg / "__init__.py", submodule_search_locations=[str(pkg)]
        )
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[BASE] = mod
        spec.loader.exec_module(mod)
    return sys.modules[BASE]


class Variant:
    """One tree's fuse stage: open, fuse_session (bounds, loop, class counts), writing."""

    def __init__(self, name: str, package: str) -> None:
        self.name = name
        self.session = importlib.import_module(f"{package}.session")
        self.mapping = importlib.import_module(f"{package}.mapping")
        self.tsdf = importlib.import_module(f"{package}.mapping.tsdf")
        self.plyio = importlib.import_module(f"{package}.plyio")

    def stage(self, path: Path, out: Path) -> tuple[dict[str, float], Any]:
        c0, t0 = time.process_time(), time.perf_counter()
        session = self.session.open_session(path)
        t1 = time.perf_counter()
        res = self.mapping.fuse_session(session)
        t2 = time.perf_counter()
        m = res.map
        m.save(out / f"{self.name}_tsdf.npz")
        self.plyio.write_cloud(out / f"{self.name}_surface.ply", m.surface_cloud())
        self.plyio.write_mesh(out / f"{self.name}_mesh.ply", m.mesh())
        t3, c3 = time.perf_counter(), time.process_time()
        s = res.summary
        sec = s["seconds"]
        used = s["frames"]["used"]
        loop = sec["read_decode_pose"] + sec["integrate"]
        row = {
            "open": t1 - t0,
            "bounds": sec["bounds"],
            "loop": loop,
            "rdp_ms": 1000 * sec["read_decode_pose"] / used,
            "int_ms": 1000 * sec["integrate"] / used,
            "extract": sec["extract"],
            "write": t3 - t2,
            "fuse_stage": t2 - t0,
            "whole": t3 - t0,
            "loop_fps": used / loop,
            "stage_fps": used / (t2 - t0),
            "whole_fps": used / (t3 - t0),
            "cpu": c3 - c0,
        }
        return row, m


ROWS = [
    ("open_session [s]", "open"),
    ("bounds (session_bounds + map alloc) [s]", "bounds"),
    ("frame loop [s]", "loop"),
    ("  read + decode + pose [ms/frame]", "rdp_ms"),
    ("  integrate [ms/frame]", "int_ms"),
    ("class counts (extract) [s]", "extract"),
    ("writing: tsdf.npz + surface.ply + mesh.ply [s]", "write"),
    ("open + fuse_session [s]", "fuse_stage"),
    ("whole stage: open + fuse_session + writing [s]", "whole"),
    ("frame loop frames/s", "loop_fps"),
    ("open + fuse_session frames/s", "stage_fps"),
    ("whole stage frames/s", "whole_fps"),
    ("whole stage CPU time, all threads [s]", "cpu"),
]


def bench_before_after(path: Path, tmp: Path, baseline: Path, repeats: int, rounds: int) -> dict[str, float]:
    """Whole stage and frame loop of this tree and the baseline, interleaved; per-frame integrate
    on pre-decoded frames, interleaved frame by frame. Returns the medians (after, before) by key."""
    load_baseline(baseline)
    new, old = Variant("after", "occlugrasp_cli"), Variant("before", BASE)
    runs: dict[str, list[dict[str, float]]] = {"after": [], "before": []}
    same: list[bool] = []
    for k in range(repeats):
        maps = {}
        for v in (new, old) if k % 2 == 0 else (old, new):
            gc.collect()
            row, maps[v.name] = v.stage(path, tmp)
            runs[v.name].append(row)
        a, b = maps["after"], maps["before"]
        same.append(bool(np.array_equal(a.tsdf, b.tsdf) and np.array_equal(a.weight, b.weight)))
        del maps, a, b
    gc.collect()

    # integrate alone, on frames decoded beforehand, alternating which goes first.
    frames = list(open_session(path).frames())
    ref = fuse_session(open_session(path)).map
    bounds = ref.bounds
    m_new = new.tsdf.TsdfMap(bounds, ref.voxel_size, ref.truncation)
    m_old = old.tsdf.TsdfMap(old.tsdf.Bounds(bounds.lo, bounds.hi), ref.voxel_size, ref.truncation)
    del ref
    times: dict[str, list[float]] = {"after": [], "before": []}
    n = 0
    for _ in range(rounds):
        for f in frames:
            pair = [("after", m_new), ("before", m_old)]
            for name, m in pair if n % 2 == 0 else pair[::-1]:
                t = time.perf_counter()
                m.integrate(f)
                times[name].append(time.perf_counter() - t)
            n += 1
    same_int = bool(np.array_equal(m_new.tsdf, m_old.tsdf) and np.array_equal(m_new.weight, m_old.weight))
    t_after, t_before = (np.asarray(times[k]) * 1000 for k in ("after", "before"))

    out: dict[str, float] = {}
    rows = []
    for label, key in ROWS:
        a, b = med([r[key] for r in runs["after"]]), med([r[key] for r in runs["before"]])
        out[f"after_{key}"], out[f"before_{key}"] = a, b
        rows.append([label, b, a, a / b if b else float("nan")])
    a, b = med(t_after), med(t_before)
    out["after_integrate_ms"], out["before_integrate_ms"] = a, b
    rows.append(["TsdfMap.integrate, pre-decoded frames [ms/frame]", b, a, a / b])
    rows.append(["  (paired per-frame median of after/before)", "", "", med(t_after / t_before)])
    table(
        f"1c. before/after: this tree vs the baseline {baseline} ({occlugrasp_cli.__name__} vs {BASE}), "
        f"{repeats} runs each alternating, integrate {len(frames)} frames × {rounds} rounds interleaved",
        ["", "before", "after", "after/before"],
        rows,
        note=(
            f"grids (tsdf, weight) bit-identical before/after: whole stage {all(same)} ({len(same)} runs), "
            f"integrate alone {same_int}\n"
            "writing = what the map writes (TsdfMap.save, write_cloud(surface_cloud), write_mesh(mesh)); "
            "run_fuse also draws fuse.png (report.figures), not timed here"
        ),
    )
    out["identical"] = float(all(same) and same_int)
    return out


__all__ = ["bench_before_after", "load_baseline"]
