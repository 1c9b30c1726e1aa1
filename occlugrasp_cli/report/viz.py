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
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..cache import WorkFolder
from ..transforms import matrix_to_quat_xyzw
from .errors import ReportError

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
_FRUSTUM_DEPTH = 0.2  # [m] how far the drawn frusta reach
_MAX_POINTS = 200_000
_KEY_MOVE, _KEY_TURN = 0.08, np.deg2rad(6.0)  # the run loop's key-frame rule
_ARM_PERIOD_NS = 250_000_000  # the executed path is drawn every 0.25 s of a run


def _m():
    import foxglove.messages as m

    return m


def _ts(stamp_ns: int) -> Any:
    return _m().Timestamp(sec=int(stamp_ns) // 1_000_000_000, nsec=int(stamp_ns) % 1_000_000_000)


def _v3(p: Sequence[float]) -> Any:
    return _m().Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _p3(p: Sequence[float]) -> Any:
    return _m().Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _colour(r: float, g: float, b: float, a: float = 1.0) -> Any:
    return _m().Color(r=r, g=g, b=b, a=a)


def _pose(position: Sequence[float], R: NDArray[np.float64] | None = None) -> Any:
    m = _m()
    q = matrix_to_quat_xyzw(np.eye(3) if R is None else R)
    return m.Pose(position=_v3(position), orientation=m.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _frame_with_z(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation whose z column is ``axis`` (unit)."""
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[0]) > 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def ellipsoid(covariance: Sequence[Sequence[float]]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(R, size): the rotation (3, 3) whose columns are the covariance's principal axes (a proper
    rotation) and the ellipsoid's full extent along them [m]: twice the 2σ semi-axes, 4·√λᵢ."""
    vals, vecs = np.linalg.eigh(np.asarray(covariance, dtype=float))
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    return vecs, 4.0 * np.sqrt(np.maximum(vals, 0.0))


def _line(
    points: Iterable[Sequence[float]], colour: Any, kind: str = "LineStrip", thickness: float = 3.0
) -> Any:
    m = _m()
    return m.LinePrimitive(
        type=getattr(m.LinePrimitiveLineType, kind),
        pose=_pose((0, 0, 0)),
        thickness=thickness,
        scale_invariant=True,
        points=[_p3(p) for p in points],
        color=colour,
    )


def _frustum(T: NDArray[np.float64], intr: dict[str, Any], colour: Any) -> Any:
    """Lines from the camera centre to the image corners at :data:`_FRUSTUM_DEPTH`, and the far rectangle."""
    d = _FRUSTUM_DEPTH
    corners = [
        ((u - intr["cx"]) / intr["fx"] * d, (v - intr["cy"]) / intr["fy"] * d, d)
        for u, v in ((0, 0), (intr["width"], 0), (intr["width"], intr["height"]), (0, intr["height"]))
    ]
    world = np.asarray(corners) @ T[:3, :3].T + T[:3, 3]
    o = T[:3, 3]
    pts: list[Sequence[float]] = []
    for i in range(4):
        pts += [o, world[i], world[i], world[(i + 1) % 4]]
    return _line(pts, colour, "LineList", 1.5)


def _entity(stamp: int, frame: str, id_: str, **prims: Any) -> Any:
    metadata = prims.pop("metadata", {})
    m = _m()
    return m.SceneEntity(
        timestamp=_ts(stamp),
        frame_id=frame,
        id=id_,
        metadata=[m.KeyValuePair(key=k, value=str(v)) for k, v in metadata.items()],
        **prims,
    )


def _update(stamp: int, entities: list[Any], *, clear: bool = True) -> Any:
    m = _m()
    deletions = (
        [m.SceneEntityDeletion(timestamp=_ts(stamp), type=m.SceneEntityDeletionType.All)] if clear else []
    )
    return m.SceneUpdate(deletions=deletions, entities=entities)


def _cloud(stamp: int, frame: str, points: NDArray[np.float64]) -> Any:
    m = _m()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) > _MAX_POINTS:
        pts = pts[np.random.default_rng(0).choice(len(pts), _MAX_POINTS, replace=False)]
    buf = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "u1", (4,))])
    buf["x"], buf["y"], buf["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    if len(pts):
        z = pts[:, 2]
        s = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
        buf["rgba"] = np.stack(
            [255 * s, 80 + 120 * (1 - np.abs(2 * s - 1)), 255 * (1 - s), np.full_like(s, 255)], 1
        ).astype(np.uint8)
    F = m.PackedElementFieldNumericType
    fields = [m.PackedElementField(name=n, offset=4 * i, type=F.Float32) for i, n in enumerate("xyz")]
    fields += [
        m.PackedElementField(name=n, offset=12 + i, type=F.Uint8)
        for i, n in enumerate(("red", "green", "blue", "alpha"))
    ]
    return m.PointCloud(
        timestamp=_ts(stamp),
        frame_id=frame,
        pose=_pose((0, 0, 0)),
        point_stride=16,
        fields=fields,
        data=buf.tobytes(),
    )


# ----------------------------------------------------------------------------------------- scene pieces


def _regions_entities(stamp: int, frame: str, doc: dict[str, Any]) -> list[Any]:
    m = _m()
    out = []
    for i, box in enumerate(doc.get("boxes", [])):
        axes = np.asarray(box["axes"], dtype=float)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        cube = m.CubePrimitive(
            pose=_pose(box["centre"], axes), size=_v3(box["extent"]), color=_colour(1.0, 0.6, 0.0, 0.35)
        )
        out.append(
            _entity(stamp, frame, f"box/{i}", cubes=[cube], metadata={"method": box.get("method", "")})
        )
    for i, f in enumerate(doc.get("frontiers", [])):
        c = np.asarray(f["corners"], dtype=float)
        tri = m.TriangleListPrimitive(
            pose=_pose((0, 0, 0)),
            points=[_p3(p) for p in (c[0], c[1], c[2], c[0], c[2], c[3])],
            color=_colour(0.9, 0.1, 0.1, 0.5),
        )
        out.append(
            _entity(
                stamp,
                frame,
                f"frontier/{i}",
                triangles=[tri],
                lines=[_line([*c, c[0]], _colour(0.9, 0.0, 0.0))],
            )
        )
    for i, r in enumerate(doc.get("regions", [])):
        R, size = ellipsoid(r["covariance"])
        sphere = m.SpherePrimitive(
            pose=_pose(r["mean"], R), size=_v3(size), color=_colour(0.1, 0.3, 1.0, 0.35)
        )
        meta = {"rank": i + 1, "trace_m2": r["trace"], "voxels": r["voxels"], "semi_axes": "2 sigma"}
        out.append(_entity(stamp, frame, f"region/{i}", spheres=[sphere], metadata=meta))
    return out


def _plan_entity(
    stamp: int, frame: str, doc: dict[str, Any], intr: dict[str, Any] | None, colour: Any
) -> Any:
    poses = np.asarray(doc.get("camera_poses") or np.zeros((0, 4, 4)), dtype=float)
    lines = [_line(poses[:, :3, 3], colour, thickness=4.0)] if len(poses) else []
    if intr is not None:
        lines += [_frustum(T, intr, colour) for T in poses]
    meta = {"status": doc.get("status"), "cost": doc.get("cost"), "plan_time_s": doc.get("plan_time")}
    return _entity(stamp, frame, f"plan/{doc.get('method', 'plan')}", lines=lines, metadata=meta)


def _handles_entities(stamp: int, frame: str, doc: dict[str, Any]) -> list[Any]:
    m = _m()
    out = []
    for h in doc.get("handles", []):
        d = 2 * h["radius"]
        cyl = m.CylinderPrimitive(
            pose=_pose(h["centre"], _frame_with_z(np.asarray(h["axis"], dtype=float))),
            size=_v3((d, d, h["length"])),
            bottom_scale=1.0,
            top_scale=1.0,
            color=_colour(1.0, 0.45, 0.0, 0.8),
        )
        score = (h.get("score") or (doc.get("scores") or {}).get(h["id"]) or {}).get("score")
        out.append(
            _entity(
                stamp,
                frame,
                f"handle/{h['id']}",
                cylinders=[cyl],
                metadata={"radius_m": h["radius"], "score": score},
            )
        )
    return out


def _grasp_messages(
    stamp: int, frame: str, doc: dict[str, Any], tool_path: NDArray[np.float64] | None, opening: float
) -> tuple[Any, Any] | None:
    """(scene update, PoseInFrame) of a planned grasp, or None when none was found."""
    if not doc.get("found"):
        return None
    m = _m()
    T = np.asarray(doc["grasp"]["T_world_tcp"], dtype=float)
    pre = np.asarray(doc["grasp"]["T_world_pregrasp"], dtype=float)
    R = T[:3, :3]
    # The arrow points along the tool's +z (the approach), from the pre-grasp to the grasp.
    to_x = np.stack([R[:, 2], R[:, 0], R[:, 1]], axis=1)
    length = float(np.linalg.norm(T[:3, 3] - pre[:3, 3])) or 0.1
    arrow = m.ArrowPrimitive(
        pose=_pose(pre[:3, 3], to_x),
        shaft_length=0.8 * length,
        shaft_diameter=0.006,
        head_length=0.2 * length,
        head_diameter=0.015,
        color=_colour(0.1, 0.7, 0.2),
    )
    fingers = [
        m.CubePrimitive(
            pose=_pose(T[:3, 3] + s * 0.5 * opening * R[:, 1] - 0.025 * R[:, 2], R),
            size=_v3((0.02, 0.01, 0.05)),
            color=_colour(0.1, 0.7, 0.2, 0.9),
        )
        for s in (-1.0, 1.0)
    ]
    lines = [_line(tool_path, _colour(0.8, 0.0, 0.8))] if tool_path is not None and len(tool_path) else []
    meta = {"handle": doc.get("handle"), "status": doc.get("status")}
    update = _update(
        stamp, [_entity(stamp, frame, "grasp", arrows=[arrow], cubes=fingers, lines=lines, metadata=meta)]
    )
    pose = m.PoseInFrame(timestamp=_ts(stamp), frame_id=frame, pose=_pose(T[:3, 3], R))
    return update, pose


def _arm_update(
    stamp: int,
    frame: str,
    T_cam: NDArray[np.float64] | None,
    intr: dict[str, Any] | None,
    path: NDArray[np.float64],
) -> Any:
    lines = [_line(path, _colour(0.2, 0.2, 0.2))] if len(path) > 1 else []
    if T_cam is not None and intr is not None:
        lines.append(_frustum(T_cam, intr, _colour(0.0, 0.0, 0.0)))
    return _update(stamp, [_entity(stamp, frame, "arm", lines=lines)])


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
        return 0.08


def _session_viz(session_path: Path, work: WorkFolder, log: _Log) -> str:
    from ..session import open_session

    fuse = work.root / "fuse"
    summary = _read(fuse / "summary.json")
    if summary is None or not (fuse / "poses.npz").is_file():
        raise ReportError(
            f"--foxglove needs the fuse stage of {session_path}: run `occlugrasp fuse {session_path}` first"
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
        log.add("arm", int(stamp), _arm_update(int(stamp), frame, T_all[k], intr, path))
    import open3d as o3d

    if (fuse / "surface.ply").is_file():
        pts = np.asarray(o3d.io.read_point_cloud(str(fuse / "surface.ply")).points)
        log.add("surface", t_last, _cloud(t_last, frame, pts))
    regions = _read(work.root / "frontiers" / "regions.json")
    t_front = t_last
    if regions is not None:
        idx = regions.get("camera_frame_index")
        t_front = int(stamps[idx]) if isinstance(idx, int) and 0 <= idx < len(stamps) else t_last
        log.add("regions", t_front, _update(t_front, _regions_entities(t_front, frame, regions)))
    colours = {"optimize": _colour(0.8, 0.0, 0.8), "sample": _colour(0.0, 0.6, 0.6)}
    plans = []
    plan_root = work.root / "plan"
    for method in sorted(p.name for p in plan_root.iterdir()) if plan_root.is_dir() else []:
        doc = _read(plan_root / method / f"{method}.json")
        if doc is not None:
            plans.append(_plan_entity(t_front, frame, doc, intr, colours.get(method, _colour(0.5, 0.5, 0.5))))
    if plans:
        log.add("plan", t_front, _update(t_front, plans))
    handles = _read(work.root / "grasp" / "handles.json")
    if handles is not None:
        log.add("handles", t_last, _update(t_last, _handles_entities(t_last, frame, handles)))
    if grasp is not None:
        tool_path = None
        if robot is not None and grasp.get("found"):
            q = np.asarray(grasp["trajectory"]["q"], dtype=float)
            tool_path = robot.T_world_frame(q, _tool_frame(robot, grasp))[:, :3, 3]
        made = _grasp_messages(
            t_last, frame, grasp, tool_path, _opening(robot) if robot is not None else 0.08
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
        raise ReportError(f"--foxglove needs the run's recording {session_dir}: {e}") from e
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
            log.add("arm", int(js[k]), _arm_update(int(js[k]), frame, cams[n], intr, tool[: n + 1]))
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
            log.add("surface", stamp, _cloud(stamp, frame, tsdf.surface_points()))
        if it.regions is not None:
            log.add("regions", stamp, _update(stamp, _regions_entities(stamp, frame, it.regions)))
        plans = (
            [_plan_entity(stamp, frame, it.plan, intr, _colour(0.8, 0.0, 0.8))] if it.plan is not None else []
        )
        log.add("plan", stamp, _update(stamp, plans))
        if it.handles is not None:
            log.add("handles", stamp, _update(stamp, _handles_entities(stamp, frame, it.handles)))
        if it.grasp is not None:
            path = None
            if it.grasp.get("found"):
                q = np.asarray(it.grasp["trajectory"]["q"], dtype=float)
                path = robot.T_world_frame(q, tool_frame)[:, :3, 3]
            made = _grasp_messages(stamp, frame, it.grasp, path, opening)
            if made is not None:
                log.add("grasp", stamp, made[0])
                log.add("grasp_pose", stamp, made[1])
            else:
                log.add("grasp", stamp, _update(stamp, []))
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
        raise ReportError("--foxglove is for a session or a run folder; a trial set has no 3-D results")
    summary = log.write(dest, {"source": str(path), "kind": kind, "frame": frame})
    return {**summary, "frame": frame}
