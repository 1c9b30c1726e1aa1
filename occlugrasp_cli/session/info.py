"""What ``occlugrasp info`` says of a session: what ``ros2 bag info`` shows plus what occlugrasp understood."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..transforms import matrix_to_quat_xyzw

if TYPE_CHECKING:
    from .reader import Session

__all__ = ["INFO_SCHEMA", "describe_session"]

INFO_SCHEMA = "occlugrasp/info/1"

_DEPTH_PERCENTILES = (1, 99)  # the range reported: outliers (flying pixels, specks) left out
_DEPTH_STRIDE = 7  # every 7th valid pixel of a sampled frame: plenty for two percentiles


def describe_session(session: Session, sample_frames: int = 8) -> dict[str, Any]:
    """The session as a JSON-ready dict (schema :data:`INFO_SCHEMA`); ``sample_frames`` give the depth range."""
    bag = session.bag
    times = session.frame_stamps.tolist()
    span_s = (max(times) - min(times)) / 1e9 if len(times) > 1 else 0.0
    files = [{"path": str(p), "bytes": p.stat().st_size} for p in bag.files]
    start = end = None
    if bag.metadata is not None:
        start = bag.metadata.get("starting_time", {}).get("nanoseconds_since_epoch")
        dur = bag.metadata.get("duration", {}).get("nanoseconds")
        end = None if start is None or dur is None else start + dur
    depth_range = depth_range_m(session, sample_frames)
    intr = session.intrinsics
    out: dict[str, Any] = {
        "schema": INFO_SCHEMA,
        "path": str(session.path),
        "name": session.name,
        "storage": "mcap",
        "files": files,
        "bytes": sum(f["bytes"] for f in files),
        "message_count": bag.message_count,
        "starting_time_ns": start,
        "ending_time_ns": end,
        "topics": [
            {"name": t.name, "type": t.type, "count": t.count, "serialization_format": "cdr"}
            for t in bag.topics.values()
        ],
        "warnings": list(session.warnings) + list(session.tf.conflicts),
        "depth": {
            "topic": session.depth_topic,
            "type": session.depth_type,
            "encoding": session.depth_encoding,
            "frame_id": session.camera_frame,
            "frames": len(times),
            "rate_hz": (len(times) - 1) / span_s if span_s > 0 else None,
            "width": intr.width,
            "height": intr.height,
            "range_m": depth_range,
            "other_depth_topics": session.other_depth_topics,
        },
        "camera_info": {"topic": session.camera_info_topic, **intr.to_dict()},
        "pose_source": session.pose_source,
        "world_frame": session.world_frame,
        "tf_topics": session.tf_topics,
        "robot": None,
        "joints": None,
        "camera_mount": None,
        "poses": {
            "frames": len(times),
            "posed": int(session.poses.valid.sum()),
            "skipped": session.poses.skipped,
            "tolerance_ms": session.options.pose_tolerance_ms,
        },
    }
    out.update(_robot_parts(session))
    return out


def _robot_parts(session: Session) -> dict[str, Any]:
    """The ``robot``, ``joints`` and ``camera_mount`` entries of a session posed by a robot."""
    out: dict[str, Any] = {}
    robot = session.robot
    if robot is not None:
        out["robot"] = {
            "name": robot.name,
            "source": session.robot_source,
            "base_frame": robot.base_frame,
            "joints": list(robot.joint_names),
        }
    if session.pose_source == "joints":
        js = session.joint_stamps
        span = (js[-1] - js[0]) / 1e9 if len(js) > 1 else 0.0
        out["joints"] = {
            "topic": session.joints_topic,
            "samples": len(js),
            "rate_hz": (len(js) - 1) / span if span > 0 else None,
        }
        assert session.T_parent_camera is not None
        out["camera_mount"] = {
            "parent": session.mount_parent,
            "child": session.camera_frame,
            "xyz": session.T_parent_camera[:3, 3].tolist(),
            "quat_xyzw": matrix_to_quat_xyzw(session.T_parent_camera[:3, :3]).tolist(),
        }
    return out


def depth_range_m(session: Session, sample_frames: int) -> list[float] | None:
    """1st and 99th percentile of valid depth [m] over up to ``sample_frames`` evenly spread frames."""
    F = len(session.frame_stamps)
    if F == 0:
        return None
    pick = set(np.linspace(0, F - 1, min(sample_frames, F)).round().astype(int).tolist())
    vals = []
    for k, raw in enumerate(session.bag.raw([session.depth_topic])):
        if k in pick:
            d = session.decode(raw)
            vals.append(d[d > 0][::_DEPTH_STRIDE])
        if k >= max(pick):
            break
    v = np.concatenate(vals) if vals else np.zeros(0)
    if v.size == 0:
        return None
    lo, hi = np.percentile(v, _DEPTH_PERCENTILES)
    return [round(float(lo), 4), round(float(hi), 4)]
