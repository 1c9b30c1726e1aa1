"""The report page of a run folder (``occlugrasp run --out DIR``): outcome, attempts, where the time
went, and every iteration with a thumbnail and its numbers."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..files import read_json
from .errors import ReportError
from .html import Markup, Page, Section, definition_list, figure, link, notice, number, table

__all__ = ["RUN_SCHEMA", "Iteration", "read_iterations", "read_run", "run_page"]

RUN_SCHEMA = "occlugrasp/run/1"
_ITERATION_FILES = ("regions.json", "plan.json", "handles.json", "grasp.json")


@dataclass(frozen=True)
class Iteration:
    """One ``iterations/NNN/`` folder: its number, folder, and the documents it holds (None if absent)."""

    index: int
    folder: Path
    regions: dict[str, Any] | None
    plan: dict[str, Any] | None
    handles: dict[str, Any] | None
    grasp: dict[str, Any] | None

    @property
    def start_joints(self) -> list[float] | None:
        """The joints the iteration started from [rad], where a document records them."""
        if self.plan is not None:
            return self.plan.get("start_joints")
        if self.grasp is not None:
            return self.grasp.get("q_start")
        return None


def read_run(folder: Path) -> dict[str, Any]:
    """``run.json`` of a run folder; :class:`ReportError` when it is not a run's."""
    path = folder / "run.json"
    doc = read_json(path, "run summary", ReportError)  # a FIFO, a huge or deeply nested file: one line
    if not isinstance(doc, dict) or doc.get("schema") != RUN_SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise ReportError(f"{path} is not a run summary (schema {got!r}, expected {RUN_SCHEMA!r})")
    bad = [k for k, kinds in _RUN_FIELDS.items() if not _is(doc.get(k), kinds)]
    times = doc.get("time_s")
    if isinstance(times, dict):
        bad += [f"time_s.{k}" for k in ("total", "robot", "computing") if not _is(times.get(k), (int, float))]
    outcome = doc.get("outcome")
    if isinstance(outcome, dict) and not isinstance(outcome.get("outcome"), str):
        bad.append("outcome.outcome")
    if bad:
        raise ReportError(f"{path} is damaged: missing or malformed {', '.join(bad)}")
    return doc


# The fields of run.json the page reads, and their JSON types (bool is not a number here).
_RUN_FIELDS: dict[str, tuple[type, ...]] = {
    **dict.fromkeys(("robot", "method"), (str,)),
    **dict.fromkeys(("outcome", "time_s"), (dict,)),
    **dict.fromkeys(
        (
            "horizon",
            "regions",
            "seed",
            "grasped",
            "missed",
            "collisions",
            "plans",
            "iterations",
            "frames",
            "fused_frames",
        ),
        (int,),
    ),
    "distance_m": (int, float),
}


def _is(value: Any, kinds: tuple[type, ...]) -> bool:
    return isinstance(value, kinds) and not isinstance(value, bool)


def read_iterations(folder: Path) -> list[Iteration]:
    """Every ``iterations/NNN/`` of a run folder, in order; unreadable documents count as absent."""
    root = folder / "iterations"
    if not root.is_dir():
        return []
    out = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and p.name.isdigit()):
        docs: dict[str, dict[str, Any] | None] = {}
        for name in _ITERATION_FILES:
            try:  # a FIFO or a deeply nested file is as unreadable as a missing one
                docs[name] = read_json(sub / name, "iteration document", ReportError)
            except ReportError:
                docs[name] = None
        out.append(
            Iteration(
                int(sub.name),
                sub,
                docs["regions.json"],
                docs["plan.json"],
                docs["handles.json"],
                docs["grasp.json"],
            )
        )
    return out


def _pct(part: float | None, whole: float) -> str:
    return f"{100 * part / whole:.1f} %" if part is not None and whole else "–"


