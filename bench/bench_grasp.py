"""Benchmark of the grasp stage (``occlugrasp_cli.grasping``) on simulated sessions that see the handles.

Run: ``.venv/bin/python bench/bench_grasp.py [--quick] [--seeds 4] [--cache DIR]``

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

A final table lists every target with PASS/FAIL; the exit code is 1 if any target fails.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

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

TARGET_SECONDS = 2.0
TARGET_SUCCESS = 0.95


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


def plan_trial(
    matches: list[tuple[Trial, Cylinder, str]],
    geometry: dict[str, ArmGeometry],
    notes: list[str],
    ours_s: list[float],
    base_s: list[float],
) -> list[list]:
    """Plan every matched handle of one session (ours and the RRT baseline); table rows."""
    rows = []
    for t, c, hid in matches:
        g = geometry.setdefault(t.robot.name, ArmGeometry.from_robot(t.robot))
        truth = truth_checker(t, g)
        views = CameraViews.spread(t.fused.T_world_camera, t.intrinsics, t.mesh)
        kw = {
            "surface_points": t.points,
            "recorded_joints": t.fused.joints,
            "viewpoint": t.fused.T_world_camera[-1][:3, 3],
            "table": t.table,
            "views": views,
            "geometry": g,
        }
        results = {}
        for label, opts in (
            ("ours", GraspOptions(handle=hid)),
            ("rrt", GraspOptions(handle=hid, path=replace(PathOptions(), planner="rrt", simplify=False))),
        ):
            t0 = time.perf_counter()
            p = plan_grasp(
                t.robot,
                t.fused.map,
                t.detection,
                t.fused.joints[-1],
                options=opts,
                rng=np.random.default_rng(0),
                **kw,
            )
            results[label] = (p, time.perf_counter() - t0)
        p, secs = results["ours"]
        ours_s.append(secs)
        base_s.append(results["rrt"][1])
        free = between = False
        if p.found:
            free = not trajectory_contacts(truth, p.trajectory, 0.01)
            T = t.robot.T_world_frame(p.approach[-1], GRIPPERS[t.robot.name].tcp_frame)
            between = between_fingers(T, c.centre, c.axis, c.radius, c.length, GRIPPERS[t.robot.name])
        ok = p.found and free and between
        reach = oracle_reachable(t, c, np.random.default_rng(0))
        if not p.found and reach:
            notes.append(f"{t.name} {c.object}: {p.status[:160]}")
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
            ]
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4, help="seeds per built-in scene (0..N-1)")
    ap.add_argument("--cache", type=Path, help="folder for the recorded sessions (default: a temp dir)")
    ap.add_argument("--min-pixels", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="one seed, pantry and bathroom")
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="occlugrasp-bench-grasp-"))
    scenes = ("pantry", "bathroom") if args.quick else BUILTIN_SCENES
    seeds = range(1) if args.quick else range(args.seeds)
    print(f"sessions in {cache}", file=sys.stderr)
    sessions = reveal_sessions(cache, scenes, seeds)
    targets: list[tuple[str, str, str, bool]] = []

    # Grasp planning per matched handle, and the RRT baseline. One session at a time: a fused
    # map holds hundreds of MB.
    rows = []
    ours_s, base_s, default_s = [], [], []
    n_reach = n_ok_reach = n_ok = n_seen = n_matched = 0
    geometry = {}
    notes = []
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
        rows += plan_trial(matches, geometry, notes, ours_s, base_s)
        del t
    for row in rows:
        reach, ok = row[2], row[6]
        n_reach += reach
        n_ok_reach += ok and reach
        n_ok += ok
    rate = n_ok_reach / n_reach if n_reach else math.nan
    table(
        "1. grasp planning per detected true handle (checked against truth_mesh.ply)",
        ["handle", "id", "reachable", "planned", "coll.-free", "between", "success", "ours s", "rrt s"],
        rows,
        note=(
            f"{n_matched} of {n_seen} seen true handles have a matching detection (the rows)\n"
            f"success on reachable handles: {n_ok_reach}/{n_reach} = {fmt(rate, 3)}; on all planned-for: "
            f"{n_ok}/{len(rows)}\nplanning time median ours {fmt(med(ours_s))} s (p90 {fmt(pct(ours_s, 90))}), "
            f"RRT baseline {fmt(med(base_s))} s, ratio {fmt(med(ours_s) / med(base_s) if base_s else math.nan)}; "
            f"whole stage per session (detect + score + plan the best) median {fmt(med(default_s))} s"
            + ("\nnot planned although reachable: " + "; ".join(notes) if notes else "")
        ),
    )
    targets += [
        (
            "grasp planning median",
            f"{fmt(med(ours_s))} s",
            f"≤ {TARGET_SECONDS} s",
            med(ours_s) <= TARGET_SECONDS,
        ),
        ("success on reachable handles", fmt(rate, 3), f"≥ {TARGET_SUCCESS}", rate >= TARGET_SUCCESS),
    ]
    table(
        "targets",
        ["target", "measured", "wanted", "result"],
        [[a, b, c, "PASS" if d else "FAIL"] for a, b, c, d in targets],
    )
    return 0 if all(d for *_, d in targets) else 1


if __name__ == "__main__":
    sys.exit(main())
