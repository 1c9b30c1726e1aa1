"""Table I from a trial set: one column per (scene, method), the paper's rows, from ``trials.jsonl``.

A trial set's ``trials.jsonl`` holds one JSON object a line: ``scene``, ``method`` (``optimize`` or
``sample:N``), ``seed``, and the run's summary fields as in ``run.json`` (``grasped``, ``missed``,
``objects``, ``plans``, ``attempts``, ``distance_m``, ``time_s``, ...), either on the line itself or
under ``doc``; a trial that failed has an ``error`` instead. How each row is computed (per column,
over its trials without an error):

- objects, grasped, missed, collisions: sums;
- time per object [s]: mean ± std over trials that grasped of ``time_s.total / grasped``;
- time to plan [s]: mean ± std over trials that planned of ``time_s.planning / plans``;
- plans per grasp: mean ± std over trials with an attempt of ``plans / attempts``;
- distance [m]: mean ± std over trials with an attempt of ``distance_m / attempts`` (per grasp attempt,
  as the paper's text says);
- the time split [%]: ``Σ frontiers``, ``Σ planning``, ``Σ exploring``, ``Σ grasping`` over ``Σ total``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ReportError
from .paper import PAPER_ROWS, PAPER_SCENES

__all__ = ["Cell", "TableI", "Trial", "read_trials", "table_i"]

_REQUIRED = ("grasped", "missed", "plans", "distance_m", "time_s")
_TIME_PARTS = ("total", "frontiers", "planning", "exploring", "grasping")


@dataclass(frozen=True)
class Trial:
    """One line of ``trials.jsonl``: which trial, its run summary (``doc``, empty when it failed) and error."""

    line: int
    scene: str
    method: str
    seed: int
    doc: Mapping[str, Any]
    error: str | None
    folder: str | None

    @property
    def attempts(self) -> int:
        """Grasp attempts: the ``attempts`` list's length, else grasped + missed."""
        listed = self.doc.get("attempts")
        if isinstance(listed, list):
            return len(listed)
        return int(self.doc.get("grasped", 0)) + int(self.doc.get("missed", 0))


@dataclass(frozen=True)
class Cell:
    """A table entry: ``value`` (a sum, a mean or a share), ``std`` for a mean, ``n`` trials it covers."""

    value: float | None
    std: float | None = None
    n: int = 0


@dataclass(frozen=True)
class TableI:
    """``columns`` (scene, method) in the paper's order; ``rows[key][i]`` the cell of column i
    (row keys as :data:`~occlugrasp_cli.report.paper.PAPER_ROWS`, plus ``trials`` and ``collisions``)."""

    columns: tuple[tuple[str, str], ...]
    rows: Mapping[str, tuple[Cell, ...]]
    trials: tuple[Trial, ...]

    @property
    def errors(self) -> tuple[Trial, ...]:
        return tuple(t for t in self.trials if t.error)


def _method_name(line: Mapping[str, Any], doc: Mapping[str, Any]) -> str:
    method = str(line.get("method", doc.get("method", "")))
    if method == "sample":
        samples = line.get("samples", doc.get("samples"))
        return f"sample:{samples}" if samples is not None else "sample"
    return method


