"""Plain-text renderings of JSON-ready descriptions, for terminals."""

from __future__ import annotations

from typing import Any

__all__ = ["format_info"]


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
