"""Table I of the paper (Kahn et al., ICRA 2015) from a trial set's ``trials.jsonl``: the one definition
of its rows, used by ``sim trials`` (``table.md``, ``.csv``, ``.json``, ``.png``) and by the ``report``
page of a trial set, so both always show the same numbers for the same trials.

One column per scene and exploration method, over its trials that ran to an end (a trial that raised
counts only in ``errors``):

- objects, grasped, missed, collisions: sums over the trials (objects: null if a trial doesn't know);
- time per object [s]: per trial ``time_s.total / grasped``, mean ± std over the trials that grasped;
- time to plan [s]: each exploration plan's planning time (``plan_s``), mean ± std over all plans
  (the paper: "the average time to plan an exploration trajectory");
- plans per grasp: per trial ``plans / attempts``, mean ± std over the trials with an attempt (the
  paper: "plans per grasp attempt");
- distance [m]: per trial ``distance_m / attempts``, mean ± std over the trials with an attempt (the
  paper: "distance per grasp attempt"; it prints no std, so neither does the table, but the CSV and
  JSON have it);
- time split [%]: Σ ``time_s.frontiers``, ``planning``, ``exploring``, ``grasping`` over Σ
  ``time_s.total``; ``other`` is the rest (fusing, handle detection, safety checks, idle robot time).

Standard deviations are sample ones (ddof = 1; none from a single value): ten trials are a sample.
Rows marked ``timing`` depend on computing time and differ between machines and runs.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__, checks
from ..cache import write_atomic, write_json_atomic
from .errors import ReportError
from .paper import PAPER_SCENES

__all__ = [
    "ROWS",
    "TABLE_FILES",
    "TABLE_SCHEMA",
    "Cell",
    "Column",
    "Row",
    "TableI",
    "Trial",
    "build_table",
    "finished",
    "format_cell",
    "format_markdown",
    "parse_trial",
    "read_trials",
    "table_csv",
    "trial_set_table",
    "write_tables",
]

TABLE_SCHEMA = "occlugrasp/table/1"
TABLE_FILES = ("table.md", "table.csv", "table.json", "table.png")
_REQUIRED = ("grasped", "missed", "plans", "distance_m", "time_s")
_TIME_PARTS = ("total", "frontiers", "planning", "exploring", "grasping")


@dataclass(frozen=True)
class Row:
    """A row of Table I: ``key`` (CSV/JSON name), ``label`` (as the paper, with the unit), ``fmt``
    (digits shown), ``std`` (± std shown, as the paper does), ``timing`` (depends on compute time),
    ``paper`` (a row of the paper's table, not one of ours)."""

    key: str
    label: str
    fmt: str
    std: bool = False
    timing: bool = False
    paper: bool = True


# In the order shown: the paper's rows (after how many trials), then ours.
ROWS = (
    Row("trials", "Trials", ".0f", paper=False),
    Row("objects", "Total number of objects", ".0f"),
    Row("grasped", "Objects grasped", ".0f"),
    Row("missed", "Objects missed", ".0f"),
    Row("time_per_object_s", "Avg. time per object (s)", ".0f", std=True, timing=True),
    Row("time_to_plan_s", "Avg. time to plan (s)", ".2f", std=True, timing=True),
    Row("plans_per_grasp", "Plans per grasp", ".1f", std=True),
    Row("distance_m", "Avg. distance travelled (m)", ".2f"),
    Row("frontiers_pct", "Frontier detection (%)", ".1f", timing=True),
    Row("planning_pct", "Planning (%)", ".1f", timing=True),
    Row("exploring_pct", "Exploration movement (%)", ".1f", timing=True),
    Row("grasping_pct", "Grasping (%)", ".1f", timing=True),
    Row("other_pct", "Other (%)", ".1f", timing=True, paper=False),
    Row("collisions", "Collisions", ".0f", paper=False),
    Row("errors", "Trials that raised", ".0f", paper=False),
)
# The paper's time split: row key → the ``time_s`` part.
_SPLIT = {
    "frontiers_pct": "frontiers",
    "planning_pct": "planning",
    "exploring_pct": "exploring",
    "grasping_pct": "grasping",
}


# -- trials.jsonl -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trial:
    """One line of ``trials.jsonl``: which trial (``line`` its number in the file), its run summary
    (``doc``, empty when it failed), its error, and its run folder (None when not kept)."""

    line: int
    scene: str
    method: str
    seed: int
    doc: Mapping[str, Any]
    error: str | None
    folder: str | None

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.scene, self.method, self.seed)

    @property
    def attempts(self) -> int:
        """Grasp attempts: the ``attempts`` list's length, else grasped + missed."""
        listed = self.doc.get("attempts")
        if isinstance(listed, list):
            return len(listed)
        return int(self.doc.get("grasped", 0)) + int(self.doc.get("missed", 0))

    @property
    def plan_s(self) -> list[float]:
        """Each exploration plan's planning time [s]; empty where the line doesn't say."""
        return [float(t) for t in self.doc.get("plan_s") or []]


