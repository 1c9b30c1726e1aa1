"""The report page of a trial set (``sim trials --out DIR``): Table I beside the paper's, its plots,
and every trial."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .html import Markup, Page, Section, esc, figure, link, notice, number, table
from .paper import PAPER_ROWS, paper_value
from .table import Cell, TableI

__all__ = ["TABLE_FILES", "trials_page"]

TABLE_FILES = ("table.md", "table.csv", "table.json", "table.png")
_DIGITS = {"time_per_object": 0, "time_to_plan": 2, "plans_per_grasp": 1, "distance": 2}


def _format(key: str, value: float | tuple[float, float] | None, std: float | None = None) -> str:
    if isinstance(value, tuple):
        value, std = value
    if value is None:
        return "–"
    if key.endswith("_pct"):
        return f"{value:.1f}"
    digits = _DIGITS.get(key)
    if digits is None:
        return f"{value:.0f}"
    text = f"{value:.{digits}f}"
    return text + (f" ± {std:.{digits}f}" if std is not None else "")


def _cell(key: str, cell: Cell, scene: str, method: str) -> Markup:
    ours = _format(key, cell.value, cell.std)
    paper = paper_value(scene, method, key) if key in PAPER_ROWS else None
    extra = f'<span class="paper">paper {esc(_format(key, paper))}</span>' if paper is not None else ""
    return Markup(f"{esc(ours)}{extra}")


def trials_page(folder: Path, t: TableI, base: Path, plot: bytes) -> Page:
    """The page of a trial set from its Table I and its plot (PNG,
    :func:`~occlugrasp_cli.report.figures.trials_figure`); links relative to ``base``."""
    n, bad = len(t.trials), len(t.errors)
    scenes = list(dict.fromkeys(s for s, _ in t.columns))  # in the table's order
    methods = sorted({m for _, m in t.columns}, key=lambda m: [c[1] for c in t.columns].index(m))
    page = Page(
        f"occlugrasp report: trials {folder.name}",
        f"trial set {folder} · {n} trials, scenes {', '.join(scenes)}, methods {', '.join(methods)}",
    )
    headers = ["", *[f"{s} {m}" for s, m in t.columns]]
    rows: list[list[Any]] = [["Trials", *[f"{c.value:.0f}" for c in t.rows["trials"]]]]
    for key, (label, unit) in PAPER_ROWS.items():
        name = f"{label} ({unit})" if unit else label
        rows.append([name, *[_cell(key, c, s, m) for c, (s, m) in zip(t.rows[key], t.columns, strict=True)]])
    rows.append(["Collisions", *[f"{c.value:.0f}" for c in t.rows["collisions"]]])
    body: list[Any] = [
        "Ours in each cell, the paper's (Kahn et al., ICRA 2015, Table I, a PR2 in a real lab) below it where "
        "the paper has the column. Time per object, time to plan, plans per grasp attempt and distance per "
        "grasp attempt are means ± std over the trials; the time split is the share of all trials' time.",
        table(headers, rows, cls="table-i"),
    ]
    if bad:
        body.insert(
            0,
            notice("stale", f"{bad} of {n} trials ended in an error and are left out of the table (below)."),
        )
    page.add(Section("table", "Table I", body))
    page.add(Section("plots", "Plots", [figure(plot, "Table I as bars; dashed and black marks: the paper")]))
    trial_rows = []
    for tr in t.trials:
        d = tr.doc
        where: Any = "–"
        if tr.folder and Path(tr.folder).exists():
            where = link(Path(tr.folder), Path(tr.folder).name, base=base)
        if tr.error:
            trial_rows.append([tr.scene, tr.method, tr.seed, "error", tr.error, "", "", "", where])
            continue
        objects = d.get("objects")
        trial_rows.append(
            [
                tr.scene,
                tr.method,
                tr.seed,
                (d.get("outcome") or {}).get("outcome", "–"),
                f"{d['grasped']}" + (f"/{objects}" if objects is not None else ""),
                f"{d['missed']} / {d.get('collisions', 0)}",
                d["plans"],
                number(d["distance_m"], 3, "m") + ", " + number(d["time_s"]["total"], 4, "s"),
                where,
            ]
        )
    page.add(
        Section(
            "trials",
            f"Trials ({n})",
            [
                table(
                    [
                        "scene",
                        "method",
                        "seed",
                        "outcome",
                        "grasped",
                        "missed / collisions",
                        "plans",
                        "distance, time",
                        "run",
                    ],
                    trial_rows,
                )
            ],
        )
    )
    art = [[link(folder / "trials.jsonl", "trials.jsonl", base=base), "one run summary a line"]]
    art += [
        [link(folder / f, f, base=base), "Table I as sim trials wrote it"]
        for f in TABLE_FILES
        if (folder / f).is_file()
    ]
    page.add(Section("artifacts", "Artifacts", [table(["file", "what"], art)]))
    return page
