"""Benchmark of `occlugrasp report` on a sample session whose stages are cached (target ≤ 2 s).

Runs fuse, frontiers, plan (optimize and sample N = 200) and grasp once into a work folder (as
`make demo` does), then times the report stage remade from scratch (``force``) in this process, the
whole `occlugrasp report SESSION --force` command (interpreter start-up included), the cache hit, and
the report with the Foxglove viz MCAP. Prints a table of medians.

    .venv/bin/python bench/bench_report.py [--session sample_sessions/kitchen] [--repeats 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from tables import med, table

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, default=ROOT / "sample_sessions" / "kitchen")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workdir", type=Path, help="work folder to use (default: a temporary one)")
    args = ap.parse_args()
    from occlugrasp_cli.pipeline import PlanStageOptions, run_grasp, run_plan
    from occlugrasp_cli.report import make_report

    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-report-")) / args.session.name
    t0 = time.perf_counter()
    run_plan(args.session, PlanStageOptions(method="optimize"), workdir=work)
    run_plan(args.session, PlanStageOptions(method="sample", samples=200), workdir=work)
    run_grasp(args.session, workdir=work)
    stages_s = time.perf_counter() - t0

    def timed(fn) -> list[float]:
        out = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t)
        return out

    fresh = timed(lambda: make_report(args.session, workdir=work, force=True))
    hit = timed(lambda: make_report(args.session, workdir=work))
    cmd = [
        sys.executable,
        "-m",
        "occlugrasp_cli",
        "report",
        str(args.session),
        "--workdir",
        str(work),
        "--force",
    ]
    cli = timed(lambda: subprocess.run(cmd, check=True, capture_output=True))
    viz = timed(lambda: make_report(args.session, workdir=work, foxglove=True, force=True))
    page = work / "report" / "report.html"
    rows = [
        [
            "report, made afresh (library call)",
            med(fresh),
            min(fresh),
            max(fresh),
            "PASS" if med(fresh) <= TARGET_S else "FAIL",
        ],
        [
            "`occlugrasp report --force` (whole command)",
            med(cli),
            min(cli),
            max(cli),
            "PASS" if med(cli) <= TARGET_S else "FAIL",
        ],
        ["report, cache hit", med(hit), min(hit), max(hit), ""],
        ["report + viz MCAP (--foxglove)", med(viz), min(viz), max(viz), ""],
    ]
    table(
        f"report of {args.session.name} with its stages cached ({args.repeats} runs each; target ≤ {TARGET_S:g} s)",
        ["what", "median s", "min s", "max s", "result"],
        rows,
        note=f"stages made once in {stages_s:.1f} s into {work}; page {page.stat().st_size / 1024:.0f} KiB",
    )


if __name__ == "__main__":
    main()