def _method_name(line: Mapping[str, Any], doc: Mapping[str, Any]) -> str:
    method = str(line.get("method", doc.get("method", "")))
    if method == "sample":
        samples = line.get("samples", doc.get("samples"))
        return f"sample:{samples}" if samples is not None else "sample"
    return method


def _check_summary(doc: Mapping[str, Any], where: str) -> None:
    lacking = [k for k in _REQUIRED if k not in doc]
    if lacking:
        raise ReportError(
            f"{where} lacks the run summary field(s) {', '.join(lacking)} (as in run.json) and has no error"
        )
    bad = [k for k in ("grasped", "missed", "plans", "distance_m") if not checks.is_number(doc[k])]
    if bad:
        raise ReportError(f"{where}: {', '.join(bad)} must be numbers")
    if not isinstance(doc["time_s"], dict) or not all(
        checks.is_number(doc["time_s"].get(p)) for p in _TIME_PARTS
    ):
        raise ReportError(f"{where}: time_s needs the numbers {', '.join(_TIME_PARTS)} [s]")
    plan_s = doc.get("plan_s")
    if plan_s is not None and not (isinstance(plan_s, list) and all(checks.is_number(t) for t in plan_s)):
        raise ReportError(f"{where}: plan_s must be a list of planning times [s]")


def parse_trial(line: Any, where: str, number: int = 0) -> Trial:
    """A trial from one decoded ``trials.jsonl`` line; :class:`ReportError` names what is wrong.

    The run summary is on the line itself (``sim trials``) or under ``doc`` (``bench/bench_run.py``).
    """
    if not isinstance(line, dict):
        raise ReportError(f"{where} is not a JSON object; each line is one trial")
    missing = [k for k in ("scene", "method", "seed") if k not in line]
    if missing:
        raise ReportError(f"{where} has no {', '.join(missing)}; a trial names scene, method and seed")
    doc = line["doc"] if isinstance(line.get("doc"), dict) else line
    error = line.get("error") or None
    if not error:
        _check_summary(doc, where)
    try:
        seed = int(line["seed"])
    except (TypeError, ValueError) as e:
        raise ReportError(f"{where}: seed {line['seed']!r} is not an integer") from e
    return Trial(
        line=number,
        scene=str(line["scene"]),
        method=_method_name(line, doc),
        seed=seed,
        doc={} if error else doc,
        error=str(error) if error else None,
        folder=line.get("folder") or line.get("run"),  # bench_run's absolute; sim trials' relative
    )


def read_trials(path: Path) -> tuple[Trial, ...]:
    """Every trial line of a ``trials.jsonl``, in file order; :class:`ReportError` names the first
    malformed line. (``sim trials`` reads its own file leniently to resume: ``load_trials``.)"""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"can't read {path}: {e}") from e
    out = []
    for number, raw in enumerate(text.splitlines(), 1):
        if not raw.strip():
            continue
        where = f"{path} line {number}"
        try:
            line = json.loads(raw)
        except ValueError as e:  # a JSONDecodeError, or e.g. an integer of too many digits
            why = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
            raise ReportError(f"{where} is not JSON ({why})") from e
        out.append(parse_trial(line, where, number))
    if not out:
        raise ReportError(f"{path} holds no trial")
    return tuple(out)


def finished(trials: Iterable[Trial]) -> dict[tuple[str, str, int], Trial]:
    """Each trial once, by key: the last line, except that an error (a retry that raised) never
    replaces a line of the trial that ran to an end."""
    done: dict[tuple[str, str, int], Trial] = {}
    for t in trials:
        if t.error and t.key in done and not done[t.key].error:
            continue
        done[t.key] = t
    return done


