"""The report page of a trial set (``sim trials --out DIR``): Table I beside the paper's, its plots,
and every trial."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .html import Markup, Page, Section, esc, figure, link, notice, number, table
from .paper import paper_value
from .table import ROWS, TABLE_FILES, Cell, Row, TableI, Trial, format_cell

__all__ = ["trials_page"]


def _cell(row: Row, cell: Cell, scene: str, method: str, asked: int | None) -> Markup:
    ours = format_cell(row, cell, asked)
    paper = paper_value(scene, method, row.key) if row.paper else None
    if paper is None:
        return Markup(esc(ours))
    theirs = format_cell(row, Cell(*paper) if isinstance(paper, tuple) else Cell(paper))
    return Markup(f'{esc(ours)}<span class="paper">paper {esc(theirs)}</span>')


def _trial_row(tr: Trial, folder: Path, base: Path) -> list[Any]:
    """A trial's line in the list of trials; its run folder linked when it is there."""
    d = tr.doc
    where: Any = "–"
    run_dir = folder / tr.folder if tr.folder else None  # an absolute folder stays as it is
    if run_dir is not None and run_dir.exists():
        where = link(run_dir, run_dir.name, base=base)
    if tr.error:
        return [tr.scene, tr.method, tr.seed, "error", tr.error, "", "", "", where]
    objects = d.get("objects")
    outcome = d.get("outcome") or "–"  # run.json's {outcome, reason}; a sim trials line's string
    return [
        tr.scene,
        tr.method,
        tr.seed,
        outcome.get("outcome", "–") if isinstance(outcome, dict) else outcome,
        f"{d['grasped']}" + (f"/{objects}" if objects is not None else ""),
        f"{d['missed']} / {d.get('collisions', 0)}",
        d["plans"],
        number(d["distance_m"], 3, "m") + ", " + number(d["time_s"]["total"], 4, "s"),
        where,
    ]


def trials_page(folder: Path, t: TableI, base: Path, plot: bytes) -> Page:
    """The page of a trial set from its Table I (as ``table.md`` shows it) and its plot (PNG,
    :func:`~occlugrasp_cli.report.figures.trials_figure`); links relative to ``base``."""
    n, bad = len(t.trials), len(t.errors)
    scenes = list(dict.fromkeys(c.scene for c in t.columns))
    methods = list(dict.fromkeys(c.method for c in t.columns))
    page = Page(
        f"occlugrasp report: trials {folder.name}",
        f"trial set {folder} · {n} trials, scenes {', '.join(scenes)}, methods {', '.join(methods)}",
    )
    headers = ["", *[f"{c.scene} {c.method}" for c in t.columns]]
    rows = [
        [row.label, *[_cell(row, c.cells[row.key], c.scene, c.method, c.asked) for c in t.columns]]
        for row in ROWS
    ]
    body: list[Any] = [
        "Ours in each cell, the paper's (Kahn et al., ICRA 2015, Table I, a PR2 in a real lab) below it where "
        "the paper has the column; the same numbers as table.md (docs/results.md says how each row is "
        "computed). Means ± sample std over the trials; the time split is the share of all trials' time.",
        table(headers, rows, cls="table-i"),
    ]
    if bad:
        body.insert(
            0,
            notice("stale", f"{bad} of {n} trials ended in an error and are left out of the table (below)."),
        )
    page.add(Section("table", "Table I", body))
    page.add(Section("plots", "Plots", [figure(plot, "Table I as bars; dashed and black marks: the paper")]))
    headers = ["scene", "method", "seed", "outcome", "grasped", "missed / collisions", "plans"]
    headers += ["distance, time", "run"]
    rows = [_trial_row(tr, folder, base) for tr in t.trials]
    page.add(Section("trials", f"Trials ({n})", [table(headers, rows)]))
    art = [[link(folder / "trials.jsonl", "trials.jsonl", base=base), "one run summary a line"]]
    if (folder / "settings.json").is_file():
        art.append(
            [link(folder / "settings.json", "settings.json", base=base), "the table's columns and seeds"]
        )
    art += [
        [link(folder / f, f, base=base), "Table I as sim trials wrote it"]
        for f in TABLE_FILES
        if (folder / f).is_file()
    ]
    page.add(Section("artifacts", "Artifacts", [table(["file", "what"], art)]))
    return page
