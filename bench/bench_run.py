"""Benchmark of the run loop (`occlugrasp run`) on the simulated arm.

Sections:
1. pantry, seeds 0–9, optimize: grasped, collisions (target ≥ 9/10, 0 collisions).
2. every built-in scene × seeds 0–2 × {optimize, sample N = 10}: every trial ends with a stated
   outcome; per scene and method: grasped, missed, collisions, plans per grasp, camera distance,
   time per object and the time split as the paper's Table I reports it; the ratio of optimize
   to sample N = 10 (the baseline, measured in the same run) on plans and distance.
3. attempts: the share of grasp attempts that grasped (target ≥ 90 %).
4. computing: fusing per frame against the camera period, and all computing as a share of the
   trials' robot time (target < 10 %, goal 5 %).
5. replay: `occlugrasp fuse` and `occlugrasp grasp` on a recorded run session.

Trials run in parallel processes (``--jobs``), one run folder each under ``--out``; results are
appended to ``--out/trials.jsonl`` as they finish, and trials already there are not rerun.

    .venv/bin/python bench/bench_run.py --out /tmp/bench-run [--jobs 2] [--budget 120]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from tables import med, table

SCENES = ("pantry", "bathroom", "kitchen", "shelf")


def one(job: tuple[str, int, str, int, float, int, str]) -> dict:
    """Run one trial in this process; its run.json summary (or the exception, which must not happen)."""
    scene, seed, method, samples, budget, max_plans, out = job
    from occlugrasp_cli.live import RunOptions, SimLink, run

    folder = Path(out) / f"{scene}-{method}{samples if method == 'sample' else ''}-{seed}"
    import shutil

    shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    try:
        link = SimLink.from_uri(f"sim:{scene}?seed={seed}")
        result = run(
            link,
            RunOptions(method=method, samples=samples, budget=budget, max_plans=max_plans, seed=seed),
            folder,
        )
        doc = result.doc
        doc["sim_rendered"] = link.rendered
        doc["plan_s"] = [
            json.loads(p.read_text())["plan_time"]
            for p in sorted((folder / "iterations").glob("*/plan.json"))
        ]
        error = None
    except Exception as err:  # the benchmark counts these: there must be none
        doc, error = {}, f"{type(err).__name__}: {err}"
    return {
        "scene": scene,
        "seed": seed,
        "method": method if method == "optimize" else f"sample:{samples}",
        "wall_s": time.perf_counter() - t0,
        "error": error,
        "folder": str(folder),
        "doc": doc,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--budget", type=float, default=120.0, help="robot seconds per trial")
    ap.add_argument("--max-plans", type=int, default=15)
    ap.add_argument("--pantry-seeds", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [("pantry", s, "optimize", 10) for s in range(args.pantry_seeds)]
    for scene in SCENES:
        for s in range(args.seeds):
            for method, n in (("optimize", 10), ("sample", 10)):
                if (scene, s, method, n) not in jobs:
                    jobs.append((scene, s, method, n))
    log = args.out / "trials.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[(r["scene"], r["seed"], r["method"])] = r
    todo = [j for j in jobs if (j[0], j[1], j[2] if j[2] == "optimize" else f"sample:{j[3]}") not in done]
    print(f"{len(jobs)} trials, {len(todo)} to run, {args.jobs} at a time", file=sys.stderr)
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(one, (*j, args.budget, args.max_plans, str(args.out))) for j in todo]
        for f in as_completed(futures):
            r = f.result()
            done[(r["scene"], r["seed"], r["method"])] = r
            with log.open("a") as fh:
                fh.write(json.dumps(r, default=str) + "\n")
            d = r["doc"]
            print(
                f"{r['scene']:8s} {r['method']:10s} seed {r['seed']}: "
                + (
                    r["error"]
                    or f"{d['outcome']['outcome']}, grasped {d['grasped']}, missed {d['missed']}, "
                    f"collisions {d['collisions']} ({r['wall_s']:.0f} s wall)"
                ),
                file=sys.stderr,
                flush=True,
            )
    report(list(done.values()), args)


def _pct(part: float, whole: float) -> str:
    return f"{100 * part / whole:.1f} %" if whole else "–"


def report(rows: list[dict], args: argparse.Namespace) -> None:
    ok = [r for r in rows if not r["error"]]
    errors = [r for r in rows if r["error"]]
    # 1. pantry optimize
    pantry = [
        r
        for r in ok
        if r["scene"] == "pantry" and r["method"] == "optimize" and r["seed"] < args.pantry_seeds
    ]
    g = sum(r["doc"]["grasped"] > 0 for r in pantry)
    col = sum(r["doc"]["collisions"] for r in pantry)
    table(
        f"1. pantry, optimize, seeds 0–{args.pantry_seeds - 1}",
        ["target", "measured", "result"],
        [
            [
                "trials with the thermos grasped",
                f"{g}/{len(pantry)}",
                "PASS" if g >= 0.9 * args.pantry_seeds else "FAIL",
            ],
            ["collisions", str(col), "PASS" if col == 0 else "FAIL"],
        ],
    )
    # 2. scenes × methods, as Table I (the one definition: occlugrasp_cli.report.table)
    from occlugrasp_cli.report.table import build_table, format_markdown, parse_trial

    lines = [
        parse_trial({**r, "doc": {**r["doc"], "method": r["method"]}}, f"trial {n}", n)
        for n, r in enumerate(rows, 1)
        if r["scene"] in SCENES and r["seed"] < args.seeds
    ]
    t1 = build_table(lines)
    print(
        f"2. every scene × seeds 0–{args.seeds - 1} × method (budget {args.budget:g} s robot time, "
        f"≤ {args.max_plans} plans)\n"
    )
    print(format_markdown(t1))
    for c in t1.columns:
        outcomes = sorted(
            {
                t.doc["outcome"]["outcome"]
                for t in t1.trials
                if t.key[:2] == (c.scene, c.method) and not t.error
            }
        )
        print(f"  {c.scene} {c.method}: outcomes {', '.join(outcomes)}")
    cols = {(c.scene, c.method): c.cells for c in t1.columns}
    for scene in SCENES:
        a, b = cols.get((scene, "optimize")), cols.get((scene, "sample:10"))
        if (
            a
            and b
            and b["plans_per_grasp"].value
            and b["distance_m"].value
            and a["plans_per_grasp"].value is not None
        ):
            print(
                f"  {scene}: optimize / sample:10 — plans per grasp attempt "
                f"{a['plans_per_grasp'].value / b['plans_per_grasp'].value:.2f}, camera distance per attempt "
                f"{a['distance_m'].value / b['distance_m'].value:.2f}"
            )
    print(
        f"  trials ending in an exception: {len(errors)}"
        + "".join(f"\n    {r['scene']} {r['method']} {r['seed']}: {r['error']}" for r in errors)
    )
    # 3. attempts
    attempts = [a for r in ok for a in r["doc"]["attempts"] if a["outcome"] != "refused"]
    good = sum(a["outcome"] == "grasped" for a in attempts)
    table(
        "3. grasp attempts",
        ["target", "measured", "result"],
        [
            [
                "attempts that grasped",
                f"{good}/{len(attempts)}",
                "PASS" if attempts and good >= 0.9 * len(attempts) else "FAIL",
            ]
        ],
    )
    for r in ok:
        for a in r["doc"]["attempts"]:
            if a["outcome"] != "grasped":
                print(f"  {r['scene']} {r['method']} {r['seed']}: {a['outcome']}: {a.get('why', '')[:150]}")
    # 4. computing
    docs = [r["doc"] for r in ok]
    frames = sum(d["fused_frames"] for d in docs)
    fusing = sum(d["time_s"]["fusing"] for d in docs)
    computing = sum(d["time_s"]["computing"] for d in docs)
    robot = sum(d["time_s"]["robot"] for d in docs)
    parts = {
        k: sum(d["time_s"][k] for d in docs)
        for k in ("fusing", "frontiers", "planning", "detecting", "grasp_planning")
    }
    table(
        "4. computing",
        ["target", "measured", "result"],
        [
            [
                "fusing per fused frame vs the camera period (100 ms at 10 Hz)",
                f"{1000 * fusing / max(frames, 1):.1f} ms",
                "PASS" if fusing / max(frames, 1) < 0.1 else "FAIL",
            ],
            [
                "all computing / robot time",
                f"{_pct(computing, robot)} ({computing:.0f} s / {robot:.0f} s)",
                "PASS" if robot and computing < 0.1 * robot else "FAIL",
            ],
        ],
    )
    print("  computing by part: " + ", ".join(f"{k} {_pct(v, robot)}" for k, v in parts.items()))
    print(
        f"  per-trial median wall time {med([r['wall_s'] for r in ok]):.0f} s (simulator rendering and checks included)"
    )
    # 5. replay
    session = next((Path(r["folder"]) / "session" for r in ok if r["scene"] == "pantry"), None)
    if session is not None:
        exe = Path(sys.executable).with_name("occlugrasp")
        rows5 = []
        for stage in ("fuse", "grasp"):
            p = subprocess.run(
                [str(exe), stage, str(session), "--workdir", str(args.out / "replay")],
                capture_output=True,
                text=True,
            )
            rows5.append(
                [
                    f"occlugrasp {stage} {session}",
                    p.returncode,
                    (p.stdout.strip().splitlines() or [""])[0][:90],
                ]
            )
        table("5. replay of a recorded run session", ["command", "exit", "first line"], rows5)


if __name__ == "__main__":
    main()