# -- the table ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """A table entry: ``value`` (a sum, a mean or a share; None when there is none), ``std`` (means
    only), ``n`` how many values it came from."""

    value: float | int | None
    std: float | None = None
    n: int = 0


@dataclass(frozen=True)
class Column:
    """One scene × method: ``asked`` trials (None when unknown) and ``cells[row key]``."""

    scene: str
    method: str
    asked: int | None
    cells: Mapping[str, Cell]


@dataclass(frozen=True)
class TableI:
    """``columns`` in order; ``trials``: the trials counted (one per key, in file order);
    ``settings``: the trial set's ``settings.json`` (None when unknown)."""

    columns: tuple[Column, ...]
    trials: tuple[Trial, ...]
    settings: Mapping[str, Any] | None = None

    def row(self, key: str) -> tuple[Cell, ...]:
        return tuple(c.cells[key] for c in self.columns)

    @property
    def errors(self) -> tuple[Trial, ...]:
        return tuple(t for t in self.trials if t.error)

    @property
    def partial(self) -> bool:
        """Some trial asked for has not run to an end (missing, or it raised)."""
        # The trials cell counts the trials that ran to an end: its n.
        short = any(c.asked is not None and c.cells["trials"].n < c.asked for c in self.columns)
        return short or bool(self.errors)

    def to_dict(self) -> dict[str, Any]:
        """``table.json``'s document (docs/artifacts.md)."""
        return {
            "schema": TABLE_SCHEMA,
            "occlugrasp_version": __version__,
            "partial": self.partial,
            "rows": [
                {"key": r.key, "label": r.label, "timing": r.timing, "paper": r.paper, "std": r.std}
                for r in ROWS
            ],
            "columns": [
                {
                    "scene": c.scene,
                    "method": c.method,
                    "trials_asked": c.asked,
                    "cells": {k: {"value": v.value, "std": v.std, "n": v.n} for k, v in c.cells.items()},
                }
                for c in self.columns
            ],
            "settings": None if self.settings is None else dict(self.settings),
        }


def _mean_std(values: Sequence[float]) -> Cell:
    if not values:
        return Cell(None, None, 0)
    n = len(values)
    m = math.fsum(values) / n
    std = math.sqrt(math.fsum((v - m) ** 2 for v in values) / (n - 1)) if n > 1 else None
    return Cell(m, std, n)


def _cells(ok: Sequence[Trial], errors: int) -> dict[str, Cell]:
    """Every row's cell of one column from its trials that ran to an end (see the module)."""
    n = len(ok)
    objects = [t.doc.get("objects") for t in ok]
    cells = {
        "trials": Cell(n, None, n),
        "errors": Cell(errors, None, n + errors),
        "objects": Cell(None if None in objects else sum(int(o) for o in objects if o is not None), None, n),
    }
    for key in ("grasped", "missed", "collisions"):
        cells[key] = Cell(sum(int(t.doc.get(key) or 0) for t in ok), None, n)
    time = [t.doc["time_s"] for t in ok]
    cells["time_per_object_s"] = _mean_std(
        [float(t.doc["time_s"]["total"]) / t.doc["grasped"] for t in ok if t.doc["grasped"] > 0]
    )
    cells["time_to_plan_s"] = _mean_std([s for t in ok for s in t.plan_s])
    tried = [t for t in ok if t.attempts > 0]
    cells["plans_per_grasp"] = _mean_std([t.doc["plans"] / t.attempts for t in tried])
    cells["distance_m"] = _mean_std([float(t.doc["distance_m"]) / t.attempts for t in tried])
    total = math.fsum(float(s["total"]) for s in time)
    parts = {k: math.fsum(float(s[name]) for s in time) for k, name in _SPLIT.items()}
    parts["other_pct"] = total - math.fsum(parts.values())
    for key, seconds in parts.items():
        cells[key] = Cell(100 * seconds / total if total > 0 else None, None, n)
    return cells


def _scene_order(scene: str) -> tuple[int, str]:
    return (PAPER_SCENES.index(scene) if scene in PAPER_SCENES else len(PAPER_SCENES), scene)


def _method_order(method: str) -> tuple[int, float, str]:
    if method.startswith("sample:"):
        try:
            return (0, float(method.split(":", 1)[1]), method)
        except ValueError:
            return (0, math.inf, method)
    return (1 if method == "optimize" else 2, 0.0, method)


