"""The ``report`` stage: one self-contained ``report.html`` (and with ``foxglove`` a ``<name>.viz.mcap``)
for a session, a run folder or a trial set, cached like every other stage.

Where it goes: a session's work folder (``<workdir>/report/``), or ``DIR/report/`` of a run folder or a
trial set. Its inputs are what the page shows: the session and every stage folder of its work folder
(so a stage rerun, or an artifact edited, makes the report stale), or ``run.json``, ``run.png``,
``iterations/`` and ``session/`` of a run, or ``trials.jsonl`` and the table files of a trial set. A
report made with the viz file also answers a request without it. ``out`` writes a copy of the page
elsewhere, its links made relative to where it is.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..cache import UP_TO_DATE, WorkFolder, default_workdir, write_atomic
from ..errors import OcclugraspError
from .errors import ReportError

__all__ = ["KINDS", "REPORT_SCHEMA", "ReportResult", "make_report", "report_kind"]

REPORT_SCHEMA = "occlugrasp/report/1"
KINDS = ("session", "run", "trials")
_WHAT = (
    "give a session (a rosbag2 folder or a .mcap file), a run folder (with run.json, from `occlugrasp run`) "
    "or a trial set (with trials.jsonl, from `occlugrasp sim trials`)"
)


@dataclass(frozen=True)
class ReportResult:
    """What was made: the ``kind`` of path, the stage's ``html`` (and ``viz``, or None), the copy at
    ``out`` (or None), whether the stage came from the cache, and the seconds this call took."""

    kind: str
    html: Path
    viz: Path | None
    out: Path | None
    cached: bool
    seconds: float


def report_kind(path: Path) -> str:
    """``session``, ``run`` or ``trials``: what ``path`` is; :class:`ReportError` when it is none."""
    if not path.exists():
        raise ReportError(f"{path} does not exist; {_WHAT}")
    if path.is_dir():
        if (path / "trials.jsonl").is_file():
            return "trials"
        if (path / "run.json").is_file():
            return "run"
        if (path / "metadata.yaml").is_file() or any(path.glob("*.mcap")):
            return "session"
    elif path.suffix.lower() == ".mcap":
        return "session"
    raise ReportError(f"{path} is neither a session, a run folder nor a trial set; {_WHAT}")


def _name(path: Path) -> str:
    path = Path(os.path.abspath(path))
    return path.stem if path.suffix.lower() == ".mcap" and not path.is_dir() else path.name


def _session_info(path: Path, work: WorkFolder) -> tuple[dict[str, Any] | None, str | None]:
    """``info`` of the session read as ``fuse`` read it (its recorded session options), or why not."""
    from ..session import SessionOptions, open_session

    fused = work.manifest("fuse") or {}
    recorded = (fused.get("params") or {}).get("session")
    try:
        options = SessionOptions(**recorded) if isinstance(recorded, dict) else SessionOptions()
    except (TypeError, OcclugraspError):
        options = SessionOptions()
    try:
        return open_session(path, options).describe(), None
    except OcclugraspError as e:
        return None, str(e)


def _plan_work(path: Path, kind: str, workdir: Path | None) -> tuple[WorkFolder, dict[str, Path]]:
    """The folder the report stage lives in, and its inputs."""
    if kind == "session":
        work = WorkFolder(workdir if workdir is not None else default_workdir(path))
        inputs: dict[str, Path] = {"session": path}
        from .session import session_stage_statuses

        for s in session_stage_statuses(work, path):
            folder = work.root / s.stage
            if s.manifest is not None and folder.is_dir():
                inputs[s.stage] = folder
        return work, inputs
    if workdir is not None:
        raise ReportError(f"workdir is for sessions; the report of a {kind} folder goes into {path}/report/")
    work = WorkFolder(path)
    names: tuple[str, ...] = (
        ("run.json", "run.png", "iterations", "session") if kind == "run" else ("trials.jsonl",)
    )
    if kind == "trials":
        from .table import TABLE_FILES

        names += ("settings.json", *TABLE_FILES)
    return work, {n: path / n for n in names if (path / n).exists()}


def _check_out(out: Path | None) -> Path | None:
    if out is None:
        return None
    out = Path(os.path.abspath(out))
    if out.is_dir():
        raise ReportError(f"out {out} is a folder; give a file name such as {out / 'report.html'}")
    # The page is written beside and renamed over it: a device or a FIFO would be replaced.
    if (out.exists() or out.is_symlink()) and not out.is_file():
        raise ReportError(f"out {out} is not a regular file (a device, FIFO or socket); give a file name")
    if not out.parent.is_dir():
        raise ReportError(f"out {out}: the folder {out.parent} does not exist")
    if not os.access(out.parent, os.W_OK):
        raise ReportError(f"out {out}: the folder {out.parent} is not writable")
    return out


class _Builder:
    """Builds the page of one path; the costly parts (thumbnails, plots, info) once for every copy."""

    def __init__(self, path: Path, kind: str, work: WorkFolder) -> None:
        self.path, self.kind, self.work = path, kind, work
        if kind == "session":
            from .session import session_stage_statuses

            self.statuses = session_stage_statuses(work, path)
            self.info, self.info_error = _session_info(path, work)
        elif kind == "run":
            from .figures import iteration_thumbnail
            from .run import read_iterations, read_run

            self.doc = read_run(path)
            self.iterations = read_iterations(path)
            b = (self.doc.get("map") or {}).get("bounds")
            bounds = (b[0], b[1], b[3], b[4]) if b else None
            self.thumbs = {
                it.index: iteration_thumbnail(it.regions, it.plan, it.handles, it.grasp, bounds)
                for it in self.iterations
            }
        else:
            from .figures import trials_figure
            from .table import trial_set_table

            self.table = trial_set_table(path)
            self.plot = trials_figure(self.table)

    def html(self, base: Path, note: str) -> str:
        if self.kind == "session":
            from .session import session_page

            page = session_page(self.path, self.work, self.statuses, self.info, self.info_error, base)
        elif self.kind == "run":
            from .run import run_page

            page = run_page(self.path, self.doc, self.iterations, base, self.thumbs)
        else:
            from .trials import trials_page

            page = trials_page(self.path, self.table, base, self.plot)
        from .. import __version__

        page.footer = f"occlugrasp {__version__} · {note}"
        return page.render()


def make_report(
    path: str | Path,
    *,
    out: str | Path | None = None,
    foxglove: bool = False,
    workdir: Path | None = None,
    force: bool = False,
) -> ReportResult:
    """Make (or reuse) the report of a session, run folder or trial set; see the module docstring.

    Raises :class:`ReportError` for a path that is none of the three, or a bad ``out``, before
    anything is written.
    """
    t0 = time.perf_counter()
    path = Path(os.path.abspath(path))
    kind = report_kind(path)
    out_path = _check_out(Path(out) if out is not None else None)
    if foxglove and kind == "trials":
        raise ReportError("foxglove is for a session or a run folder; a trial set has no 3-D results")
    work, inputs = _plan_work(path, kind, workdir)
    name = _name(path)
    viz_name = f"{name}.viz.mcap"

    def params(with_viz: bool) -> dict[str, Any]:
        return {"artifact_schema": REPORT_SCHEMA, "kind": kind, "foxglove": with_viz}

    builder: _Builder | None = None
    if not force and not foxglove and work.check("report", params(True), inputs).state == UP_TO_DATE:
        foxglove = True  # the cached report with its viz file is what was asked, and more
    made = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    with work.run("report", params(foxglove), inputs, force=force) as run:
        if not run.cached:
            builder = _Builder(path, kind, work)
            write_atomic(run.path("report.html"), builder.html(run.dir, f"made {made}"))
            if foxglove:
                from .viz import write_viz

                run.summary = {"viz": write_viz(path, kind, work, run.path(viz_name))}
            run.summary["kind"] = kind
    html_path = run.dir / "report.html"
    viz = run.dir / viz_name if foxglove and (run.dir / viz_name).is_file() else None
    if out_path is not None:
        if builder is None:
            builder = _Builder(path, kind, work)
        write_atomic(out_path, builder.html(out_path.parent, f"made {made}; cached report: {html_path}"))
        if viz is not None:
            beside = out_path.parent / viz_name
            tmp = beside.with_name(f".{viz_name}.tmp")
            shutil.copyfile(viz, tmp)
            os.replace(tmp, beside)
            viz = beside
    return ReportResult(kind, html_path, viz, out_path, run.cached, time.perf_counter() - t0)
