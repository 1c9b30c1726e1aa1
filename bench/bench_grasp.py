"""Benchmark of the grasp stage (``occlugrasp_cli.grasping``) on simulated sessions that see the handles.

Run: ``.venv/bin/python bench/bench_grasp.py [--quick] [--seeds 4] [--cache DIR] [--before DIR] [--repeats 3]``

Sessions: one ``sim record --motion reveal`` session per built-in scene and seed
(``bench/sessions.py``; cached in ``--cache``). Each is fused at the defaults (``fuse_session``),
and the grasp stage runs as ``occlugrasp grasp`` does (``find_and_plan_grasp``: handles on the
fused surface, the table, a grasp from the last recorded joints).

1. **Grasp planning** for every seen true handle that a detection matches: ``plan_grasp`` with
   that detection's id, timed. A plan *succeeds* when it is found, its whole trajectory is
   collision-free against ``truth_mesh.ply`` (the arm's collision shapes vs the true scene mesh,
   padding 0, every 0.01 rad; independent of the planner's own map) and the grasp pose puts the
   true handle between the fingers (``between_fingers`` with the true centre, axis, radius and
   length). A handle is *reachable* when the simulator's oracle (``occlugrasp_cli.sim.oracle_grasp``)
   finds a grasp in the session's true trial: every candidate pose around the true handle (free
   corridor judged on the true scene), IK, the approach collision-free against the true objects
   (the target's handle excepted, as the simulator's judge allows) and the true handle between the
   fingers, and an OMPL path from the same start; here with no padding and no reach margin (the
   bench asks whether a grasp exists at all, not whether it is a good test case). The targets are
   on the reachable handles.
2. **Baseline** in the same run: the same problems planned with OMPL's plain RRT instead of
   RRT-Connect + shortcutting (ratio of median planning times).
3. **Before** (``--before DIR``: a checkout of the code before, e.g. ``git worktree add DIR <commit>``):
   its ``plan_grasp`` (imported from ``DIR/occlugrasp_cli`` as a second package, with its own
   options and camera views) on the same problems, interleaved with ours ``--repeats`` times, so
   that the machine's load cancels out in the ratio of the medians; its success is judged as ours.
4. **Time split**: the median per step of ``GraspPlan.seconds`` (ours), so the next bottleneck shows.

A final table lists every target with PASS/FAIL; the exit code is 1 if any target fails.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from bench_handles import Cylinder, truth_cylinders
from sessions import reveal_sessions, seen_handles
from tables import fmt, med, pct, table

import occlugrasp_cli  # noqa: F401  (first: preloads libusb for open3d)
from occlugrasp_cli.grasping import (
    GRIPPERS,
    CameraViews,
    CollisionChecker,
    GraspOptions,
    PathOptions,
    between_fingers,
    find_and_plan_grasp,
    mesh_obstacles,
    plan_grasp,
    trajectory_contacts,
)
from occlugrasp_cli.mapping import fuse_session
from occlugrasp_cli.robot import ArmGeometry
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import BUILTIN_SCENES, OracleOptions, Scene, load_scene, oracle_grasp, seeded_trial

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

TARGET_SECONDS = 0.3  # issue 17: median on a quiet machine (0.82 s before)
TARGET_RATIO = 0.82 / 0.3  # before / ours: what takes the quiet machine's 0.82 s median to 0.3 s
TARGET_SUCCESS = 0.95


def load_before(root: Path) -> Any:
    """``occlugrasp_cli.grasping`` of the checkout ``root``, imported as the package ``occlugrasp_before``."""
    init = root / "occlugrasp_cli" / "__init__.py"
    if not init.is_file():
        raise SystemExit(f"--before {root}: no occlugrasp_cli/ there")
    spec = importlib.util.spec_from_file_location(
        "occlugrasp_before", init, submodule_search_locations=[str(init.parent)]
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["occlugrasp_before"] = module
    spec.loader.exec_module(module)
    return importlib.import_module("occlugrasp_before.grasping")


@dataclass
class Trial:
    name: str
    session: Path
    robot: object
    fused: object
    points: np.ndarray
    normals: np.ndarray
    intrinsics: object
    mesh: object
    detection: object
    plan: object
    table: object
    seconds: float
    truth: list[Cylinder]
    seen: dict[str, int]
    scene: Scene  # the session's trial (the built-in scene perturbed by its seed)


def load_trial(session: Path) -> Trial:
    s = open_session(session)
    fused = fuse_session(s)
    cloud = fused.map.surface_cloud()
    points, normals = np.asarray(cloud.points), np.asarray(cloud.normals)
    t0 = time.perf_counter()
    mesh = fused.map.mesh()
    detection, plan, table_ = find_and_plan_grasp(
        s.robot,
        fused.map,
        points,
        normals,
        fused.T_world_camera,
        fused.joints,
        s.intrinsics,
        surface_mesh=mesh,
    )
    seconds = time.perf_counter() - t0
    truth = json.loads((session / "truth.json").read_text())
    scene = seeded_trial(load_scene(truth["scene"]), int(truth["seed"]))
    # The oracle judges the scene as it is now: a session recorded from an older version of the
    # scene file would be judged against other objects.
    if [h.centre.round(6).tolist() for h in scene.handles()] != [
        np.round(h["centre"], 6).tolist() for h in truth["handles"]
    ]:
        raise SystemExit(f"{session}: recorded from another version of scene {truth['scene']}; re-record it")
    return Trial(
        session.name,
        session,
        s.robot,
        fused,
        points,
        normals,
        s.intrinsics,
        mesh,
        detection,
        plan,
        table_,
        seconds,
        truth_cylinders(truth),
        seen_handles(session),
        scene,
    )


def truth_checker(trial: Trial, geometry: ArmGeometry) -> CollisionChecker:
    mesh = o3d.io.read_triangle_mesh(str(trial.session / "truth_mesh.ply"))
    return CollisionChecker(trial.robot, geometry, mesh_obstacles(mesh), padding=0.0)


# Whether any grasp exists: the true scene touched at no distance, every candidate pose tried.
ORACLE = OracleOptions(
    approaches=16,
    padding=0.0,
    free_margin=0.005,
    reach_margin=0.0,
    ik_retries=0,
    max_candidates=10_000,
    path=PathOptions(time_budget=1.0),
)


def oracle_reachable(trial: Trial, c: Cylinder, rng: np.random.Generator) -> bool:
    """Whether a grasp of the true handle exists with the true scene known (module docstring)."""
    return oracle_grasp(trial.scene, c.object, rng, q_start=trial.fused.joints[-1], options=ORACLE).found


@dataclass
class Tally:
    """What the problems measured: times [s] (median over the repeats per problem), ours' time
    split, the before code's outcome per problem, and notes."""

    ours: list[float] = field(default_factory=list)
    rrt: list[float] = field(default_factory=list)
    before: list[float] = field(default_factory=list)
    split: list[dict[str, float]] = field(default_factory=list)
    before_split: list[dict[str, float]] = field(default_factory=list)
    before_ok: list[tuple[bool, bool]] = field(default_factory=list)  # (reachable, success)
    identical: list[bool] = field(default_factory=list)  # ours' trajectory and checks equal the before code's
    notes: list[str] = field(default_factory=list)