def build_table(
    trials: Iterable[Trial],
    columns: Sequence[tuple[str, str]] | None = None,
    asked: int | None = None,
    settings: Mapping[str, Any] | None = None,
) -> TableI:
    """Table I of trial lines: one column per (scene, method) of ``columns`` (default: those present,
    in the paper's order), each trial once (:func:`finished`); with ``asked``, seeds outside
    0..asked-1 are left out, and so are trials of other columns."""
    done = finished(trials)
    if columns is None:
        columns = sorted({k[:2] for k in done}, key=lambda c: (_scene_order(c[0]), _method_order(c[1])))
    wanted = set(columns)
    counted = sorted(
        (t for t in done.values() if t.key[:2] in wanted and (asked is None or 0 <= t.seed < asked)),
        key=lambda t: t.line,
    )
    out = []
    for scene, method in columns:
        mine = [t for t in counted if t.key[:2] == (scene, method)]
        ok = [t for t in mine if not t.error]
        out.append(Column(scene, method, asked, _cells(ok, len(mine) - len(ok))))
    return TableI(tuple(out), tuple(counted), settings)


def _read_settings(path: Path) -> Mapping[str, Any] | None:
    """A trial set's ``settings.json`` (``sim trials``), or None when there is none."""
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        ok = (
            isinstance(doc, dict)
            and isinstance(doc.get("scenes"), list)
            and all(isinstance(s, dict) and isinstance(s.get("label"), str) for s in doc["scenes"])
            and isinstance(doc.get("methods"), list)
            and all(isinstance(m, str) for m in doc["methods"])
            and isinstance(doc.get("trials"), int)
        )
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ReportError(f"can't read {path}: {e}") from e
    if not ok:
        raise ReportError(
            f"{path} is not a trial set's settings: it needs scenes[].label, methods and trials, as "
            "`sim trials` writes them"
        )
    return doc


def trial_set_table(folder: Path) -> TableI:
    """Table I of a trial set folder: its ``trials.jsonl``, in the columns (and seeds) of its
    ``settings.json`` when it has one, so it is the table ``sim trials`` wrote."""
    trials = read_trials(folder / "trials.jsonl")
    settings = _read_settings(folder / "settings.json")
    if settings is None:
        return build_table(trials)
    columns = [(str(s["label"]), str(m)) for s in settings["scenes"] for m in settings["methods"]]
    return build_table(trials, columns, int(settings["trials"]), settings)


# -- table.md, table.csv, table.json, table.png ------------------------------------------------------


def format_cell(row: Row, cell: Cell, asked: int | None = None) -> str:
    """A cell as ``table.md`` and the report page show it: ``–`` for none, ± std where the paper has it."""
    if cell.value is None:
        return "–"
    if row.key == "trials" and asked is not None and cell.value < asked:
        return f"{cell.value} of {asked}"
    text = format(cell.value, row.fmt)
    if row.std and cell.std is not None:
        text += f" ± {format(cell.std, row.fmt)}"
    return text


def format_markdown(t: TableI) -> str:
    """``table.md``: the rows of Table I (the paper's, then ours), one column per scene × method."""
    head = ["", *(f"{c.scene} {c.method}" for c in t.columns)]
    lines = [
        "# Table I — " + ", ".join(dict.fromkeys(c.scene for c in t.columns)),
        "",
        f"occlugrasp {__version__}; mean ± std (sample) where the paper gives them."
        + (" Partial: not every trial asked for ran to an end." if t.partial else ""),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in ROWS:
        cells = [format_cell(row, c.cells[row.key], c.asked) for c in t.columns]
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


def table_csv(t: TableI) -> str:
    """``table.csv``: one line per scene × method, one column per row (``_std``, ``_n`` beside means)."""
    means = {"time_per_object_s", "time_to_plan_s", "plans_per_grasp", "distance_m"}
    header = ["scene", "method"]
    for row in ROWS:
        header += [row.key, f"{row.key}_std", f"{row.key}_n"] if row.key in means else [row.key]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for c in t.columns:
        line: list[Any] = [c.scene, c.method]
        for row in ROWS:
            cell = c.cells[row.key]
            line.append(_num(cell.value))
            if row.key in means:
                line += [_num(cell.std), cell.n]
        w.writerow(line)
    return buf.getvalue()


def _num(v: float | int | None) -> str:
    if v is None:
        return ""
    return str(v) if isinstance(v, int) else repr(float(v))


def write_tables(out: Path, t: TableI, *, figure: bool = True) -> dict[str, Any]:
    """Write ``table.md``, ``table.csv``, ``table.json`` (and ``table.png`` with ``figure``: the report
    page's plots) into ``out``; ``table.json``'s document."""
    doc = t.to_dict()
    write_atomic(out / "table.md", format_markdown(t))
    write_atomic(out / "table.csv", table_csv(t))
    write_json_atomic(out / "table.json", doc)
    if figure:
        from .figures import trials_figure

        write_atomic(out / "table.png", trials_figure(t))
    return doc
