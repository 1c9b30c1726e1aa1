"""A run's accounting: time per part (:class:`Clock`), the progress line of an iteration, and
``run.json``'s summary."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..cache import write_json_atomic
from .options import RUN_SCHEMA

if TYPE_CHECKING:
    from .state import RunState

__all__ = ["Clock", "progress_line", "run_summary", "write_run"]


class Clock:
    """Computing time per part [s] (wall) and robot time per activity [s] (robot clock)."""

    def __init__(self) -> None:
        self.compute: dict[str, float] = dict.fromkeys(
            ("fusing", "frontiers", "planning", "detecting", "grasp_planning", "checking"), 0.0
        )
        self.robot: dict[str, float] = dict.fromkeys(("exploring", "grasping", "idle"), 0.0)

    def timed(self, part: str) -> _Timer:
        return _Timer(self.compute, part)


class _Timer:
    def __init__(self, into: dict[str, float], key: str) -> None:
        self.into, self.key = into, key

    def __enter__(self) -> _Timer:
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.into[self.key] += time.perf_counter() - self.t0


def progress_line(r: RunState, f: dict[str, Any], did: str, t_it: float) -> str:
    """One iteration's line: time, regions, plan, camera travel, handles, compute time, what was done."""
    parts = [f"it {r.iteration:3d}", f"t {r.now_s():6.1f} s"]
    if "regions" in f:
        parts.append(
            f"regions {f['regions']}" + (f" (remembered {f['remembered']})" if "remembered" in f else "")
        )
    if "cost" in f:
        parts.append(f"plan {f['cost']:.3g} in {f['plan_s']:.2f} s")
    if "travel" in f:
        parts.append(f"camera {f['travel']:.2f} m")
    parts.append(f"handles {f.get('handles', 0)}")
    parts.append(f"compute {time.perf_counter() - t_it:.1f} s")
    return "  ".join(parts) + f"  → {did}"


def run_summary(r: RunState, outcome: str, reason: str, wall_s: float) -> dict[str, Any]:
    """``run.json``: the outcome, the attempts, the time per part, the options."""
    c = r.clock.compute
    robot_s = r.now_s()
    computing = sum(c.values())
    total = robot_s + computing
    grasped = sum(a["outcome"] == "grasped" for a in r.attempts)
    missed = sum(a["outcome"] == "missed" for a in r.attempts)
    time_s = {
        "total": total,
        "motion": r.clock.robot["exploring"] + r.clock.robot["grasping"],
        "robot": robot_s,
        "computing": computing,
        "wall": wall_s,
        "frontiers": c["frontiers"],
        "planning": c["planning"],
        "exploring": r.clock.robot["exploring"],
        "grasping": r.clock.robot["grasping"] + c["grasp_planning"],
        "grasp_planning": c["grasp_planning"],
        "fusing": c["fusing"],
        "detecting": c["detecting"],
        "checking": c["checking"],
        "per_object_s": total / grasped if grasped else None,
    }
    return {
        "schema": RUN_SCHEMA,
        "robot": r.info.uri,
        "method": r.options.method,
        "samples": r.options.samples if r.options.method == "sample" else None,
        "horizon": r.options.horizon,
        "regions": r.options.regions,
        "seed": r.options.seed,
        "outcome": {"outcome": outcome, "reason": reason},
        "objects": r.info.objects,
        "grasped": grasped,
        "missed": missed,
        "collisions": r.collisions,
        "joint_names": list(r.robot.joint_names),
        "attempts": r.attempts,
        "plans": r.plans,
        "iterations": r.iteration + (1 if outcome != "interrupted" else 0),
        "distance_m": r.distance,
        "time_s": time_s,
        "frames": r.recorder.frames,
        "fused_frames": r.fused,
        "refused": r.refused,
        "map": r.map_why,
        "options": {k: v for k, v in asdict(r.options).items() if k not in ("safety", "handles", "grasp")},
        "session": "session" if r.recorder.recording else None,
    }


def write_run(
    r: RunState, out: Path, outcome: str, reason: str, wall_s: float, *, figure: bool = True
) -> dict[str, Any]:
    """Write ``run.json`` (:func:`run_summary`) and, with ``figure``, ``run.png`` of a finished run
    into ``out``; the summary."""
    doc = run_summary(r, outcome, reason, wall_s)
    if figure:
        _figure(r, doc, out)
    write_json_atomic(out / "run.json", doc)
    return doc


def _figure(r: RunState, doc: dict[str, Any], out: Path) -> None:
    from ..report.figures import run_figure

    try:
        surface = r.map.surface_points() if r.map is not None else np.zeros((0, 3))
        cams = np.asarray(r.T_cams)[:, :3, 3] if r.T_cams else np.zeros((0, 3))
        run_figure(doc, surface, cams, out / "run.png")
    except Exception as err:  # a figure must never lose a run's record
        doc["figure_error"] = str(err)
