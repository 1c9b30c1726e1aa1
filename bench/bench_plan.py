"""Benchmark: exploration planning — sampling (N = 10 … 1000) against SQP trajectory optimization.

Planning problems: the three sample sessions and more seeds of the built-in scenes, each recorded
with the simulator, fused, and its occluded regions extracted at the last frame; the plan starts
from the last frame's joints. T = 5, M = 2. Every planner plans every problem once (seeded).

Printed:

1. Table I-style rows: median plan time and median cost (at the final sharp slope) per method.
2. The targets: optimize median time ≤ 100 ms; sample N = 1000 median time ≤ 100 ms;
   optimize cost ≤ sample N = 200 on ≥ 80 % of problems; optimize median cost ≤ sample N = 1000.
3. Effect: the optimized and the N = 10 sampled trajectories are executed in the simulator
   (depth rendered at two frames per step, fused into a fresh fusion of the session, regions
   re-extracted from the plan's start viewpoint): true handle pixels seen along the way, handles
   newly seen, and the regions' summed covariance trace after re-extraction.

Usage::

    .venv/bin/python bench/bench_plan.py [--seeds 11] [--cache DIR] [--no-effect]

``--cache DIR`` keeps the recorded sessions and problems between runs (default: a temporary
folder removed at the end).
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import occlugrasp_cli  # noqa: F401  (preloads libusb before open3d)
from occlugrasp_cli.belief import CameraModel, ExplorationProblem
from occlugrasp_cli.frontiers import FrontierSet, extract_regions
from occlugrasp_cli.mapping import fuse_session
from occlugrasp_cli.planning import (
    OptimizingPlanner,
    PlanResult,
    SamplingOptions,
    SamplingPlanner,
)
from occlugrasp_cli.session import Intrinsics, open_session
from occlugrasp_cli.sim import SimWorld, load_scene, record_session

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_SCENES = ("bathroom", "kitchen", "shelf")  # the scenes with a committed sample session
# Built-in scenes, then the hand-written ones under bench/scenes/ (unlike the built-in ones: the
# camera on the robot's right or above its base, two regions behind occluders of different heights,
# one camera starting close to a tall occluder).
SCENES: tuple[str, ...] = (
    "bathroom",
    "kitchen",
    "shelf",
    "pantry",
    *(str(p) for p in sorted((ROOT / "bench" / "scenes").glob("*.json"))),
)
SAMPLES = (10, 50, 100, 200, 1000)
HORIZON = 5
REGIONS = 2
FRAMES_PER_STEP = 2  # frames rendered per executed step in the effect check


@dataclass
class Case:
    """One planning problem: where it came from and what planning needs."""

    name: str
    scene: str
    seed: int
    session: Path
    frontiers: FrontierSet
    joints: np.ndarray
    intrinsics: Intrinsics


def _case(name: str, scene: str, seed: int, session: Path) -> Case:
    s = open_session(session)
    fused = fuse_session(s)
    assert fused.joints is not None
    fs = extract_regions(fused.map, fused.T_world_camera[-1][:3, 3])
    return Case(name, scene, seed, session, fs, fused.joints[-1], s.intrinsics)


def make_cases(cache: Path, seeds: int) -> tuple[list[Case], list[str]]:
    """The planning problems (cached in ``cache``) and the names of those without a region."""
    store = cache / "cases.pkl"
    cases: list[Case] = []
    if store.exists():  # stored as plain dicts: a pickled dataclass of __main__ would not load elsewhere
        with open(store, "rb") as f:
            cases = [Case(**d) for d in pickle.load(f)]
    have = {c.name for c in cases}
    wanted = [(f"{scene}-sample", scene, 0, ROOT / "sample_sessions" / scene) for scene in SAMPLE_SCENES]
    for seed in range(1, seeds + 1):
        for scene in SCENES:
            label = Path(scene).stem
            wanted.append((f"{label}-{seed}", scene, seed, cache / "sessions" / f"{label}_{seed}"))
    t0 = time.perf_counter()
    for name, scene, seed, path in wanted:
        if name in have:
            continue
        if not path.exists():
            record_session(load_scene(scene), path, seed=seed)
        cases.append(_case(name, scene, seed, path))
        print(
            f"  problem {name}: {len(cases[-1].frontiers.regions)} regions ({time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
        )
    with open(store, "wb") as f:
        pickle.dump([c.__dict__ for c in cases], f)
    order = {w[0]: i for i, w in enumerate(wanted)}
    cases = sorted((c for c in cases if c.name in order), key=lambda c: order[c.name])
    empty = [c.name for c in cases if not c.frontiers.regions]
    return [c for c in cases if c.frontiers.regions], empty


def world_of(case: Case) -> SimWorld:
    """The simulated trial the case was recorded from (record_session perturbs with default_rng(seed))."""
    return SimWorld(load_scene(case.scene).perturbed(np.random.default_rng(case.seed)))


def problem_of(case: Case, world: SimWorld) -> ExplorationProblem:
    return ExplorationProblem.from_frontiers(
        world.robot,
        case.frontiers,
        case.joints,
        horizon=HORIZON,
        regions=REGIONS,
        camera=CameraModel(case.intrinsics),
    )


def region_voxels(case: Case, m: Any, stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Voxel indices (K, 3) inside the 2σ ellipsoids of the case's regions (every ``stride``-th
    voxel along each axis), and which of them are unknown in map ``m``."""
    out = []
    for region in case.frontiers.regions[:REGIONS]:
        half = 2.0 * np.sqrt(np.diag(region.covariance))
        lo = np.maximum(m.world_to_index(region.mean - half), 0)
        hi = np.minimum(m.world_to_index(region.mean + half) + 1, np.asarray(m.shape))
        axes = [np.arange(a, b, stride) for a, b in zip(lo, hi, strict=True)]
        ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        d = m.index_to_world(ijk) - region.mean
        inside = np.einsum("ki,ij,kj->k", d, np.linalg.inv(region.covariance), d) <= 4.0
        out.append(ijk[inside])
    ijk = np.concatenate(out) if out else np.zeros((0, 3), dtype=np.int64)
    unknown = m.unknown[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    return ijk, unknown


def effect(case: Case, world: SimWorld, result: PlanResult) -> dict[str, Any]:
    """Execute ``result`` in the simulator: handle pixels seen, newly seen handles, re-extracted trace."""
    q = result.joints
    before = world.visible_handle_pixels(q[0])
    pixels = 0
    newly: set[str] = set()
    fused = fuse_session(open_session(case.session))
    ijk, unknown_before = region_voxels(case, fused.map)
    rng = np.random.default_rng(case.seed)
    s = np.linspace(0.0, 1.0, FRAMES_PER_STEP + 1)[1:]
    for t in range(len(q) - 1):
        for a in s:
            qt = q[t] + a * (q[t + 1] - q[t])
            seen = world.visible_handle_pixels(qt)
            pixels += sum(seen.values())
            newly |= {k for k, v in seen.items() if v > 0 and before.get(k, 0) == 0}
            fused.map.integrate_depth(world.render(qt, rng), case.intrinsics, world.T_world_camera(qt))
    # Re-extract from the viewpoint the plan started at, as the regions were: what is still
    # unknown behind the same occluders, seen the same way (the final camera may be off the map).
    after = extract_regions(fused.map, case.frontiers.camera_position)
    unknown_after = fused.map.unknown[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    still = float(np.count_nonzero(unknown_after & unknown_before)) / max(
        int(np.count_nonzero(unknown_before)), 1
    )
    trace_before = sum(r.trace for r in case.frontiers.regions[:REGIONS])
    trace_after = sum(r.trace for r in after.regions[:REGIONS])
    hidden = [k for k, v in before.items() if v == 0]
    return {
        "pixels": pixels,
        "newly_seen": len(newly),
        "hidden": len(hidden),
        "trace_before": trace_before,
        "trace_after": trace_after,
        "unknown_left": still,
    }


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=11, help="extra seeds per built-in scene (default 11)")
    parser.add_argument("--cache", type=Path, default=None, help="keep recorded problems here between runs")
    parser.add_argument("--no-effect", action="store_true", help="skip the execution check in the simulator")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="bench_plan_") as tmp:
        cache = args.cache or Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        cases, empty = make_cases(cache, args.seeds)
        print(
            f"{len(cases)} planning problems (T = {HORIZON}, M = {REGIONS}) made in "
            f"{time.perf_counter() - t0:.0f} s; {len(empty)} without an occluded region skipped"
            + (f": {', '.join(empty)}" if empty else "")
        )

        planners: dict[str, Any] = {f"sample N={n}": SamplingPlanner(SamplingOptions(n)) for n in SAMPLES}
        planners["optimize"] = OptimizingPlanner()
        results: dict[str, list[PlanResult]] = {k: [] for k in planners}
        worlds = [world_of(c) for c in cases]
        problems = [problem_of(c, w) for c, w in zip(cases, worlds, strict=True)]
        # Warm-up (cvxpy compiles the QP once per shape; numpy/BLAS first calls) outside the timings.
        OptimizingPlanner().plan(problems[0], np.random.default_rng(12345))
        for i, problem in enumerate(problems):
            for key, planner in planners.items():
                results[key].append(planner.plan(problem, np.random.default_rng(1000 + i)))

        print()
        print("| method | median plan time [ms] | median cost | mean cost | found |")
        print("|---|---:|---:|---:|---:|")
        for key, rs in results.items():
            print(
                f"| {key} | {1000 * _median([r.plan_time for r in rs]):.1f} | {_median([r.cost for r in rs]):.4g} "
                f"| {statistics.fmean(r.cost for r in rs):.4g} | {sum(r.found for r in rs)}/{len(rs)} |"
            )

        opt = results["optimize"]
        s200, s1000 = results["sample N=200"], results["sample N=1000"]
        beats200 = sum(o.cost <= s.cost for o, s in zip(opt, s200, strict=True)) / len(opt)
        t_opt = 1000 * _median([r.plan_time for r in opt])
        t_1000 = 1000 * _median([r.plan_time for r in s1000])
        c_opt, c_1000 = _median([r.cost for r in opt]), _median([r.cost for r in s1000])
        not_worse = all(o.cost <= o.initial_cost + 1e-12 for o in opt)
        print()
        print("| target | measured | met |")
        print("|---|---:|:---:|")
        print(f"| optimize median time ≤ 100 ms | {t_opt:.1f} ms | {'yes' if t_opt <= 100 else 'NO'} |")
        print(
            f"| sample N=1000 median time ≤ 100 ms | {t_1000:.1f} ms | {'yes' if t_1000 <= 100 else 'NO'} |"
        )
        print(
            f"| optimize cost ≤ sample N=200 on ≥ 80 % | {100 * beats200:.0f} % | {'yes' if beats200 >= 0.8 else 'NO'} |"
        )
        print(
            f"| optimize median cost ≤ sample N=1000's | {c_opt:.4g} vs {c_1000:.4g} | "
            f"{'yes' if c_opt <= c_1000 else 'NO'} |"
        )
        print(
            f"| optimize never above its initialization | {'all' if not_worse else 'NOT all'} | {'yes' if not_worse else 'NO'} |"
        )
        statuses: dict[str, int] = {}
        for r in opt:
            statuses[r.status] = statuses.get(r.status, 0) + 1
        print(f"\noptimize statuses: {statuses}; median QP solves {_median([r.iterations for r in opt]):.0f}")

        print("\n| problem | regions | sample N=10 | N=200 | N=1000 | optimize | init | time [ms] |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for i, c in enumerate(cases):
            print(
                f"| {c.name} | {problems[i].n_regions} | {results['sample N=10'][i].cost:.4g} | {s200[i].cost:.4g} "
                f"| {s1000[i].cost:.4g} | {opt[i].cost:.4g} | {opt[i].initial_cost:.4g} | {1000 * opt[i].plan_time:.0f} |"
            )

        if args.no_effect:
            return 0
        print("\nEffect (executed in the simulator, fused, regions re-extracted from the start viewpoint):")
        print(
            "| problem | handles hidden | newly seen: opt / N=10 | handle px: opt / N=10 "
            "| regions' unknown left: opt / N=10 | trace before | re-extracted: opt / N=10 |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        more_pixels = more_trace = more_explored = 0
        left: dict[str, list[float]] = {"opt": [], "s10": []}
        sums = {"opt_px": 0, "s10_px": 0, "opt_new": 0, "s10_new": 0}
        for i, c in enumerate(cases):
            e_opt = effect(c, worlds[i], opt[i])
            e_s10 = effect(c, worlds[i], results["sample N=10"][i])
            more_pixels += e_opt["pixels"] > e_s10["pixels"]
            more_trace += e_opt["trace_after"] < e_s10["trace_after"]
            more_explored += e_opt["unknown_left"] < e_s10["unknown_left"]
            left["opt"].append(e_opt["unknown_left"])
            left["s10"].append(e_s10["unknown_left"])
            sums["opt_px"] += e_opt["pixels"]
            sums["s10_px"] += e_s10["pixels"]
            sums["opt_new"] += e_opt["newly_seen"]
            sums["s10_new"] += e_s10["newly_seen"]
            print(
                f"| {c.name} | {e_opt['hidden']} | {e_opt['newly_seen']} / {e_s10['newly_seen']} | "
                f"{e_opt['pixels']} / {e_s10['pixels']} | "
                f"{100 * e_opt['unknown_left']:.0f} % / {100 * e_s10['unknown_left']:.0f} % | {e_opt['trace_before']:.4f} | "
                f"{e_opt['trace_after']:.4f} / {e_s10['trace_after']:.4f} |"
            )
        n = len(cases)
        print(
            f"\noptimize saw more handle pixels than N=10 on {more_pixels}/{n} problems "
            f"({sums['opt_px']} vs {sums['s10_px']} in all; handles newly seen {sums['opt_new']} vs {sums['s10_new']}); "
            f"left less of the regions' unknown space on {more_explored}/{n} (median "
            f"{100 * _median(left['opt']):.0f} % vs {100 * _median(left['s10']):.0f} % still unknown); "
            f"left a smaller re-extracted trace on {more_trace}/{n} (new geometry makes new regions, "
            "so this one compares poorly)."
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