def judged(t: Trial, truth: CollisionChecker, c: Cylinder, p: Any) -> tuple[bool, bool]:
    """(collision-free against the true mesh, true handle between the fingers) of a found plan."""
    if not p.found:
        return False, False
    free = not trajectory_contacts(truth, p.trajectory, 0.01)
    T = t.robot.T_world_frame(p.approach[-1], GRIPPERS[t.robot.name].tcp_frame)
    return free, between_fingers(T, c.centre, c.axis, c.radius, c.length, GRIPPERS[t.robot.name])


_BEFORE_GEOMETRY: dict[str, Any] = {}


def _before_geometry(before: Any, robot: Any) -> Any:
    """The arm's collision shapes as the code before builds them (its own ArmGeometry class)."""
    if robot.name not in _BEFORE_GEOMETRY:
        arm = importlib.import_module(before.__name__.rsplit(".", 1)[0] + ".robot.collision")
        _BEFORE_GEOMETRY[robot.name] = arm.ArmGeometry.from_robot(robot)
    return _BEFORE_GEOMETRY[robot.name]


def timed_plans(
    t: Trial, hid: str, g: ArmGeometry, before: Any, repeats: int
) -> dict[str, tuple[Any, float]]:
    """Plan handle ``hid`` as ours, with plain RRT and (``before`` given) by the code before:
    label → (plan, median seconds over ``repeats`` interleaved runs, each from rng seed 0)."""
    common = {
        "surface_points": t.points,
        "recorded_joints": t.fused.joints,
        "viewpoint": t.fused.T_world_camera[-1][:3, 3],
        "table": t.table,
        "geometry": g,
    }
    views = CameraViews.spread(t.fused.T_world_camera, t.intrinsics, t.mesh)
    runs: dict[str, tuple[Any, dict[str, Any]]] = {
        "ours": (plan_grasp, {"options": GraspOptions(handle=hid), "views": views}),
        "rrt": (
            plan_grasp,
            {
                "options": GraspOptions(
                    handle=hid, path=replace(PathOptions(), planner="rrt", simplify=False)
                ),
                "views": views,
            },
        ),
    }
    if before is not None:  # its own options and views (its code for which space is hidden)
        before_views = before.CameraViews.spread(t.fused.T_world_camera, t.intrinsics, t.mesh)
        before_kw = {
            "options": before.GraspOptions(handle=hid),
            "views": before_views,
            "geometry": _before_geometry(before, t.robot),
        }
        runs["before"] = (before.plan_grasp, before_kw)
    times: dict[str, list[float]] = {label: [] for label in runs}
    plans: dict[str, Any] = {}
    for _ in range(repeats if before is not None else 1):
        for label, (fn, kw) in runs.items():
            if label == "rrt" and times["rrt"]:
                continue  # the RRT baseline once: its ratio is not the point of the repeats
            t0 = time.perf_counter()
            plans[label] = fn(
                t.robot,
                t.fused.map,
                t.detection,
                t.fused.joints[-1],
                rng=np.random.default_rng(0),
                **{**common, **kw},
            )
            times[label].append(time.perf_counter() - t0)
    return {label: (plans[label], med(times[label])) for label in runs}


