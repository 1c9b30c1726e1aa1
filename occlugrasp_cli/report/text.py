"""Plain-text renderings of JSON-ready descriptions, for terminals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "format_frontiers",
    "format_fuse",
    "format_grasp",
    "format_info",
    "format_plan",
    "format_run",
    "format_scenes",
    "format_status",
    "format_trial_progress",
    "format_trials",
]


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"


def format_info(d: dict[str, Any]) -> str:
    """The ``occlugrasp info`` text from :meth:`Session.describe`'s dict."""
    lines = []
    files = ", ".join(f["path"] for f in d["files"])
    lines.append(f"Files:            {files}")
    lines.append(f"Bag size:         {_size(d['bytes'])}")
    lines.append(f"Storage id:       {d['storage']}")
    if d.get("starting_time_ns") is not None and d.get("ending_time_ns") is not None:
        dur = (d["ending_time_ns"] - d["starting_time_ns"]) / 1e9
        lines.append(f"Duration:         {dur:.3f} s")
        lines.append(f"Start:            {d['starting_time_ns'] / 1e9:.3f} s")
        lines.append(f"End:              {d['ending_time_ns'] / 1e9:.3f} s")
    lines.append(f"Messages:         {d['message_count']}")
    lines.append("Topic information:")
    w = max((len(t["name"]) for t in d["topics"]), default=0)
    tw = max((len(t["type"]) for t in d["topics"]), default=0)
    for t in d["topics"]:
        lines.append(f"  {t['name']:<{w}}  {t['type']:<{tw}}  {t['count']:>6}  {t['serialization_format']}")
    dep, ci = d["depth"], d["camera_info"]
    rate = f"{dep['rate_hz']:.1f} Hz" if dep["rate_hz"] else "-"
    rng = (
        "-" if dep["range_m"] is None else f"{dep['range_m'][0]:.2f}–{dep['range_m'][1]:.2f} m (1st–99th pct)"
    )
    lines.append("")
    lines.append("occlugrasp understood:")
    lines.append(
        f"  depth:          {dep['topic']} ({dep['type']}, {dep['encoding']}, frame {dep['frame_id']})"
    )
    lines.append(
        f"                  {dep['frames']} frames at {rate}, {dep['width']}×{dep['height']}, range {rng}"
    )
    if dep["other_depth_topics"]:
        lines.append(f"                  other depth topics: {', '.join(dep['other_depth_topics'])}")
    lines.append(
        f"  intrinsics:     {ci['topic']}: fx {ci['fx']:.2f}, fy {ci['fy']:.2f}, cx {ci['cx']:.2f}, cy {ci['cy']:.2f}"
        + (f", {ci['distortion_model']}" if ci["distortion_model"] else "")
    )
    if d["robot"]:
        r = d["robot"]
        lines.append(
            f"  robot:          {r['name']} (from {r['source']}), base {r['base_frame']}, {len(r['joints'])} joints"
        )
    if d["joints"]:
        j = d["joints"]
        jr = f"{j['rate_hz']:.1f} Hz" if j["rate_hz"] else "-"
        lines.append(f"  joints:         {j['topic']}: {j['samples']} samples at {jr}")
    if d["camera_mount"]:
        m = d["camera_mount"]
        xyz = ", ".join(f"{v:.4f}" for v in m["xyz"])
        q = ", ".join(f"{v:.4f}" for v in m["quat_xyzw"])
        lines.append(f"  camera mount:   {m['parent']} → {m['child']}: xyz ({xyz}) m, quat xyzw ({q})")
    src = {"joints": "forward kinematics of the joints × camera mount", "tf": "tf chain"}[d["pose_source"]]
    lines.append(f"  poses:          {src}, world frame {d['world_frame']}")
    p = d["poses"]
    lines.append(
        f"                  {p['posed']} of {p['frames']} frames posed (tolerance {p['tolerance_ms']:g} ms)"
    )
    for reason, n in p["skipped"].items():
        lines.append(f"                  skipped {n}: {reason}")
    for w_ in d["warnings"]:
        lines.append(f"  warning:        {w_}")
    return "\n".join(lines)


def _how(cached: bool, fresh: str) -> str:
    return "up to date (cached)" if cached else fresh


