"""The stages' results as Foxglove scene entities and messages (``foxglove.messages``): boxes,
frontier faces, region ellipsoids, planned camera paths with frusta, handles, the grasp and the arm's
path, and the surface as a point cloud. :mod:`.viz` places them on the session's clock."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..transforms import matrix_to_quat_xyzw

__all__ = [
    "arm_update",
    "cloud",
    "colour",
    "ellipsoid",
    "grasp_messages",
    "handles_entities",
    "plan_entity",
    "regions_entities",
    "update",
]

Vec3 = Sequence[float] | NDArray[np.float64]

FRUSTUM_DEPTH = 0.2  # [m] how far the drawn frusta reach
MAX_POINTS = 200_000  # a cloud of more is subsampled (the same points every time)


def _m():
    import foxglove.messages as m

    return m


def _ts(stamp_ns: int) -> Any:
    return _m().Timestamp(sec=int(stamp_ns) // 1_000_000_000, nsec=int(stamp_ns) % 1_000_000_000)


def _v3(p: Vec3) -> Any:
    return _m().Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _p3(p: Vec3) -> Any:
    return _m().Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def colour(r: float, g: float, b: float, a: float = 1.0) -> Any:
    return _m().Color(r=r, g=g, b=b, a=a)


def _pose(position: Vec3, R: NDArray[np.float64] | None = None) -> Any:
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


def _line(points: Iterable[Vec3], colour: Any, kind: str = "LineStrip", thickness: float = 3.0) -> Any:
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
    """Lines from the camera centre to the image corners at :data:`FRUSTUM_DEPTH`, and the far rectangle."""
    d = FRUSTUM_DEPTH
    corners = [
        ((u - intr["cx"]) / intr["fx"] * d, (v - intr["cy"]) / intr["fy"] * d, d)
        for u, v in ((0, 0), (intr["width"], 0), (intr["width"], intr["height"]), (0, intr["height"]))
    ]
    world = np.asarray(corners) @ T[:3, :3].T + T[:3, 3]
    o = T[:3, 3]
    pts: list[Vec3] = []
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


def update(stamp: int, entities: list[Any], *, clear: bool = True) -> Any:
    m = _m()
    deletions = (
        [m.SceneEntityDeletion(timestamp=_ts(stamp), type=m.SceneEntityDeletionType.All)] if clear else []
    )
    return m.SceneUpdate(deletions=deletions, entities=entities)


def cloud(stamp: int, frame: str, points: NDArray[np.float64]) -> Any:
    m = _m()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) > MAX_POINTS:
        pts = pts[np.random.default_rng(0).choice(len(pts), MAX_POINTS, replace=False)]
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


def regions_entities(stamp: int, frame: str, doc: dict[str, Any]) -> list[Any]:
    m = _m()
    out = []
    for i, box in enumerate(doc.get("boxes", [])):
        axes = np.asarray(box["axes"], dtype=float)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        cube = m.CubePrimitive(
            pose=_pose(box["centre"], axes), size=_v3(box["extent"]), color=colour(1.0, 0.6, 0.0, 0.35)
        )
        out.append(
            _entity(stamp, frame, f"box/{i}", cubes=[cube], metadata={"method": box.get("method", "")})
        )
    for i, f in enumerate(doc.get("frontiers", [])):
        c = np.asarray(f["corners"], dtype=float)
        tri = m.TriangleListPrimitive(
            pose=_pose((0, 0, 0)),
            points=[_p3(p) for p in (c[0], c[1], c[2], c[0], c[2], c[3])],
            color=colour(0.9, 0.1, 0.1, 0.5),
        )
        out.append(
            _entity(
                stamp,
                frame,
                f"frontier/{i}",
                triangles=[tri],
                lines=[_line([*c, c[0]], colour(0.9, 0.0, 0.0))],
            )
        )
    for i, r in enumerate(doc.get("regions", [])):
        R, size = ellipsoid(r["covariance"])
        sphere = m.SpherePrimitive(
            pose=_pose(r["mean"], R), size=_v3(size), color=colour(0.1, 0.3, 1.0, 0.35)
        )
        meta = {"rank": i + 1, "trace_m2": r["trace"], "voxels": r["voxels"], "semi_axes": "2 sigma"}
        out.append(_entity(stamp, frame, f"region/{i}", spheres=[sphere], metadata=meta))
    return out


def plan_entity(stamp: int, frame: str, doc: dict[str, Any], intr: dict[str, Any] | None, colour: Any) -> Any:
    poses = np.asarray(doc.get("camera_poses") or np.zeros((0, 4, 4)), dtype=float)
    lines = [_line(poses[:, :3, 3], colour, thickness=4.0)] if len(poses) else []
    if intr is not None:
        lines += [_frustum(T, intr, colour) for T in poses]
    meta = {"status": doc.get("status"), "cost": doc.get("cost"), "plan_time_s": doc.get("plan_time")}
    return _entity(stamp, frame, f"plan/{doc.get('method', 'plan')}", lines=lines, metadata=meta)


def handles_entities(stamp: int, frame: str, doc: dict[str, Any]) -> list[Any]:
    m = _m()
    out = []
    for h in doc.get("handles", []):
        d = 2 * h["radius"]
        cyl = m.CylinderPrimitive(
            pose=_pose(h["centre"], _frame_with_z(np.asarray(h["axis"], dtype=float))),
            size=_v3((d, d, h["length"])),
            bottom_scale=1.0,
            top_scale=1.0,
            color=colour(1.0, 0.45, 0.0, 0.8),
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


def grasp_messages(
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
        color=colour(0.1, 0.7, 0.2),
    )
    fingers = [
        m.CubePrimitive(
            pose=_pose(T[:3, 3] + s * 0.5 * opening * R[:, 1] - 0.025 * R[:, 2], R),
            size=_v3((0.02, 0.01, 0.05)),
            color=colour(0.1, 0.7, 0.2, 0.9),
        )
        for s in (-1.0, 1.0)
    ]
    lines = [_line(tool_path, colour(0.8, 0.0, 0.8))] if tool_path is not None and len(tool_path) else []
    meta = {"handle": doc.get("handle"), "status": doc.get("status")}
    scene = update(
        stamp, [_entity(stamp, frame, "grasp", arrows=[arrow], cubes=fingers, lines=lines, metadata=meta)]
    )
    pose = m.PoseInFrame(timestamp=_ts(stamp), frame_id=frame, pose=_pose(T[:3, 3], R))
    return scene, pose


def arm_update(
    stamp: int,
    frame: str,
    T_cam: NDArray[np.float64] | None,
    intr: dict[str, Any] | None,
    path: NDArray[np.float64],
) -> Any:
    lines = [_line(path, colour(0.2, 0.2, 0.2))] if len(path) > 1 else []
    if T_cam is not None and intr is not None:
        lines.append(_frustum(T_cam, intr, colour(0.0, 0.0, 0.0)))
    return update(stamp, [_entity(stamp, frame, "arm", lines=lines)])