def plan_trial(
    matches: list[tuple[Trial, Cylinder, str]],
    geometry: dict[str, ArmGeometry],
    tally: Tally,
    before: Any = None,
    repeats: int = 1,
) -> list[list]:
    """Plan every matched handle of one session (ours, the RRT baseline, the code before); table rows."""
    rows = []
    for t, c, hid in matches:
        g = geometry.setdefault(t.robot.name, ArmGeometry.from_robot(t.robot))
        truth = truth_checker(t, g)
        results = timed_plans(t, hid, g, before, repeats)
        p, secs = results["ours"]
        tally.ours.append(secs)
        tally.rrt.append(results["rrt"][1])
        tally.split.append(dict(p.seconds))
        free, between = judged(t, truth, c, p)
        ok = p.found and free and between
        reach = oracle_reachable(t, c, np.random.default_rng(0))
        if not p.found and reach:
            tally.notes.append(f"{t.name} {c.object}: {p.status[:160]}")
        before_s = before_success = None
        if "before" in results:
            bp, before_s = results["before"]
            tally.before.append(before_s)
            tally.before_split.append(dict(bp.seconds))
            tally.identical.append(
                bool(
                    p.found == bp.found
                    and all(
                        np.array_equal(getattr(p, k), getattr(bp, k)) for k in ("path", "approach", "t_s")
                    )
                    and p.checks == bp.checks
                )
            )
            b_free, b_between = judged(t, truth, c, bp)
            before_success = bool(bp.found and b_free and b_between)
            tally.before_ok.append((reach, before_success))
        rows.append(
            [
                f"{t.name} {c.object}",
                hid,
                reach,
                p.found,
                free if p.found else None,
                between if p.found else None,
                ok,
                secs,
                results["rrt"][1],
                before_s,
                before_success,
            ]
        )
    return rows


def split_table(tally: Tally) -> None:
    """Median seconds per step of ours (``GraspPlan.seconds``) and its share of the median total;
    with ``--before`` the before code's medians (its last run per problem) and before / ours."""
    steps = list(dict.fromkeys(k for d in tally.split + tally.before_split for k in d))
    total = med([d.get("total", 0.0) for d in tally.split])
    rows = []
    for k in steps:
        m = med([d.get(k, 0.0) for d in tally.split])
        row = [k, m * 1000, f"{100 * m / total:.0f} %" if total > 0 else "-"]
        if tally.before_split:
            b = med([d.get(k, 0.0) for d in tally.before_split])
            row += [b * 1000, fmt(b / m, 2) if m > 0 else "-"]
        rows.append(row)
    before_columns = ["before ms", "before / ours"] if tally.before_split else []
    table(
        "time split of ours (GraspPlan.seconds), median per step over the problems",
        ["step", "ms", "of total", *before_columns],
        rows,
        note=(
            "score: candidate poses and IK reachability of every handle; obstacles: the map as cells "
            "(obstacles.cells coarsening, .hidden the views, .carve the recorded arm, .octree coal) and "
            "the transit checker; carve: the handle's neighbourhood; hand: the open hand vs the cells; "
            "ik / approach / path: per candidate; verify: the final re-check; plan: all after score"
        ),
    )