def format_fuse(where: Path, cached: bool, s: dict[str, Any]) -> str:
    """The ``occlugrasp fuse`` text from the stage's folder, cache state and ``summary.json``."""
    f, v = s["frames"], s["voxels"]
    fps = s["fps"]
    lines = [
        f"fuse: {where} {_how(cached, f'fused at {fps:.1f} frames/s')}",
        f"  frames: {f['used']} used of {f['total']}"
        + "".join(f"; {n} skipped: {r}" for r, n in f["skipped"].items()),
        f"  map: {s['shape'][0]}×{s['shape'][1]}×{s['shape'][2]} voxels of {s['voxel_size']['value'] * 1000:.1f} mm"
        f" ({s['voxel_size']['why']})",
        f"  voxels: {v['free']:,} free, {v['surface']:,} surface, {v['unknown']:,} unknown;"
        f" {s['surface_points']:,} surface points",
    ]
    lines += [f"  warning: {w}" for w in s.get("warnings", [])]
    return "\n".join(lines)


def _xyz(p: Any) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})"


def format_frontiers(where: Path, cached: bool, doc: dict[str, Any]) -> str:
    """The ``occlugrasp frontiers`` text from the stage's folder, cache state and ``regions.json``."""
    took = doc["seconds"].get("total", 0) * 1000
    lines = [
        f"frontiers: {where} {_how(cached, f'extracted in {took:.0f} ms')}",
        f"  camera at {_xyz(doc['camera_position'])} m (fused frame {doc['camera_frame_index']})",
    ]
    t = doc["table"]
    if t is None:
        lines.append("  table: none")
    else:
        lines.append(f"  table: normal ({', '.join(f'{v:.3f}' for v in t['normal'])}), {t['inliers']} points")
    reason = f": {doc['reason']}" if doc["reason"] else ""
    lines.append(f"  {len(doc['frontiers'])} occluders, {len(doc['regions'])} regions{reason}")
    lines += [
        f"  region {i + 1}: mean {_xyz(r['mean'])} m, trace {r['trace']:.4f} m², {r['voxels']} voxels"
        for i, r in enumerate(doc["regions"])
    ]
    lines += [f"  dropped: {d['reason']}" for d in doc["dropped"]]
    return "\n".join(lines)


def format_plan(method: str, where: Path, cached: bool, d: dict[str, Any]) -> str:
    """The ``occlugrasp plan`` text from the stage's folder, cache state and ``<method>.json``."""
    took = d["plan_time"] * 1000
    lines = [f"plan ({method}): {where} {_how(cached, f'planned in {took:.0f} ms')}"]
    if d["status"] == "nothing_to_explore":
        return "\n".join([*lines, f"  {d['reason']}"])
    lines.append(
        f"  {d['status']}: cost {d['cost']:.5g} (initial {d['initial_cost']:.5g}), {d['iterations']} iterations"
    )
    tr = d["trace"]
    if tr:
        lines.append(f"  predicted covariance trace: {tr[0]:.4g} → {tr[-1]:.4g} m² over {d['horizon']} steps")
    if d["reason"]:
        lines.append(f"  {d['reason']}")
    return "\n".join(lines)


def format_grasp(where: Path, cached: bool, d: dict[str, Any]) -> str:
    """The ``occlugrasp grasp`` text from the stage's folder, cache state and ``grasp.json`` (with
    ``handles.json`` as ``handles_doc``)."""
    hd = d["handles_doc"]
    took = hd["seconds"].get("total", 0.0) + d["seconds"].get("total", 0.0)
    lines = [f"grasp: {where} {_how(cached, f'done in {took:.2f} s (detection and planning)')}"]
    if not hd["found"]:
        return "\n".join([*lines, f"  no handle: {hd['reason']}"])
    lines.append(f"  {len(hd['handles'])} handle(s):")
    for h in hd["handles"]:
        s = h["score"]
        lines.append(
            f"    {h['id']}: r {h['radius'] * 100:.1f} cm, {h['length'] * 100:.0f} cm long, {h['inliers']} shells, "
            f"score {s['score']:.2f}{'' if s['reachable'] else ' (unreachable)'}"
        )
    if d["found"]:
        tr = d["trajectory"]
        lines.append(
            f"  grasp {d['handle']}: {len(tr['q'])} waypoints, {tr['duration_s']:.1f} s at "
            f"{d['speed_m_s'] * 100:.0f} cm/s; map collision-free: {d['checks']['map_collision_free']}"
        )
    else:
        lines.append(f"  {d['status']}")
    return "\n".join(lines)


