"""The 3-D results as a Foxglove-viewable MCAP (``<name>.viz.mcap``), on the session's clock and in its
world frame, so that it opens beside the session in Foxglove and plays on the same timeline.

Every channel carries a Foxglove schema (protobuf, written with foxglove-sdk). Topics:

| topic | schema | what |
|---|---|---|
| ``/occlugrasp/viz/surface`` | ``foxglove.PointCloud`` | the fused surface (x, y, z float32, rgba by height) |
| ``/occlugrasp/viz/regions`` | ``foxglove.SceneUpdate`` | the occluders' boxes (cubes), frontier faces (triangles and outlines), each region's Gaussian as an ellipsoid whose semi-axes are 2σ (sphere ``size`` = 4σ along each principal axis) |
| ``/occlugrasp/viz/plan`` | ``foxglove.SceneUpdate`` | the planned camera path and a frustum at each planned pose, one entity per method |
| ``/occlugrasp/viz/handles`` | ``foxglove.SceneUpdate`` | detected handles as cylinders (diameter 2r, height = length) |
| ``/occlugrasp/viz/grasp`` | ``foxglove.SceneUpdate`` | the grasp: the tool frame's approach arrow, the open fingers, the planned tool path |
| ``/occlugrasp/viz/grasp_pose`` | ``foxglove.PoseInFrame`` | the tool frame at the grasp |
| ``/occlugrasp/viz/arm`` | ``foxglove.SceneUpdate`` | the executed path: the camera's frustum where it is and the tool point's path so far |

A session's results sit at the stamps they belong to: the camera and tool path at each fused frame,
the regions and plans at the frame the frontiers were cast from, the surface, handles and grasp at
the last fused frame. A run's are per iteration, at the moment the iteration started (the first joint
sample, after the previous iteration's, at the joints its plan or grasp started from), with the
surface of the map fused from the run's recording up to then, so the map grows and each plan shows in
turn; the executed path follows the recorded joint states.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..cache import WorkFolder
from .errors import ReportError
from .viz_scene import (
    arm_update,
    cloud,
    colour,
    ellipsoid,
    grasp_messages,
    handles_entities,
    plan_entity,
    regions_entities,
    update,
)

__all__ = ["TOPICS", "ellipsoid", "write_viz"]

TOPICS = {
    "surface": "/occlugrasp/viz/surface",
    "regions": "/occlugrasp/viz/regions",
    "plan": "/occlugrasp/viz/plan",
    "handles": "/occlugrasp/viz/handles",
    "grasp": "/occlugrasp/viz/grasp",
    "grasp_pose": "/occlugrasp/viz/grasp_pose",
    "arm": "/occlugrasp/viz/arm",
}
_KEY_MOVE, _KEY_TURN = 0.08, np.deg2rad(6.0)  # the run loop's key-frame rule
_OPENING = 0.08  # [m] the fingers drawn apart where the robot's gripper is unknown
_ARM_PERIOD_NS = 250_000_000  # the executed path is drawn every 0.25 s of a run


# ----------------------------------------------------------------------------------------- writing


class _Log:
    """Messages collected with their stamps, written in time order on Foxglove channels."""

    def __init__(self) -> None:
        self.items: list[tuple[int, int, str, Any]] = []

    def add(self, topic_key: str, stamp: int, msg: Any) -> None:
        self.items.append((int(stamp), len(self.items), topic_key, msg))

    def write(self, dest: Path, metadata: dict[str, str]) -> dict[str, Any]:
        import foxglove
        from foxglove import channels as ch

        kinds = {
            "surface": ch.PointCloudChannel,
            "grasp_pose": ch.PoseInFrameChannel,
        }
        ctx = foxglove.Context()
        writer = foxglove.open_mcap(str(dest), allow_overwrite=True, context=ctx)
        try:
            made: dict[str, Any] = {}
            counts: dict[str, int] = {}
            for stamp, _, key, msg in sorted(self.items, key=lambda x: (x[0], x[1])):
                if key not in made:
                    made[key] = kinds.get(key, ch.SceneUpdateChannel)(TOPICS[key], context=ctx)
                made[key].log(msg, log_time=stamp)
                counts[TOPICS[key]] = counts.get(TOPICS[key], 0) + 1
            writer.write_metadata("occlugrasp", metadata)
        finally:
            writer.close()
        stamps = [s for s, *_ in self.items]
        return {
            "messages": counts,
            "start_ns": min(stamps, default=None),
            "end_ns": max(stamps, default=None),
        }


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _tool_frame(robot: Any, doc: dict[str, Any] | None) -> str:
    if doc and doc.get("tcp_frame") and robot.has_frame(doc["tcp_frame"]):
        return doc["tcp_frame"]
    try:
        from ..grasping import gripper_for

        frame = gripper_for(robot.name).tcp_frame
        if robot.has_frame(frame):
            return frame
    except Exception:  # no gripper known for this robot: the arm's last link
        pass
    return robot.tip_link


def _opening(robot: Any) -> float:
    try:
        from ..grasping import gripper_for

        return float(gripper_for(robot.name).max_opening)
    except Exception:
        return _OPENING


def _session_viz(session_path: Path, work: WorkFolder, log: _Log) -> str:
    from ..session import open_session

    fuse = work.root / "fuse"
    summary = _read(fuse / "summary.json")
    if summary is None or not (fuse / "poses.npz").is_file():
        raise ReportError(
            f"foxglove needs the fuse stage of {session_path}: run `occlugrasp fuse {session_path}` first"
        )
    frame = summary.get("world_frame") or "world"
    intr = summary.get("intrinsics")
    with np.load(fuse / "poses.npz") as z:
        stamps, T_all, joints = z["stamps_ns"], z["T_world_camera"], z["joints"]
    if len(stamps) == 0:
        raise ReportError(
            f"{fuse / 'poses.npz'} holds no fused frame; nothing to place on the session's clock"
        )
    t_last = int(stamps[-1])
    robot = None
    grasp = _read(work.root / "grasp" / "grasp.json")
    if joints.size:
        try:
            robot = open_session(session_path).robot
        except Exception:  # the viz goes on without the tool path
            robot = None
    tool = np.zeros((0, 3))
    if robot is not None:
        tool = robot.T_world_frame(joints, _tool_frame(robot, grasp))[:, :3, 3]
    for k, stamp in enumerate(stamps):
        path = tool[: k + 1] if len(tool) else T_all[: k + 1, :3, 3]
        log.add("arm", int(stamp), arm_update(int(stamp), frame, T_all[k], intr, path))
    import open3d as o3d

    if (fuse / "surface.ply").is_file():
        pts = np.asarray(o3d.io.read_point_cloud(fuse / "surface.ply").points)
        log.add("surface", t_last, cloud(t_last, frame, pts))
    regions = _read(work.root / "frontiers" / "regions.json")
    t_front = t_last
    if regions is not None:
        idx = regions.get("camera_frame_index")
        t_front = int(stamps[idx]) if isinstance(idx, int) and 0 <= idx < len(stamps) else t_last
        log.add("regions", t_front, update(t_front, regions_entities(t_front, frame, regions)))
    colours = {"optimize": colour(0.8, 0.0, 0.8), "sample": colour(0.0, 0.6, 0.6)}
    plans = []
    plan_root = work.root / "plan"
    for method in sorted(p.name for p in plan_root.iterdir()) if plan_root.is_dir() else []:
        doc = _read(plan_root / method / f"{method}.json")
        if doc is not None:
            plans.append(plan_entity(t_front, frame, doc, intr, colours.get(method, colour(0.5, 0.5, 0.5))))
    if plans:
        log.add("plan", t_front, update(t_front, plans))
    handles = _read(work.root / "grasp" / "handles.json")
    if handles is not None:
        log.add("handles", t_last, update(t_last, handles_entities(t_last, frame, handles)))
    if grasp is not None:
        tool_path = None
        if robot is not None and grasp.get("found"):
            q = np.asarray(grasp["trajectory"]["q"], dtype=float)
            tool_path = robot.T_world_frame(q, _tool_frame(robot, grasp))[:, :3, 3]
        made = grasp_messages(
            t_last, frame, grasp, tool_path, _opening(robot) if robot is not None else _OPENING
        )
        if made is not None:
            log.add("grasp", t_last, made[0])
            log.add("grasp_pose", t_last, made[1])
    return frame


def _iteration_stamps(iterations: Sequence[Any], js: NDArray[np.int64], jq: NDArray[np.float64]) -> list[int]:
    """When each iteration started: the first joint sample at or after the previous iteration's at the
    joints it started from (the nearest such sample when none is within 1 mrad)."""
    out: list[int] = []
    j0 = 0
    for it in iterations:
        q = it.start_joints
        if q is not None and len(js) and j0 < len(js):
            err = np.max(np.abs(jq[j0:, : len(q)] - np.asarray(q)), axis=1)
            close = np.flatnonzero(err < 1e-3)
            j0 += int(close[0]) if len(close) else int(np.argmin(err))
        out.append(int(js[min(j0, len(js) - 1)]) if len(js) else 0)
    return out


def _run_viz(folder: Path, log: _Log) -> str:
    from ..mapping import Bounds, TsdfMap
    from ..session import open_session
    from .run import read_iterations, read_run

    doc = read_run(folder)
    session_dir = folder / doc.get("session", "session")
    try:
        session = open_session(session_dir)
    except Exception as e:
        raise ReportError(f"foxglove needs the run's recording {session_dir}: {e}") from e
    robot = session.robot
    if robot is None or session.pose_source != "joints":
        raise ReportError(f"{session_dir} has no robot and joints; the run's path can't be drawn")
    frame = session.world_frame
    i = session.intrinsics
    intr = {"width": i.width, "height": i.height, "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy}
    js, jq = session.joint_stamps, session.joint_positions
    iterations = read_iterations(folder)
    t_it = _iteration_stamps(iterations, js, jq)
    tool_frame = _tool_frame(robot, None)
    # The executed path: the tool point and the camera every 0.25 s of the recording, and at its end.
    if len(js):
        pick = np.unique(
            np.concatenate([np.searchsorted(js, np.arange(js[0], js[-1], _ARM_PERIOD_NS)), [len(js) - 1]])
        )
        tool = robot.T_world_frame(jq[pick], tool_frame)[:, :3, 3]
        cams = robot.T_world_camera(jq[pick])
        for n, k in enumerate(pick):
            log.add("arm", int(js[k]), arm_update(int(js[k]), frame, cams[n], intr, tool[: n + 1]))
    # The map as the loop saw it: key frames fused up to each iteration's start.
    m = doc.get("map") or {}
    b = m.get("bounds")
    tsdf = (
        TsdfMap(Bounds(tuple(b[:3]), tuple(b[3:])), float(m["voxel_size"]))
        if b and m.get("voxel_size")
        else None
    )
    frames = session.frames() if tsdf is not None else iter(())
    pending = next(frames, None)
    last_T: NDArray[np.float64] | None = None
    opening = _opening(robot)
    for it, stamp in zip(iterations, t_it, strict=True):
        if tsdf is not None:
            while pending is not None and pending.stamp_ns <= stamp:
                T = pending.T_world_camera
                if last_T is None or _is_key(last_T, T):
                    tsdf.integrate(pending)
                    last_T = T
                pending = next(frames, None)
            log.add("surface", stamp, cloud(stamp, frame, tsdf.surface_points()))
        if it.regions is not None:
            log.add("regions", stamp, update(stamp, regions_entities(stamp, frame, it.regions)))
        plans = (
            [plan_entity(stamp, frame, it.plan, intr, colour(0.8, 0.0, 0.8))] if it.plan is not None else []
        )
        log.add("plan", stamp, update(stamp, plans))
        if it.handles is not None:
            log.add("handles", stamp, update(stamp, handles_entities(stamp, frame, it.handles)))
        if it.grasp is not None:
            path = None
            if it.grasp.get("found"):
                q = np.asarray(it.grasp["trajectory"]["q"], dtype=float)
                path = robot.T_world_frame(q, tool_frame)[:, :3, 3]
            made = grasp_messages(stamp, frame, it.grasp, path, opening)
            if made is not None:
                log.add("grasp", stamp, made[0])
                log.add("grasp_pose", stamp, made[1])
            else:
                log.add("grasp", stamp, update(stamp, []))
    return frame


def _is_key(T0: NDArray[np.float64], T1: NDArray[np.float64]) -> bool:
    """Whether the camera moved ≥ 8 cm or turned ≥ 6° from T0 to T1 (the run loop's rule)."""
    moved = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    c = (np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1.0) / 2.0
    return moved >= _KEY_MOVE or float(np.arccos(np.clip(c, -1.0, 1.0))) >= _KEY_TURN


def write_viz(path: Path, kind: str, work: WorkFolder, dest: Path) -> dict[str, Any]:
    """Write the viz MCAP of a session (from its work folder) or a run folder to ``dest``; its summary
    (messages per topic, first and last stamp [ns], frame). :class:`ReportError` for a trial set or
    when what it needs is missing."""
    log = _Log()
    if kind == "session":
        frame = _session_viz(path, work, log)
    elif kind == "run":
        frame = _run_viz(path, log)
    else:
        raise ReportError("foxglove is for a session or a run folder; a trial set has no 3-D results")
    summary = log.write(dest, {"source": str(path), "kind": kind, "frame": frame})
    return {**summary, "frame": frame}