def summary(
    rows: list[list],
    tally: Tally,
    default_s: list[float],
    n_seen: int,
    n_matched: int,
    args: argparse.Namespace,
) -> int:
    """Print the tables (problems, time split, targets); the exit code (1 if a target fails)."""
    targets: list[tuple[str, str, str, bool]] = []
    n_reach = sum(bool(r[2]) for r in rows)
    n_ok_reach = sum(bool(r[6] and r[2]) for r in rows)
    n_ok = sum(bool(r[6]) for r in rows)
    rate = n_ok_reach / n_reach if n_reach else math.nan
    ours, rrt = tally.ours, tally.rrt
    note = (
        f"{n_matched} of {n_seen} seen true handles have a matching detection (the rows)\n"
        f"success on reachable handles: {n_ok_reach}/{n_reach} = {fmt(rate, 3)}; on all planned-for: "
        f"{n_ok}/{len(rows)}\nplanning time median ours {fmt(med(ours))} s (p90 {fmt(pct(ours, 90))}), "
        f"RRT baseline {fmt(med(rrt))} s, ratio {fmt(med(ours) / med(rrt) if rrt else math.nan)}; "
        f"whole stage per session (detect + score + plan the best) median {fmt(med(default_s))} s"
    )
    before_rate = math.nan
    if tally.before:
        b_reach = [ok for reach, ok in tally.before_ok if reach]
        before_rate = sum(b_reach) / len(b_reach) if b_reach else math.nan
        note += (
            f"\nbefore ({args.before}): median {fmt(med(tally.before))} s (p90 {fmt(pct(tally.before, 90))}), "
            f"before / ours {fmt(med(tally.before) / med(ours), 2)} (medians of {args.repeats} interleaved "
            f"runs per problem); success on reachable handles before {fmt(before_rate, 3)}, ours {fmt(rate, 3)}; "
            f"plans identical to before's (trajectory, times, checks): {sum(tally.identical)}/{len(tally.identical)}"
        )
    if tally.notes:
        note += "\nnot planned although reachable: " + "; ".join(tally.notes)
    table(
        "1. grasp planning per detected true handle (checked against truth_mesh.ply)",
        [
            "handle",
            "id",
            "reachable",
            "planned",
            "coll.-free",
            "between",
            "success",
            "ours s",
            "rrt s",
            "before s",
            "before ok",
        ],
        rows,
        note=note,
    )
    split_table(tally)
    targets += [
        (
            "grasp planning median",
            f"{fmt(med(ours))} s",
            f"≤ {TARGET_SECONDS} s",
            med(ours) <= TARGET_SECONDS,
        ),
        ("success on reachable handles", fmt(rate, 3), f"≥ {TARGET_SUCCESS}", rate >= TARGET_SUCCESS),
    ]
    if tally.before:
        ratio = med(tally.before) / med(ours)
        targets += [
            ("before / ours (same run)", fmt(ratio, 2), f"≥ {TARGET_RATIO:.2f}", ratio >= TARGET_RATIO),
            (
                "success not below before's",
                f"{fmt(rate, 3)} vs {fmt(before_rate, 3)}",
                "≥ before",
                not rate < before_rate,
            ),
        ]
    table(
        "targets",
        ["target", "measured", "wanted", "result"],
        [[a, b, c, "PASS" if d else "FAIL"] for a, b, c, d in targets],
    )
    return 0 if all(d for *_, d in targets) else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4, help="seeds per built-in scene (0..N-1)")
    ap.add_argument("--cache", type=Path, help="folder for the recorded sessions (default: a temp dir)")
    ap.add_argument("--min-pixels", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="one seed, pantry and bathroom")
    ap.add_argument("--before", type=Path, help="a checkout of the code before, timed against ours")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs per problem with --before")
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="occlugrasp-bench-grasp-"))
    scenes = ("pantry", "bathroom") if args.quick else BUILTIN_SCENES
    seeds = range(1) if args.quick else range(args.seeds)
    before = load_before(args.before.resolve()) if args.before else None
    print(f"sessions in {cache}", file=sys.stderr)
    sessions = reveal_sessions(cache, scenes, seeds)

    # Grasp planning per matched handle, the RRT baseline and the code before. One session at a
    # time: a fused map holds hundreds of MB.
    rows = []
    default_s = []
    n_seen = n_matched = 0
    geometry: dict[str, ArmGeometry] = {}
    tally = Tally()
    for path in sessions:
        t = load_trial(path)
        default_s.append(t.seconds)
        # Which seen true handle each detection is (the detection benchmark proper is bench_handles.py).
        seen = [c for c in t.truth if c.handle and t.seen.get(c.object, 0) >= args.min_pixels]
        n_seen += len(seen)
        matches = []
        for c in seen:
            hit = [h.id for h in t.detection.handles if c.matches(h.centre, h.axis, h.radius)]
            if hit:
                matches.append((t, c, hit[0]))
        n_matched += len(matches)
        print(
            f"  {path.name}: {len(t.detection.handles)} handles, {len(matches)} of {len(seen)} seen matched",
            file=sys.stderr,
        )
        rows += plan_trial(matches, geometry, tally, before, args.repeats)
        del t
    return summary(rows, tally, default_s, n_seen, n_matched, args)


if __name__ == "__main__":
    sys.exit(main())