def read_trials(path: Path) -> tuple[Trial, ...]:
    """The trials of a ``trials.jsonl``; :class:`ReportError` names the first malformed line.

    A trial repeated (same scene, method and seed, as a resumed set may hold) counts once: the last line.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"can't read {path}: {e}") from e
    found: dict[tuple[str, str, int], Trial] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        if not raw.strip():
            continue
        where = f"{path} line {number}"
        try:
            line = json.loads(raw)
        except ValueError as e:
            raise ReportError(f"{where} is not JSON ({e.msg})") from e
        if not isinstance(line, dict):
            raise ReportError(f"{where} is not a JSON object; each line is one trial")
        doc = line["doc"] if isinstance(line.get("doc"), dict) else line
        missing = [k for k in ("scene", "method", "seed") if k not in line]
        if missing:
            raise ReportError(f"{where} has no {', '.join(missing)}; a trial names scene, method and seed")
        error = line.get("error") or None
        if not error:
            lacking = [k for k in _REQUIRED if k not in doc]
            if lacking:
                raise ReportError(
                    f"{where} lacks the run summary field(s) {', '.join(lacking)} (as in run.json) "
                    "and has no error"
                )
            if not isinstance(doc["time_s"], dict) or any(
                not isinstance(doc["time_s"].get(p), (int, float)) for p in _TIME_PARTS
            ):
                raise ReportError(f"{where}: time_s needs the numbers {', '.join(_TIME_PARTS)} [s]")
        try:
            seed = int(line["seed"])
        except (TypeError, ValueError) as e:
            raise ReportError(f"{where}: seed {line['seed']!r} is not an integer") from e
        trial = Trial(
            line=number,
            scene=str(line["scene"]),
            method=_method_name(line, doc),
            seed=seed,
            doc={} if error else doc,
            error=str(error) if error else None,
            folder=line.get("folder"),
        )
        found[(trial.scene, trial.method, trial.seed)] = trial
    if not found:
        raise ReportError(f"{path} holds no trial")
    return tuple(sorted(found.values(), key=lambda t: (t.line,)))


def _scene_key(scene: str) -> tuple[int, str]:
    return (PAPER_SCENES.index(scene) if scene in PAPER_SCENES else len(PAPER_SCENES), scene)


def _method_key(method: str) -> tuple[int, float, str]:
    if method.startswith("sample:"):
        try:
            return (0, float(method.split(":", 1)[1]), method)
        except ValueError:
            return (0, math.inf, method)
    return (1 if method == "optimize" else 2, 0.0, method)


def _mean(values: Sequence[float]) -> Cell:
    if not values:
        return Cell(None, None, 0)
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return Cell(mean, std, n)


def _column(trials: Sequence[Trial]) -> dict[str, Cell]:
    ok = [t for t in trials if not t.error]
    n = len(ok)
    objects = [t.doc.get("objects") for t in ok]
    total = sum(float(t.doc["time_s"]["total"]) for t in ok)

    def share(part: str) -> Cell:
        if not total:
            return Cell(None, None, n)
        return Cell(100.0 * sum(float(t.doc["time_s"][part]) for t in ok) / total, None, n)

    return {
        "trials": Cell(float(len(trials)), None, n),
        "objects": Cell(float(sum(objects)) if objects and None not in objects else None, None, n),
        "grasped": Cell(float(sum(int(t.doc["grasped"]) for t in ok)), None, n),
        "missed": Cell(float(sum(int(t.doc["missed"]) for t in ok)), None, n),
        "collisions": Cell(float(sum(int(t.doc.get("collisions", 0)) for t in ok)), None, n),
        "time_per_object": _mean(
            [t.doc["time_s"]["total"] / t.doc["grasped"] for t in ok if t.doc["grasped"] > 0]
        ),
        "time_to_plan": _mean(
            [t.doc["time_s"]["planning"] / t.doc["plans"] for t in ok if t.doc["plans"] > 0]
        ),
        "plans_per_grasp": _mean([t.doc["plans"] / t.attempts for t in ok if t.attempts > 0]),
        "distance": _mean([t.doc["distance_m"] / t.attempts for t in ok if t.attempts > 0]),
        "frontier_pct": share("frontiers"),
        "planning_pct": share("planning"),
        "exploration_pct": share("exploring"),
        "grasping_pct": share("grasping"),
    }


def table_i(trials: Sequence[Trial]) -> TableI:
    """Table I of the trials: one column per (scene, method) present, the paper's rows (see the module)."""
    groups: dict[tuple[str, str], list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.scene, t.method), []).append(t)
    columns = tuple(sorted(groups, key=lambda c: (_scene_key(c[0]), _method_key(c[1]))))
    per_column = [_column(groups[c]) for c in columns]
    keys = ["trials", *PAPER_ROWS, "collisions"]
    rows = {k: tuple(col[k] for col in per_column) for k in keys}
    return TableI(columns, rows, tuple(trials))
