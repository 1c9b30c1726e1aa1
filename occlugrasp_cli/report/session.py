"""The report page of a session: what the recording holds, and each cached stage's figure and numbers.

The page only reads: the session (``info``), and the stage folders of its work folder as they are. A
stage that is missing or stale says so in its section, with the command that makes it.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..cache import MANIFEST, UP_TO_DATE, StageStatus, WorkFolder
from .html import Markup, Page, Section, bytes_text, definition_list, figure, link, notice, number, table

__all__ = ["session_page", "session_stage_statuses"]


def session_stage_statuses(work: WorkFolder, session: Path) -> list[StageStatus]:
    """Every stage's status for ``session`` except the report's own (it is what is being made)."""
    return [s for s in work.status(session) if s.stage != "report"]


def _command(stage: str, session: Path) -> str:
    name, _, variant = stage.partition("/")
    extra = f" --method {variant}" if name == "plan" and variant else ""
    return f"occlugrasp {name} {shlex.quote(str(session))}{extra}"


def _state_notice(status: StageStatus, session: Path) -> Markup | None:
    """The statement a missing or stale stage gets; None when up to date."""
    if status.state == UP_TO_DATE:
        return None
    cmd = _command(status.stage, session)
    if status.manifest is None:
        return notice(
            "missing", f"The {status.stage} stage is missing ({status.reason}). Make it with: {cmd}"
        )
    return notice(
        "stale",
        f"The {status.stage} stage is stale: {status.reason}. What follows is from its old artifacts; "
        f"remake them with: {cmd}",
    )


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def _artifact_links(folder: Path, manifest: dict[str, Any] | None, base: Path) -> Markup:
    names = sorted(manifest["outputs"]) if manifest and isinstance(manifest.get("outputs"), dict) else []
    if not names:
        names = sorted(p.name for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []
    rows = []
    for name in names:
        path = folder / name
        size = path.stat().st_size if path.is_file() else None
        rows.append([link(path, name, base=base), bytes_text(size) if size is not None else "missing"])
    if (folder / MANIFEST).is_file():
        rows.append([link(folder / MANIFEST, MANIFEST, base=base), "the stage's manifest"])
    return table(["artifact", "size"], rows) if rows else Markup("")


def _vec(v: Sequence[float], digits: int = 3, unit: str = "m") -> str:
    return "(" + ", ".join(f"{x:.{digits}f}" for x in v) + f") {unit}"


def _seconds(d: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in d.items() if isinstance(v, (int, float)))


# ----------------------------------------------------------------------------------------- stages


def _fuse(folder: Path) -> list[Any]:
    s = _read_json(folder / "summary.json")
    f, v = s["frames"], s["voxels"]
    skipped = "; ".join(f"{n} {why}" for why, n in f.get("skipped", {}).items()) or "none"
    facts = [
        ("frames fused", f"{f['used']} of {f['total']} ({f['posed']} posed; skipped: {skipped})"),
        ("voxel size", f"{s['voxel_size']['value'] * 1000:.2f} mm ({s['voxel_size']['why']})"),
        (
            "map",
            f"{' × '.join(str(n) for n in s['shape'])} voxels, truncation {s['truncation'] * 1000:.1f} mm",
        ),
        ("bounds", f"{_vec(s['bounds']['value'][:3])} to {_vec(s['bounds']['value'][3:])}"),
        ("voxels", f"{v['free']:,} free, {v['surface']:,} surface, {v['unknown']:,} unknown"),
        ("surface points", f"{s.get('surface_points', 0):,}"),
        (
            "fusion rate",
            f"{s['fps']:.1f} frames/s, {s.get('integrate_ms_per_frame', 0):.1f} ms/frame integrating",
        ),
        ("memory", f"{s['memory_bytes'] / 2**20:.1f} MiB (peak {s['peak_memory_bytes'] / 2**20:.1f} MiB)"),
        ("pose source", f"{s['pose_source']}, world frame {s['world_frame']}"),
        ("time per step", _seconds(s["seconds"])),
    ]
    out: list[Any] = [definition_list(facts)]
    if (folder / "fuse.png").is_file():
        out.insert(0, figure(folder / "fuse.png", "surface from above with the camera path; voxel classes"))
    return out


def _frontiers(folder: Path) -> list[Any]:
    d = _read_json(folder / "regions.json")
    t = d.get("table")
    facts = [
        ("camera", f"{_vec(d['camera_position'])}, fused frame {d.get('camera_frame_index')}"),
        (
            "table plane",
            "none found"
            if t is None
            else f"normal {_vec(t['normal'], unit='')}, d = {t['d']:.3f} m, {t['inliers']} points",
        ),
        ("occluders", f"{len(d.get('frontiers', []))} frontier faces, {len(d.get('boxes', []))} boxes"),
        ("regions kept", f"{len(d['regions'])}" + (f" ({d['reason']})" if d.get("reason") else "")),
        ("time per step", _seconds(d.get("seconds", {}))),
    ]
    out: list[Any] = []
    if (folder / "frontiers.png").is_file():
        out.append(
            figure(folder / "frontiers.png", "boxes, frontiers (red) and the regions' 2σ ellipses (blue)")
        )
    out.append(definition_list(facts))
    rows = [
        [i + 1, _vec(r["mean"]), f"{r['trace'] * 1e4:.1f} cm²", f"{r['voxels']:,}", r.get("cluster_points")]
        for i, r in enumerate(d["regions"])
    ]
    if rows:
        out.append(table(["region", "mean", "tr(Σ)", "voxels", "occluder points"], rows))
    if d.get("dropped"):
        out.append(
            table(
                ["dropped occluder", "why"],
                [[_vec(x["cluster_centroid"]), x["reason"]] for x in d["dropped"]],
            )
        )
    return out


def _plan(folder: Path, method: str) -> list[Any]:
    d = _read_json(folder / f"{method}.json")
    trace = d.get("trace") or []
    facts = [
        ("method", d["method"] + (f" (N = {d['samples']})" if d.get("samples") else "")),
        ("status", f"{d['status']}" + (f": {d['reason']}" if d.get("reason") else "")),
        (
            "cost",
            f"{number(d['cost'], 4)} (initialization {number(d.get('initial_cost'), 4)}), slope α = {d.get('slope')}",
        ),
        ("horizon", f"T = {d['horizon']} steps, M = {d.get('regions')} regions"),
        (
            "predicted uncertainty",
            f"Σ tr(Σᵐ) {trace[0] * 1e4:.2f} → {trace[-1] * 1e4:.2f} cm²" if trace else "–",
        ),
        (
            "plan time",
            f"{d['plan_time'] * 1000:.0f} ms, {d['iterations']} iterations, {d.get('evaluations')} cost evaluations",
        ),
    ]
    out: list[Any] = []
    if (folder / f"{method}.png").is_file():
        out.append(
            figure(folder / f"{method}.png", "planned camera path, and predicted covariance trace per step")
        )
    out.append(definition_list(facts))
    return out


def _grasp(folder: Path) -> list[Any]:
    hd = _read_json(folder / "handles.json")
    gd = _read_json(folder / "grasp.json")
    out: list[Any] = []
    if (folder / "grasp.png").is_file():
        out.append(
            figure(folder / "grasp.png", "handles (with ids and scores), the planned grasp and the tool path")
        )
    if not hd["found"]:
        out.append(notice("info", f"No handle: {hd['reason']}"))
    rows = [
        [
            h["id"],
            f"{h['radius'] * 100:.1f} cm",
            f"{h['length'] * 100:.1f} cm",
            h["inliers"],
            number(h.get("score", {}).get("score")),
            "yes" if h.get("score", {}).get("reachable") else "no",
        ]
        for h in hd["handles"]
    ]
    if rows:
        out.append(table(["handle", "radius", "length", "shells", "score", "reachable"], rows))
    if gd["found"]:
        tr = gd["trajectory"]
        checks = gd.get("checks", {})
        facts = [
            (
                "grasp",
                f"{gd['handle']}: {len(tr['q'])} waypoints, {tr['duration_s']:.1f} s at {gd.get('speed_m_s', 0) * 100:.0f} cm/s",
            ),
            ("tool at the grasp", _vec([row[3] for row in gd["grasp"]["T_world_tcp"][:3]])),
            ("approach corridor free", f"{gd['grasp'].get('free_fraction', 0) * 100:.0f} %"),
            (
                "checks",
                ", ".join(f"{k}: {v}" for k, v in checks.items() if isinstance(v, (bool, int, float))),
            ),
        ]
        out.append(definition_list(facts))
    else:
        out.append(notice("info", f"No grasp: {gd['status']}"))
    took = hd.get("seconds", {}).get("total", 0.0) + gd.get("seconds", {}).get("total", 0.0)
    out.append(Markup(f"<p>Detection and planning took {took:.2f} s.</p>"))
    return out


_TITLES = {"fuse": "Map (fuse)", "frontiers": "Occluded regions (frontiers)", "grasp": "Handles and grasp"}


def _stage_section(status: StageStatus, work: WorkFolder, session: Path, base: Path) -> Section:
    name, _, variant = status.stage.partition("/")
    folder = work.root / status.stage
    title = _TITLES.get(name, f"Plan ({variant})" if name == "plan" else status.stage)
    body: list[Any] = []
    statement = _state_notice(status, session)
    if statement is not None:
        body.append(statement)
    if status.manifest is not None:
        try:
            if name == "fuse":
                body += _fuse(folder)
            elif name == "frontiers":
                body += _frontiers(folder)
            elif name == "plan":
                body += _plan(folder, variant)
            elif name == "grasp":
                body += _grasp(folder)
        except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
            body.append(notice("stale", f"Its artifacts can't be read ({type(e).__name__}: {e})."))
        m = status.manifest
        body.append(
            Markup(
                f"<p>Made {m.get('started_at', '?')} in {number(m.get('seconds'), 3, 's')} by occlugrasp "
                f"{m.get('occlugrasp_version', '?')}.</p>"
            )
        )
        body.append(_artifact_links(folder, m, base))
    state = status.state.replace(" ", "-")
    return Section(status.stage.replace("/", "-"), title, body, state=state)


# ----------------------------------------------------------------------------------------- info


def _info_section(info: dict[str, Any] | None, error: str | None, session: Path, base: Path) -> Section:
    if info is None:
        return Section(
            "info", "Session", [notice("missing", f"The session can't be read: {error}")], "missing"
        )
    dep, ci, poses = info["depth"], info["camera_info"], info.get("poses") or {}
    duration = None
    if info.get("starting_time_ns") is not None and info.get("ending_time_ns") is not None:
        duration = (info["ending_time_ns"] - info["starting_time_ns"]) / 1e9
    robot = info.get("robot") or {}
    skipped = "; ".join(f"{n} {why}" for why, n in (poses.get("skipped") or {}).items()) or "none"
    facts = [
        ("recording", link(session, str(session), base=base)),
        (
            "storage",
            f"{info['storage']}, {bytes_text(info['bytes'])}, {info['message_count']:,} messages",
        ),
        ("duration", "–" if duration is None else f"{duration:.2f} s"),
        (
            "depth",
            f"{dep['topic']} ({dep['type']}, {dep['encoding']}), {dep['frames']} frames"
            + (f" at {dep['rate_hz']:.1f} Hz" if dep.get("rate_hz") else "")
            + f", {dep['width']}×{dep['height']} px"
            + (f", range {dep['range_m'][0]:.2f}–{dep['range_m'][1]:.2f} m" if dep.get("range_m") else ""),
        ),
        (
            "intrinsics",
            f"fx {ci['fx']:.1f}, fy {ci['fy']:.1f}, cx {ci['cx']:.1f}, cy {ci['cy']:.1f} px ({ci['distortion_model']})"
            if ci
            else "–",
        ),
        (
            "poses",
            f"{info['pose_source']}: {poses.get('posed')} of {poses.get('frames')} frames posed (skipped: {skipped})",
        ),
        ("world frame", info.get("world_frame")),
        (
            "robot",
            f"{robot.get('name')} ({robot.get('source')}), {len(robot.get('joints') or [])} joints"
            if robot
            else "–",
        ),
    ]
    mount = info.get("camera_mount")
    if mount:
        facts.append(("camera mount", f"{mount['parent']} → {mount['child']}: {_vec(mount['xyz'])}"))
    body: list[Any] = [definition_list(facts)]
    for w in info.get("warnings") or []:
        body.append(notice("stale", f"Warning: {w}"))
    topics = [[t["name"], t["type"], f"{t['count']:,}"] for t in info["topics"]]
    body.append(table(["topic", "type", "messages"], topics, caption="topics"))
    return Section("info", "Session", body, "ok")


def session_page(
    session: Path,
    work: WorkFolder,
    statuses: Sequence[StageStatus],
    info: dict[str, Any] | None,
    info_error: str | None,
    base: Path,
) -> Page:
    """The page of a session: ``info`` (or why it can't be read), the stages' states and timings, each
    stage's figure, numbers and artifacts. Links are relative to ``base``, the page's folder."""
    name = session.stem if session.suffix == ".mcap" else session.name
    page = Page(f"occlugrasp report: {name}", f"session {session} · work folder {work.root}")
    page.add(_info_section(info, info_error, session, base))
    rows = []
    for s in statuses:
        m = s.manifest or {}
        rows.append(
            [s.stage, s.state, s.reason or "", m.get("started_at", "–"), number(m.get("seconds"), 3, "s")]
        )
    total = sum(float((s.manifest or {}).get("seconds") or 0.0) for s in statuses)
    bad = [s.stage for s in statuses if s.state != UP_TO_DATE]
    summary = (
        notice("ok", "Every stage is up to date.")
        if not bad
        else notice(
            "stale" if all(s.manifest for s in statuses if s.stage in bad) else "missing",
            f"Not up to date: {', '.join(bad)} (see each section).",
        )
    )
    page.add(
        Section(
            "stages",
            "Stages: cache status and timings",
            [
                summary,
                table(["stage", "state", "why", "made", "took"], rows),
                f"Stage time in all: {total:.2f} s.",
            ],
        )
    )
    for s in statuses:
        page.add(_stage_section(s, work, session, base))
    return page
