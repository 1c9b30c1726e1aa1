"""Table I of the paper from a trial set's ``trials.jsonl``: ``table.md``, ``.csv``, ``.json``, ``.png``.

One column per scene and exploration method, the paper's rows (Kahn et al. 2015, Table I), each
computed from the trials that ran to an end (a trial that raised counts in no row but ``errors``):

- objects, grasped, missed, collisions: sums over the trials;
- time per object [s]: per trial ``time_s.total / grasped``, mean ± std over the trials that
  grasped at least one object;
- time to plan [s]: each exploration plan's planning time, mean ± std over all plans;
- plans per grasp: per trial ``plans / attempts``, mean ± std over the trials with an attempt
  (the paper: "plans per grasp attempt");
- distance [m]: per trial the camera's path ``distance_m / attempts``, mean (± std in the CSV and
  JSON) over the trials with an attempt;
- time split [%]: frontier detection, planning, exploration movement and grasping summed over the
  trials, over their summed total time (the rest — fusing, handle detection, safety checks, idle
  robot time — is ``other``).

Standard deviations are population ones (ddof = 0). Rows marked ``timing`` depend on computing
time and differ between machines and runs; the others are the same for the same seeds.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..cache import write_atomic, write_json_atomic

__all__ = ["ROWS", "TABLE_SCHEMA", "Row", "build_table", "format_markdown", "table_csv", "write_tables"]

TABLE_SCHEMA = "occlugrasp/table/1"


@dataclass(frozen=True)
class Row:
    """A row of Table I: ``key`` (CSV/JSON name), ``label`` (as the paper), ``fmt`` (digits in
    table.md), ``std`` (table.md shows ± std, as the paper does), ``timing`` (depends on compute time),
    ``paper`` (a row of the paper's table, not one of ours)."""

    key: str
    label: str
    fmt: str
    std: bool = False
    timing: bool = False
    paper: bool = True


ROWS = (
    Row("trials", "Trials", "d", paper=False),
    Row("objects", "Total number of objects", "d"),
    Row("grasped", "Objects grasped", "d"),
    Row("missed", "Objects missed", "d"),
    Row("time_per_object_s", "Avg. time per object (s)", ".0f", std=True, timing=True),
    Row("time_to_plan_s", "Avg. time to plan (s)", ".2f", std=True, timing=True),
    Row("plans_per_grasp", "Plans per grasp", ".1f", std=True),
    Row("distance_m", "Avg. distance travelled (m)", ".2f"),
    Row("frontiers_pct", "Frontier detection (%)", ".1f", timing=True),
    Row("planning_pct", "Planning (%)", ".1f", timing=True),
    Row("exploring_pct", "Exploration movement (%)", ".1f", timing=True),
    Row("grasping_pct", "Grasping (%)", ".1f", timing=True),
    Row("other_pct", "Other (%)", ".1f", timing=True, paper=False),
    Row("collisions", "Collisions", "d", paper=False),
    Row("errors", "Trials that raised", "d", paper=False),
)
_SPLIT = (("frontiers_pct", "frontiers"), ("planning_pct", "planning"), ("exploring_pct", "exploring"))


def _cell(value: float | int | None, std: float | None = None, n: int = 0) -> dict[str, Any]:
    return {"value": value, "std": std, "n": n}


def _mean_std(values: Sequence[float]) -> dict[str, Any]:
    if not values:
        return _cell(None, None, 0)
    m = math.fsum(values) / len(values)
    var = math.fsum((v - m) ** 2 for v in values) / len(values)
    return _cell(m, math.sqrt(var), len(values))


def _column(recs: list[dict[str, Any]], errors: int) -> dict[str, dict[str, Any]]:
    """The cells of one column from its finished trials (sorted by seed)."""
    n = len(recs)
    cells: dict[str, dict[str, Any]] = {
        "trials": _cell(n, None, n),
        "errors": _cell(errors, None, n + errors),
    }
    for key in ("objects", "grasped", "missed", "collisions"):
        cells[key] = _cell(sum(int(r.get(key) or 0) for r in recs), None, n)
    for key in ("grasped", "missed"):  # for the figure's error bars (not a row of the paper)
        cells[f"{key}_per_trial"] = _mean_std([float(r.get(key) or 0) for r in recs])
    cells["time_per_object_s"] = _mean_std(
        [float(r["time_s"]["total"]) / r["grasped"] for r in recs if r.get("grasped")]
    )
    cells["time_to_plan_s"] = _mean_std([float(t) for r in recs for t in r.get("plan_s") or []])
    with_attempts = [r for r in recs if r.get("attempts")]
    cells["plans_per_grasp"] = _mean_std([r["plans"] / len(r["attempts"]) for r in with_attempts])
    cells["distance_m"] = _mean_std([float(r["distance_m"]) / len(r["attempts"]) for r in with_attempts])
    total = math.fsum(float(r["time_s"]["total"]) for r in recs)
    parts = {
        k: math.fsum(float(r["time_s"][name]) for r in recs)
        for k, name in (*_SPLIT, ("grasping_pct", "grasping"))
    }
    for k, v in parts.items():
        cells[k] = _cell(100 * v / total if total > 0 else None, None, n)
    cells["other_pct"] = _cell(
        100 * (total - math.fsum(parts.values())) / total if total > 0 else None, None, n
    )
    return cells


def build_table(
    records: Sequence[dict[str, Any]],
    scenes: Sequence[str],
    methods: Sequence[str],
    trials: int,
    *,
    settings: dict[str, Any] | None = None,
    partial: bool = False,
) -> dict[str, Any]:
    """``table.json``'s document: one column per scene × method (in that order) from trial lines.

    A trial that ran to an end counts once (its last line); lines with an ``error`` count only in
    ``errors`` (unless the trial also ran to an end); seeds ≥ ``trials`` and other scenes or methods
    are left out.
    """
    from .trials import finished

    done = finished(
        [r for r in records if r["scene"] in scenes and r["method"] in methods and 0 <= r["seed"] < trials]
    )
    columns = []
    for scene in scenes:
        for method in methods:
            keys = sorted(k for k in done if k[0] == scene and k[1] == method)
            ok = [done[k] for k in keys if not done[k].get("error")]
            errors = sum(1 for k in keys if done[k].get("error"))
            columns.append(
                {"scene": scene, "method": method, "trials_asked": trials, "cells": _column(ok, errors)}
            )
    return {
        "schema": TABLE_SCHEMA,
        "occlugrasp_version": __version__,
        "partial": partial,
        "rows": [
            {"key": r.key, "label": r.label, "timing": r.timing, "paper": r.paper, "std": r.std} for r in ROWS
        ],
        "columns": columns,
        "settings": settings,
    }


def _fmt(row: Row, cell: dict[str, Any], asked: int) -> str:
    v = cell["value"]
    if v is None:
        return "–"
    if row.key == "trials" and v < asked:
        return f"{v} of {asked}"
    text = format(v, row.fmt)
    if row.std and cell["std"] is not None:
        text += f" ± {format(cell['std'], row.fmt)}"
    return text


def format_markdown(doc: dict[str, Any]) -> str:
    """``table.md``: the rows of Table I (ours first, then the extra ones), one column per scene × method."""
    cols = doc["columns"]
    head = ["", *(f"{c['scene']} {c['method']}" for c in cols)]
    lines = [
        "# Table I — " + ", ".join(dict.fromkeys(c["scene"] for c in cols)),
        "",
        f"occlugrasp {doc['occlugrasp_version']}; mean ± std (population) where the paper gives them."
        + (" Partial: the trial set did not finish." if doc.get("partial") else ""),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in sorted(ROWS, key=lambda r: not r.paper and r.key != "trials"):
        cells = [_fmt(row, c["cells"][row.key], c["trials_asked"]) for c in cols]
        lines.append(f"| {row.label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Time per object: a trial's total time (robot + computing) over its objects grasped, over the "
        "trials that grasped one. Time to plan: per exploration plan. Plans per grasp and distance: per "
        "grasp attempt of a trial, over the trials with an attempt. Time split: shares of the trials' "
        "summed total time (other: fusing, handle detection, safety checks, idle robot time).",
        "",
    ]
    return "\n".join(lines)


def table_csv(doc: dict[str, Any]) -> str:
    """``table.csv``: one line per scene × method, one column per row (``_std`` beside the averages)."""
    avg = {"time_per_object_s", "time_to_plan_s", "plans_per_grasp", "distance_m"}
    header = ["scene", "method"]
    for row in ROWS:
        header.append(row.key)
        if row.key in avg:
            header += [f"{row.key}_std", f"{row.key}_n"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for c in doc["columns"]:
        line: list[Any] = [c["scene"], c["method"]]
        for row in ROWS:
            cell = c["cells"][row.key]
            line.append("" if cell["value"] is None else _num(cell["value"]))
            if row.key in avg:
                line += ["" if cell["std"] is None else _num(cell["std"]), cell["n"]]
        w.writerow(line)
    return buf.getvalue()


def _num(v: float | int) -> str:
    return str(v) if isinstance(v, int) else repr(float(v))


def write_tables(
    out: Path, records: Sequence[dict[str, Any]], options: Any, *, partial: bool = False, figure: bool = True
) -> dict[str, Any]:
    """Write ``table.md``, ``table.csv``, ``table.json`` (and ``table.png`` with ``figure``) into ``out``
    from trial lines and the :class:`~.trials.TrialOptions`; ``table.json``'s document."""
    from .trials import settings_doc

    doc = build_table(
        records,
        [s.label for s in options.scenes],
        [m.label for m in options.methods],
        options.trials,
        settings=settings_doc(options),
        partial=partial,
    )
    write_atomic(out / "table.md", format_markdown(doc))
    write_atomic(out / "table.csv", table_csv(doc))
    write_json_atomic(out / "table.json", doc)
    if figure:
        data = _figure(doc)
        write_atomic(out / "table.png", data)
    return doc


def _figure(doc: dict[str, Any]) -> bytes:
    """Bars with error bars per scene × method: grasped and missed per trial, time per object, plans
    per grasp, distance; and the time split stacked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = doc["columns"]
    methods = list(dict.fromkeys(c["method"] for c in cols))
    colours = {m: plt.get_cmap("viridis")(i / max(len(methods) - 1, 1)) for i, m in enumerate(methods)}
    x = list(range(len(cols)))
    fig, axes = plt.subplots(2, 3, figsize=(max(12.0, 0.7 * len(cols) * 3), 7.5), constrained_layout=True)

    panels = [
        ("grasped", "objects grasped per trial"),
        ("missed", "grasps missed per trial"),
        ("time_per_object_s", "time per object [s]"),
        ("plans_per_grasp", "plans per grasp attempt"),
        ("distance_m", "camera distance per attempt [m]"),
    ]
    for ax, (key, title) in zip(axes.flat, panels, strict=False):
        cells = [c["cells"][f"{key}_per_trial" if key in ("grasped", "missed") else key] for c in cols]
        means = [cell["value"] or 0.0 for cell in cells]
        errs = [cell["std"] or 0.0 for cell in cells]
        ax.bar(x, means, yerr=errs, capsize=3, color=[colours[c["method"]] for c in cols])
        ax.set_title(title)
    ax = axes.flat[5]
    bottom = [0.0] * len(cols)
    for key, label, colour in (
        ("frontiers_pct", "frontiers", "tab:blue"),
        ("planning_pct", "planning", "tab:orange"),
        ("exploring_pct", "exploring", "tab:green"),
        ("grasping_pct", "grasping", "tab:red"),
        ("other_pct", "other", "tab:gray"),
    ):
        vals = [c["cells"][key]["value"] or 0.0 for c in cols]
        ax.bar(x, vals, bottom=bottom, color=colour, label=label)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    ax.set_title("time split [%]")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    labels = [f"{c['scene']}\n{c['method']}" for c in cols]
    for ax in axes.flat:
        ax.set_xticks(x, labels, rotation=60, fontsize=7)
    fig.suptitle("Table I in simulation" + (" (partial)" if doc.get("partial") else ""))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