def format_status(root: Path, rows: list[Any]) -> str:
    """The ``occlugrasp status`` text: the work folder and each stage's state (and why, if not up to date)."""
    width = max(len(r.stage) for r in rows)
    lines = [f"work folder: {root}"]
    for r in rows:
        line = f"  {r.stage:<{width}}  {r.state}"
        lines.append(line + (f" ({r.reason})" if r.reason and r.state != "up to date" else ""))
    return "\n".join(lines)


def format_scenes(rows: list[dict[str, Any]]) -> str:
    """The ``occlugrasp sim scenes`` text: one line a scene (the name in a column as wide as the
    longest), its robot, its graspables among the rest (occluders, then supports)."""
    width = max((len(r["name"]) for r in rows), default=0)
    lines = []
    for r in rows:
        hidden = ", ".join(r["objects"].get("graspable", []))
        occl = ", ".join(r["objects"].get("occluder", []) + r["objects"].get("support", []))
        lines.append(f"{r['name']:<{width}} {r['robot']}: graspable {hidden}; among {occl}")
    return "\n".join(lines)


def format_trials(result: Any, out: Path) -> str:
    """The ``occlugrasp sim trials`` text: the grasps of each method, then what was run and written."""
    cols = result.table["columns"]
    lines = []
    for method in dict.fromkeys(c["method"] for c in cols):
        mine = [c["cells"] for c in cols if c["method"] == method]
        g, n = sum(c["grasped"]["value"] for c in mine), sum(c["objects"]["value"] for c in mine)
        m = sum(c["missed"]["value"] for c in mine)
        lines.append(f"  {method:<11} grasped {g} of {n} objects, missed {m}")
    lines.append(
        f"{result.done} of {result.total} trials done ({result.ran} run now, {result.skipped} before) in "
        f"{result.seconds:.0f} s; Table I: {out / 'table.md'} (.csv .json .png), trials: {out / 'trials.jsonl'}"
    )
    return "\n".join(lines)


def format_trial_progress(p: Any) -> str:
    """One line per finished trial (or, before the first, what will run): done / total and the
    running grasp rate per method."""
    rates = ", ".join(
        f"{m} {g}/{n}" + (f" ({100 * g / n:.0f} %)" if n else "") for m, (g, n) in p.rates.items()
    )
    if p.record is None:
        where = (
            f"on the workers of {p.executor}" if "://" in p.executor else f"{p.jobs} at a time ({p.executor})"
        )
        return f"{p.total} trials: {p.total - p.to_run} done before, {p.to_run} to run, " + where
    r = p.record
    what = (
        f"error: {r['error']}"
        if r.get("error")
        else f"{r['outcome']}, grasped {r['grasped']} of {r['objects']}, missed {r['missed']}"
        + (f", collisions {r['collisions']}" if r.get("collisions") else "")
    )
    wall = f" ({r['wall_s']:.0f} s)" if r.get("wall_s") is not None else ""
    return f"[{p.done}/{p.total}] {r['scene']} {r['method']} seed {r['seed']}: {what}{wall}; grasped: {rates}"


def format_run(doc: dict[str, Any], out: Path) -> str:
    """The ``occlugrasp run`` text from ``run.json``: outcome, grasps, where the time went, what was written."""
    t = doc["time_s"]
    o = doc["outcome"]
    return (
        f"{o['outcome']}: {o['reason']}\n"
        f"  grasped {doc['grasped']}"
        + (f" of {doc['objects']}" if doc["objects"] is not None else "")
        + f", missed {doc['missed']}, collisions {doc['collisions']}; {doc['plans']} plans, "
        f"camera {doc['distance_m']:.2f} m\n"
        f"  time {t['total']:.1f} s: robot {t['robot']:.1f} s, computing {t['computing']:.1f} s "
        f"(frontiers {t['frontiers']:.1f}, planning {t['planning']:.1f}, fusing {t['fusing']:.1f}, "
        f"detecting {t['detecting']:.1f}, grasp planning {t['grasp_planning']:.1f}, "
        f"safety map {t['checking']:.1f})\n"
        f"  report {out / 'run.json'} and {out / 'run.png'}; recording {out / 'session'}"
    )