def _time_section(doc: dict[str, Any]) -> Section:
    t = doc["time_s"]
    total = t["total"]
    rows = [
        ["total", number(total, 4, "s"), "100 %", "robot + computing"],
        [
            "robot",
            number(t["robot"], 4, "s"),
            _pct(t["robot"], total),
            "robot time elapsed (simulated in simulation)",
        ],
        [
            "computing",
            number(t["computing"], 4, "s"),
            _pct(t["computing"], total),
            "the loop's own computing",
        ],
        ["motion", number(t.get("motion"), 4, "s"), _pct(t.get("motion"), total), "robot time moving"],
    ]
    for part, what in (
        ("fusing", "computing: TSDF fusion"),
        ("frontiers", "computing: occluded regions"),
        ("planning", "computing: exploration planning"),
        ("detecting", "computing: handle detection"),
        ("grasp_planning", "computing: grasp planning"),
        ("checking", "computing: the map as obstacles for the safety checks"),
    ):
        rows.append([part, number(t.get(part), 3, "s"), _pct(t.get(part), total), what])
    rows.append(["wall", number(t.get("wall"), 4, "s"), "", "the run's wall time"])
    paper = [
        ["frontier detection", _pct(t.get("frontiers"), total)],
        ["planning", _pct(t.get("planning"), total)],
        ["exploration movement", _pct(t.get("exploring"), total)],
        ["grasping", _pct(t.get("grasping"), total)],
    ]
    per = t.get("per_object_s")
    return Section(
        "time",
        "Where the time went",
        [
            table(["part", "time", "share", "what"], rows),
            Markup("<h3>As the paper's Table I splits it</h3>"),
            table(["part", "share of the total"], paper),
            f"Time per grasped object: {number(per, 4, 's')}.",
        ],
    )


def _attempts_section(doc: dict[str, Any]) -> Section:
    rows = []
    for k, a in enumerate(doc.get("attempts", [])):
        h = a.get("handle") or {}
        centre = h.get("centre") or []
        rows.append(
            [
                k,
                h.get("id"),
                "(" + ", ".join(f"{v:.3f}" for v in centre) + ") m" if centre else "–",
                f"{h['radius'] * 100:.1f} cm" if "radius" in h else "–",
                a.get("object"),
                a.get("outcome"),
                a.get("why"),
                number(a.get("t_s"), 4, "s"),
            ]
        )
    body: list[Any] = []
    if rows:
        body.append(table(["#", "handle", "centre", "radius", "object", "outcome", "why", "at"], rows))
    else:
        body.append(notice("info", "No grasp attempt was made."))
    if doc.get("refused"):
        body.append(Markup("<h3>Refused by the safety checks (never sent)</h3>"))
        body.append(table(["#", "why"], [[i, r] for i, r in enumerate(doc["refused"])]))
    return Section("attempts", "Grasp attempts", body)


def _iteration_row(it: Iteration, thumb: bytes, base: Path) -> list[Any]:
    regions = (it.regions or {}).get("regions")
    explore = "–"
    if it.regions is not None:
        traces = ", ".join(f"{r['trace'] * 1e4:.1f}" for r in regions or [])
        explore = f"{len(regions or [])} region(s)" + (f", tr(Σ) {traces} cm²" if traces else "")
        if it.regions.get("reason"):
            explore += f"; {it.regions['reason']}"
    plan = "–"
    if it.plan is not None:
        p = it.plan
        tr = p.get("trace") or []
        plan = f"{p['status']}, cost {number(p['cost'], 3)}, {p['plan_time'] * 1000:.0f} ms"
        if tr:
            plan += f"; Σ tr {tr[0] * 1e4:.1f} → {tr[-1] * 1e4:.2f} cm²"
    handles = "–"
    if it.handles is not None:
        hs = it.handles.get("handles", [])
        handles = (
            f"{len(hs)}: " + ", ".join(f"{h['id']} r {h['radius'] * 100:.1f} cm" for h in hs)
            if hs
            else "none"
        )
    grasp = "–" if it.grasp is None else str(it.grasp.get("status"))
    links = Markup(
        " ".join(
            link(it.folder / n, n.split(".")[0], base=base)
            for n in _ITERATION_FILES
            if (it.folder / n).is_file()
        )
    )
    return [
        f"{it.index:03d}",
        figure(thumb, f"iteration {it.index}", thumb=True),
        explore,
        plan,
        handles,
        grasp,
        links,
    ]


