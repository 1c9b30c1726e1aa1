"""Benchmark: exploration planning — sampling (N = 10 … 1000) against SQP trajectory optimization.

Problems: the three sample sessions and ``--seeds`` seeds of every built-in scene (bathroom,
kitchen, shelf, pantry) and of the hand-written scenes in bench/scenes/, each recorded with the
simulator, fused, and its occluded regions extracted at the last frame; T = 5, M = 2.

Printed: Table I-style rows (median time and cost per method) and the old targets; with
``--baseline TREE``, the optimizer of this tree against that tree's in the same run (both in
worker processes, requests interleaved): medians, p90, ratios, costs against sampling N = 200 /
1000 per problem for both, and the time split per SQP part and continuation stage; unless
``--no-effect``, the optimized and N = 10 plans executed in the simulator (handle pixels seen,
handles newly seen, unknown space left, re-extracted trace).

Usage::

    .venv/bin/python bench/bench_plan.py [--seeds 11] [--cache DIR] [--no-effect] [--baseline|--before TREE]

``--cache DIR`` keeps the recorded sessions and problems between runs (default: a temporary
folder removed at the end).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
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


# ------------------------------------------------------------------ ours against a baseline tree
# Both trees plan in worker processes (python bench/bench_plan.py --worker with PYTHONPATH set to
# the tree), fed the same cached problems; requests alternate between them, so the machine's load
# falls on both alike. A worker only uses APIs both trees have.

SPLIT = (  # (what is timed, owner, attribute) for the time split of the optimizer
    ("gradient (cost + FD)", "belief.problem:ExplorationProblem", "cost_and_gradient"),
    ("QP solve", "planning.qp:TrustRegionQP", "solve"),
    ("camera-step model", "planning.sqp", "_camera_step_model"),
    ("projection", "belief.problem:ExplorationProblem", "project"),
    ("feasibility", "belief.problem:ExplorationProblem", "feasible"),
    ("init: arcs", "planning.sqp", "look_at_arcs"),
    ("init: random samples", "planning.sqp", "sample_controls"),
    ("evaluate (init; ours: each step too)", "belief.problem:ExplorationProblem", "evaluate"),
    ("forward kinematics (every caller)", "robot.model:RobotModel", "T_world_camera"),
)


def _instrument(totals: dict[str, list[float]]) -> None:
    """Wrap the SPLIT functions so that each call adds its wall time to ``totals[name]``."""
    import importlib

    for name, where, attr in SPLIT:
        module, _, owner = where.partition(":")
        target: Any = importlib.import_module(f"occlugrasp_cli.{module}")
        target = getattr(target, owner) if owner else target
        inner = getattr(target, attr)

        def timed(*a: Any, _f: Any = inner, _n: str = name, **k: Any) -> Any:
            t = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                totals[_n][0] += time.perf_counter() - t
                totals[_n][1] += 1

        setattr(target, attr, timed)


def worker(cache: Path) -> int:
    """Plan what stdin asks ({"i", "method", "profile"} a line) and answer "@@" + JSON a line."""
    with open(cache / "bench_cases.pkl", "rb") as f:
        cases = [Case(**d) for d in pickle.load(f)]
    problems = [problem_of(c, world_of(c)) for c in cases]
    planners: dict[str, Any] = {f"sample N={n}": SamplingPlanner(SamplingOptions(n)) for n in SAMPLES}
    planners["optimize"] = OptimizingPlanner()
    OptimizingPlanner().plan(problems[0], np.random.default_rng(12345))  # warm-up
    totals: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    for line in sys.stdin:
        ask = json.loads(line)
        if ask.get("profile") and not totals:
            _instrument(totals)
        i = int(ask["i"])
        r = planners[ask["method"]].plan(problems[i], np.random.default_rng(1000 + i))
        out = {k: getattr(r, k) for k in ("cost", "initial_cost", "plan_time", "iterations", "status")}
        out["stages"] = [s["iterations"] for s in r.stages]
        out["split"] = {k: list(v) for k, v in totals.items()}
        print("@@" + json.dumps(out), flush=True)
    return 0


class Worker:
    """A planning worker process on one tree."""

    def __init__(self, tree: Path, cache: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(tree))
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--cache", str(cache)]
        self.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, i: int, method: str, profile: bool = False) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps({"i": i, "method": method, "profile": profile}) + "\n")
        self.proc.stdin.flush()
        for line in self.proc.stdout:
            if line.startswith("@@"):
                return dict(json.loads(line[2:]))
        raise RuntimeError(f"worker {self.proc.args!r} ended")

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait()


def _p90(values: list[float]) -> float:
    return float(np.percentile(values, 90)) if values else float("nan")


def compare(cases: list[Case], cache: Path, baseline: Path, repeats: int) -> None:
    """Ours against ``baseline`` in the same run: times (interleaved), costs, time split."""
    trees = {"ours": Worker(ROOT, cache), "base": Worker(baseline, cache)}
    n = len(cases)
    times: dict[str, list[list[float]]] = {k: [[] for _ in range(n)] for k in trees}
    opt: dict[str, list[dict[str, Any]]] = {k: [] for k in trees}
    for i in range(n):
        order = list(trees) if i % 2 == 0 else list(reversed(trees))
        last: dict[str, dict[str, Any]] = {}
        for _ in range(repeats):
            for key in order:
                last[key] = trees[key].ask(i, "optimize")
                times[key][i].append(1000 * last[key]["plan_time"])
        for key in trees:
            opt[key].append(last[key])
    sampled = {
        f"{k} N={s}": [trees[k].ask(i, f"sample N={s}") for i in range(n)] for k in trees for s in (200, 1000)
    }
    split = {k: _profile(trees[k], n) for k in trees}
    for w in trees.values():
        w.close()
    med = {k: [float(np.median(t)) for t in times[k]] for k in trees}
    _print_comparison(cases, med, opt, sampled, repeats)
    _print_split(split, opt, n)


def _profile(w: Worker, n: int) -> dict[str, list[float]]:
    """The time split of one more optimize pass over every problem (instrumented, not timed)."""
    first = w.ask(0, "optimize", profile=True)["split"]
    last = first
    for i in range(n):
        last = w.ask(i, "optimize", profile=True)["split"]
    return {k: [last[k][0] - first.get(k, [0, 0])[0], last[k][1] - first.get(k, [0, 0])[1]] for k in last}


def _print_comparison(
    cases: list[Case],
    med: dict[str, list[float]],
    opt: dict[str, list[dict[str, Any]]],
    sampled: dict[str, list[dict[str, Any]]],
    repeats: int,
) -> None:
    groups = {"all": list(range(len(cases)))}
    groups["built-in scenes"] = [i for i, c in enumerate(cases) if not c.scene.endswith(".json")]
    groups["bench/scenes"] = [i for i, c in enumerate(cases) if c.scene.endswith(".json")]
    print(f"\nOptimize, ours vs the baseline tree (same run, interleaved, median of {repeats} per problem):")
    print(
        "| problems | n | base median [ms] | ours median | ratio | base p90 | ours p90 | ratio | base max | ours max |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, idx in groups.items():
        if not idx:
            continue
        b, o = [med["base"][i] for i in idx], [med["ours"][i] for i in idx]
        print(
            f"| {name} | {len(idx)} | {_median(b):.1f} | {_median(o):.1f} | {_median(b) / _median(o):.2f}× "
            f"| {_p90(b):.1f} | {_p90(o):.1f} | {_p90(b) / _p90(o):.2f}× | {max(b):.0f} | {max(o):.0f} |"
        )
    scenes = sorted({Path(c.scene).stem for c in cases})
    print(f"scenes: {len(scenes)} ({', '.join(scenes)})")
    print("\n| quality (optimize cost ≤ sampling) | base | ours |")
    print("|---|---:|---:|")
    for s in (200, 1000):
        row = []
        for k in ("base", "ours"):
            ref = sampled[f"{k} N={s}"]
            row.append(sum(o["cost"] <= r["cost"] * (1 + 1e-9) for o, r in zip(opt[k], ref, strict=True)))
        print(f"| ≤ N={s} | {row[0]}/{len(cases)} | {row[1]}/{len(cases)} |")
    its = {k: [o["iterations"] for o in opt[k]] for k in opt}
    print(
        f"QP solves median / max: base {_median(its['base']):.0f} / {max(its['base'])}, "
        f"ours {_median(its['ours']):.0f} / {max(its['ours'])}"
    )
    print(
        "\n| problem | N=200 (base / ours) | N=1000 (base / ours) | optimize base | ours | time base [ms] | ours | QP solves base / ours |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for i, c in enumerate(cases):
        a200, b200 = sampled["base N=200"][i]["cost"], sampled["ours N=200"][i]["cost"]
        a1k, b1k = sampled["base N=1000"][i]["cost"], sampled["ours N=1000"][i]["cost"]
        print(
            f"| {c.name} | {a200:.4g} / {b200:.4g} | {a1k:.4g} / {b1k:.4g} | {opt['base'][i]['cost']:.4g} "
            f"| {opt['ours'][i]['cost']:.4g} | {med['base'][i]:.0f} | {med['ours'][i]:.0f} "
            f"| {opt['base'][i]['iterations']} / {opt['ours'][i]['iterations']} |"
        )


def _print_split(
    split: dict[str, dict[str, list[float]]], opt: dict[str, list[dict[str, Any]]], n: int
) -> None:
    print(
        "\nTime split of optimize (instrumented pass; nested calls counted in both, e.g. projection in init):"
    )
    print(
        "| part | base [ms/plan] | ours [ms/plan] | base [ms/call] | ours [ms/call] | calls/plan base / ours |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, _, _ in SPLIT:
        b, o = split["base"].get(name, [0.0, 0]), split["ours"].get(name, [0.0, 0])
        print(
            f"| {name} | {1000 * b[0] / n:.1f} | {1000 * o[0] / n:.1f} | {1000 * b[0] / max(b[1], 1):.2f} "
            f"| {1000 * o[0] / max(o[1], 1):.2f} | {b[1] / n:.1f} / {o[1] / n:.1f} |"
        )
    for k in ("base", "ours"):
        per_stage: dict[int, list[int]] = defaultdict(list)
        for plan in opt[k]:
            for j, its in enumerate(plan["stages"]):
                per_stage[j].append(its)
        shown = ", ".join(f"stage {j + 1}: {sum(v)} in {len(v)} plans" for j, v in sorted(per_stage.items()))
        print(f"QP solves per continuation stage, {k}: {shown}")


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=11, help="extra seeds per built-in scene (default 11)")
    parser.add_argument("--cache", type=Path, default=None, help="keep recorded problems here between runs")
    parser.add_argument("--no-effect", action="store_true", help="skip the execution check in the simulator")
    parser.add_argument(
        "--baseline",
        "--before",
        type=Path,
        default=None,
        help="a worktree of the code before: time it against ours",
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed optimize runs per problem and tree")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args.cache)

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
        if args.baseline is not None:
            with open(cache / "bench_cases.pkl", "wb") as f:
                pickle.dump([c.__dict__ for c in cases], f)
            compare(cases, cache, args.baseline, args.repeats)

        worlds = [world_of(c) for c in cases]
        results = in_process(cases, worlds)
        if not args.no_effect:
            effects(cases, worlds, results)
    return 0


def in_process(cases: list[Case], worlds: list[SimWorld]) -> dict[str, list[PlanResult]]:
    """Every planner on every problem in this process: Table I rows, issue 17's targets, costs."""
    planners: dict[str, Any] = {f"sample N={n}": SamplingPlanner(SamplingOptions(n)) for n in SAMPLES}
    planners["optimize"] = OptimizingPlanner()
    results: dict[str, list[PlanResult]] = {k: [] for k in planners}
    problems = [problem_of(c, w) for c, w in zip(cases, worlds, strict=True)]
    # Warm-up (the QP's first build; numpy/BLAS first calls) outside the timings.
    OptimizingPlanner().plan(problems[0], np.random.default_rng(12345))
    for i, problem in enumerate(problems):
        for key, planner in planners.items():
            results[key].append(planner.plan(problem, np.random.default_rng(1000 + i)))
    print("\n| method | median plan time [ms] | p90 [ms] | median cost | mean cost | found |")
    print("|---|---:|---:|---:|---:|---:|")
    for key, rs in results.items():
        ms = [1000 * r.plan_time for r in rs]
        print(
            f"| {key} | {_median(ms):.1f} | {_p90(ms):.1f} | {_median([r.cost for r in rs]):.4g} "
            f"| {statistics.fmean(r.cost for r in rs):.4g} | {sum(r.found for r in rs)}/{len(rs)} |"
        )
    opt, s200, s1000 = results["optimize"], results["sample N=200"], results["sample N=1000"]
    ms = [1000 * r.plan_time for r in opt]
    beats200 = sum(o.cost <= s.cost for o, s in zip(opt, s200, strict=True)) / len(opt)
    beats1000 = sum(o.cost <= s.cost for o, s in zip(opt, s1000, strict=True)) / len(opt)
    not_worse = all(o.cost <= o.initial_cost + 1e-12 for o in opt)
    rows = [
        ("optimize median time ≤ 50 ms", f"{_median(ms):.1f} ms", _median(ms) <= 50),
        ("optimize p90 time ≤ 100 ms", f"{_p90(ms):.1f} ms", _p90(ms) <= 100),
        ("optimize cost ≤ sample N=200 on 100 %", f"{100 * beats200:.0f} %", beats200 == 1),
        ("optimize cost ≤ sample N=1000 on ≥ 90 %", f"{100 * beats1000:.0f} %", beats1000 >= 0.9),
        ("optimize never above its initialization", "all" if not_worse else "NOT all", not_worse),
    ]
    print("\n| target (issue 17, this process) | measured | met |\n|---|---:|:---:|")
    for name, value, met in rows:
        print(f"| {name} | {value} | {'yes' if met else 'NO'} |")
    statuses: dict[str, int] = defaultdict(int)
    for r in opt:
        statuses[r.status] += 1
    print(
        f"\noptimize statuses: {dict(statuses)}; median QP solves {_median([r.iterations for r in opt]):.0f}"
    )
    print("\n| problem | regions | sample N=10 | N=200 | N=1000 | optimize | init | time [ms] |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for i, c in enumerate(cases):
        print(
            f"| {c.name} | {problems[i].n_regions} | {results['sample N=10'][i].cost:.4g} | {s200[i].cost:.4g} "
            f"| {s1000[i].cost:.4g} | {opt[i].cost:.4g} | {opt[i].initial_cost:.4g} | {ms[i]:.0f} |"
        )
    return results


def effects(cases: list[Case], worlds: list[SimWorld], results: dict[str, list[PlanResult]]) -> None:
    """The optimized and N = 10 plans executed in the simulator (see :func:`effect`)."""
    opt = results["optimize"]
    print("\nEffect (executed in the simulator, fused, regions re-extracted from the start viewpoint):")
    print(
        "| problem | handles hidden | newly seen: opt / N=10 | handle px: opt / N=10 "
        "| regions' unknown left: opt / N=10 | trace before | re-extracted: opt / N=10 |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    pairs = []
    for i, c in enumerate(cases):
        e_opt, e_s10 = effect(c, worlds[i], opt[i]), effect(c, worlds[i], results["sample N=10"][i])
        pairs.append((e_opt, e_s10))
        print(
            f"| {c.name} | {e_opt['hidden']} | {e_opt['newly_seen']} / {e_s10['newly_seen']} | "
            f"{e_opt['pixels']} / {e_s10['pixels']} | "
            f"{100 * e_opt['unknown_left']:.0f} % / {100 * e_s10['unknown_left']:.0f} % | {e_opt['trace_before']:.4f} | "
            f"{e_opt['trace_after']:.4f} / {e_s10['trace_after']:.4f} |"
        )
    n = len(cases)

    def count(key: str, sign: int) -> int:
        return sum(sign * (a[key] - b[key]) > 0 for a, b in pairs)

    def total(key: str, which: int) -> int:
        return sum(p[which][key] for p in pairs)

    print(
        f"\noptimize saw more handle pixels than N=10 on {count('pixels', 1)}/{n} problems "
        f"({total('pixels', 0)} vs {total('pixels', 1)} in all; handles newly seen {total('newly_seen', 0)} vs "
        f"{total('newly_seen', 1)}); left less of the regions' unknown space on {count('unknown_left', -1)}/{n} "
        f"(median {100 * _median([a['unknown_left'] for a, _ in pairs]):.0f} % vs "
        f"{100 * _median([b['unknown_left'] for _, b in pairs]):.0f} % still unknown); left a smaller re-extracted "
        f"trace on {count('trace_after', -1)}/{n} (new geometry makes new regions, so this one compares poorly)."
    )


if __name__ == "__main__":
    raise SystemExit(main())