def _outcome_section(folder: Path, doc: dict[str, Any]) -> Section:
    """The run's facts (outcome, grasps, method, travel, frames, time, map) and its figure."""
    o = doc["outcome"]
    objects = doc.get("objects")
    facts = [
        ("outcome", f"{o['outcome']}: {o['reason']}"),
        ("grasped", f"{doc['grasped']}" + (f" of {objects} objects" if objects is not None else "")),
        ("missed / collisions", f"{doc['missed']} / {doc['collisions']}"),
        (
            "method",
            doc["method"]
            + (f" (N = {doc['samples']})" if doc.get("samples") else "")
            + f", T = {doc['horizon']}, M = {doc['regions']}, seed {doc['seed']}",
        ),
        ("iterations / plans", f"{doc['iterations']} / {doc['plans']}"),
        ("camera travel", number(doc["distance_m"], 3, "m")),
        ("frames", f"{doc['frames']} recorded, {doc['fused_frames']} fused"),
        (
            "time",
            f"{doc['time_s']['total']:.1f} s ({doc['time_s']['robot']:.1f} s robot, "
            f"{doc['time_s']['computing']:.1f} s computing)",
        ),
    ]
    m = doc.get("map") or {}
    if m.get("bounds") is not None:
        b = m["bounds"]
        facts.append(
            ("map", f"{b[:3]} to {b[3:]} m, voxels {number(m.get('voxel_size', 0) * 1000, 3, 'mm')}")
        )
    body: list[Any] = [definition_list(facts)]
    if o["outcome"] in ("fault", "interrupted"):
        body.insert(0, notice("stale", f"The run ended with {o['outcome']}: {o['reason']}"))
    if (folder / "run.png").is_file():
        body.append(
            figure(folder / "run.png", "camera path over the final map with each attempt, and the time split")
        )
    else:
        body.append(
            notice(
                "missing",
                f"run.png is missing{': ' + doc['figure_error'] if doc.get('figure_error') else ''}.",
            )
        )
    return Section("outcome", "Outcome", body)


def _iterations_section(
    iterations: Sequence[Iteration], thumbnails: Mapping[int, bytes], base: Path
) -> Section:
    """One table row per iteration, with its thumbnail."""
    rows = [_iteration_row(it, thumbnails[it.index], base) for it in iterations]
    it_body: list[Any] = [
        "Each thumbnail is a top view: occluders' boxes (orange), frontiers (red), regions' 2σ ellipses (blue), "
        "the camera (black triangle) and its planned path (magenta), handles (dark orange), the planned grasp (green X)."
    ]
    if rows:
        it_body.append(
            table(
                ["#", "top view", "occluded regions", "plan", "handles", "grasp", "files"],
                rows,
                cls="iterations",
            )
        )
    else:
        it_body.append(notice("missing", "The run folder has no iterations/ folder."))
    return Section("iterations", f"Iterations ({len(rows)})", it_body)


def _artifacts_section(folder: Path, doc: dict[str, Any], base: Path) -> Section:
    """Links to the run's files: its summary, figure, recording and iterations (and the true scene)."""
    session = folder / (doc.get("session") or "session")
    art = [
        [link(folder / "run.json", "run.json", base=base), "the run's summary (occlugrasp/run/1)"],
        [link(folder / "run.png", "run.png", base=base), "the figure above"],
        [
            link(session, "session/", base=base),
            "the recording: replay it with occlugrasp fuse/frontiers/plan/grasp",
        ],
        [link(folder / "iterations", "iterations/", base=base), "each iteration's artifacts"],
    ]
    for name in ("truth.json", "truth_mesh.ply"):
        if (session / name).is_file():
            art.append([link(session / name, f"session/{name}", base=base), "simulation: the true scene"])
    return Section("artifacts", "Artifacts", [table(["file", "what"], art)])


def run_page(
    folder: Path,
    doc: dict[str, Any],
    iterations: Sequence[Iteration],
    base: Path,
    thumbnails: Mapping[int, bytes],
) -> Page:
    """The page of a run folder from its ``run.json``, iterations and their thumbnails (PNG, by index;
    :func:`~occlugrasp_cli.report.figures.iteration_thumbnail`); links relative to ``base``."""
    page = Page(f"occlugrasp report: run {folder.name}", f"run folder {folder} · robot {doc['robot']}")
    page.add(_outcome_section(folder, doc))
    page.add(_attempts_section(doc))
    page.add(_time_section(doc))
    page.add(_iterations_section(iterations, thumbnails, base))
    page.add(_artifacts_section(folder, doc, base))
    return page
