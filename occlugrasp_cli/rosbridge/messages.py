"""ROS 2 messages as rosbridge carries them: JSON objects, ``uint8[]`` as base64, times as
``{"sec", "nanosec"}`` (docs/notes/rosbridge.md §2).

Encoders build the dicts a rosbridge server publishes; decoders read what a server sent, checking
what they rely on and raising :class:`MessageError` with the field that is wrong. Times are
integer nanoseconds; depth is (H, W) float32 [m] with 0 for no return; transforms are (4, 4).
"""

from __future__ import annotations

import base64
import binascii
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..errors import OcclugraspError
from ..session.depth import Intrinsics, camera_info_fields, decode_image, encode_image
from ..transforms import make_transform, matrix_to_quat_xyzw

__all__ = [
    "MessageError",
    "camera_info",
    "depth_image",
    "depth_of",
    "intrinsics_of",
    "joint_state",
    "joints_of",
    "stamp_of",
    "tf_message",
    "time",
    "transforms_of",
]

_NS = 1_000_000_000


class MessageError(OcclugraspError):
    """A message from the other side lacks a field or holds a value of the wrong kind."""


def time(stamp_ns: int) -> dict[str, int]:
    """``builtin_interfaces/Time`` of ``stamp_ns`` [ns]."""
    return {"sec": int(stamp_ns) // _NS, "nanosec": int(stamp_ns) % _NS}


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": time(stamp_ns), "frame_id": frame_id}


def _field(msg: Any, name: str, what: str) -> Any:
    if not isinstance(msg, dict) or name not in msg:
        raise MessageError(f"{what} has no field {name!r}")
    return msg[name]


def stamp_of(msg: Any, what: str = "a message") -> int:
    """[ns] of a message's ``header.stamp`` (``sec``/``nanosec``, or ROS 1's ``secs``/``nsecs``)."""
    stamp = _field(_field(msg, "header", what), "stamp", f"{what}'s header")
    sec = stamp.get("sec", stamp.get("secs")) if isinstance(stamp, dict) else None
    nsec = stamp.get("nanosec", stamp.get("nsecs")) if isinstance(stamp, dict) else None
    if not (isinstance(sec, int) and isinstance(nsec, int)) or isinstance(sec, bool) or not 0 <= nsec < _NS:
        raise MessageError(f"{what} has a stamp that is not whole seconds and nanoseconds: {stamp!r}")
    return sec * _NS + nsec


def joint_state(
    stamp_ns: int, names: tuple[str, ...], position: ArrayLike, velocity: ArrayLike | None = None
) -> dict[str, Any]:
    """``sensor_msgs/JointState``: positions [rad], velocities [rad/s]."""
    p = np.asarray(position, dtype=float)
    v = np.zeros_like(p) if velocity is None else np.asarray(velocity, dtype=float)
    return {
        "header": _header(stamp_ns, ""),
        "name": list(names),
        "position": p.tolist(),
        "velocity": v.tolist(),
        "effort": [],
    }


def joints_of(
    msg: Any, names: tuple[str, ...]
) -> tuple[int, NDArray[np.float64], NDArray[np.float64]] | None:
    """(stamp [ns], positions (n,) [rad], velocities (n,) [rad/s]) of ``names`` in that order, from
    a JointState; None when it does not report all of them (e.g. the gripper's own state)."""
    what = "a JointState"
    got = _field(msg, "name", what)
    pos = _field(msg, "position", what)
    vel = msg.get("velocity") or []
    if not isinstance(got, list) or not isinstance(pos, list) or len(pos) != len(got):
        raise MessageError(
            f"{what} has {len(pos) if isinstance(pos, list) else 'no'} positions for its names"
        )
    index = {n: i for i, n in enumerate(got)}
    if not all(n in index for n in names):
        return None
    try:  # rosbridge sends NaN as null
        p = np.array([pos[index[n]] for n in names], dtype=float)
        v = (
            np.array([vel[index[n]] for n in names], dtype=float)
            if len(vel) == len(got)
            else np.zeros(len(names))
        )
    except (TypeError, ValueError) as err:
        raise MessageError(f"{what} holds a position or velocity that is not a number") from err
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise MessageError(f"{what} holds a position or velocity that is not finite")
    return stamp_of(msg, what), p, v


def depth_image(
    stamp_ns: int,
    depth_m: NDArray[np.floating],
    frame_id: str,
    encoding: str = "16UC1",
    *,
    binary: bool = False,
) -> dict[str, Any]:
    """``sensor_msgs/Image`` of depth (H, W) [m] (realsense-ros' 16UC1 in millimetres by default).

    ``data`` is base64 text, as JSON carries ``uint8[]``; ``binary``: the bytes themselves, for a
    server that encodes per subscriber (:func:`~.server.encode`: base64 in JSON, raw in CBOR)."""
    h, w = np.shape(depth_m)
    step, data = encode_image(depth_m, encoding)
    return {
        "header": _header(stamp_ns, frame_id),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": step,
        "data": data if binary else base64.b64encode(data).decode("ascii"),
    }


def depth_of(msg: Any) -> NDArray[np.float32]:
    """(H, W) float32 [m] of a depth ``sensor_msgs/Image`` (``data`` base64 as in JSON, bytes as in
    CBOR, or a list of byte values)."""
    what = "an Image"
    raw = _field(msg, "data", what)
    data: bytes | bytearray | memoryview
    try:
        if isinstance(raw, str):
            data = base64.b64decode(raw, validate=True)
        elif isinstance(raw, (bytes, bytearray, memoryview)):
            data = raw
        elif isinstance(raw, list):
            data = bytes(raw)
        else:
            raise TypeError(type(raw).__name__)
    except (binascii.Error, TypeError, ValueError) as err:
        raise MessageError(f"{what}'s data is neither base64 nor a list of bytes") from err
    fields = {k: _field(msg, k, what) for k in ("height", "width", "encoding", "step")}
    if not all(checks.is_integer(fields[k]) and fields[k] >= 0 for k in ("height", "width", "step")):
        raise MessageError(f"{what} has a size that is not whole numbers: {fields}")
    image = SimpleNamespace(**fields, is_bigendian=int(msg.get("is_bigendian", 0)), data=data)
    try:
        return decode_image(image)
    except OcclugraspError as err:
        raise MessageError(str(err)) from err


def camera_info(stamp_ns: int, intrinsics: Intrinsics, frame_id: str) -> dict[str, Any]:
    """``sensor_msgs/CameraInfo`` of a rectified pinhole camera (ROS 2 field names)."""
    return {"header": _header(stamp_ns, frame_id), **camera_info_fields(intrinsics)}


def intrinsics_of(msg: Any) -> Intrinsics:
    """The intrinsics of a ``sensor_msgs/CameraInfo``."""
    what = "a CameraInfo"
    fields = {k: _field(msg, k, what) for k in ("width", "height", "k")}
    ns = SimpleNamespace(**fields, distortion_model=msg.get("distortion_model", ""), d=msg.get("d") or [])
    try:
        return Intrinsics.from_camera_info(ns)
    except (OcclugraspError, TypeError, ValueError) as err:
        raise MessageError(f"{what} is not a usable camera model: {err}") from err


def tf_message(stamp_ns: int, transforms: list[tuple[str, str, NDArray[np.float64]]]) -> dict[str, Any]:
    """``tf2_msgs/TFMessage`` of (parent, child, T_parent_child (4, 4) [m]) triples."""
    out = []
    for parent, child, T in transforms:
        t = np.asarray(T, dtype=float)
        x, y, z, w = matrix_to_quat_xyzw(t[:3, :3])
        out.append(
            {
                "header": _header(stamp_ns, parent),
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", map(float, t[:3, 3]), strict=True)),
                    "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
                },
            }
        )
    return {"transforms": out}


def transforms_of(msg: Any) -> list[tuple[str, str, NDArray[np.float64]]]:
    """(parent, child, T_parent_child (4, 4) [m]) of each transform in a ``tf2_msgs/TFMessage``."""
    what = "a TFMessage"
    out = []
    for item in _field(msg, "transforms", what):
        parent = _field(_field(item, "header", f"{what} transform"), "frame_id", f"{what} header")
        child = _field(item, "child_frame_id", f"{what} transform")
        tf = _field(item, "transform", f"{what} transform")
        try:
            xyz = [float(_field(tf, "translation", what)[k]) for k in "xyz"]
            rot = _field(tf, "rotation", what)
            quat = np.array([float(rot[k]) for k in "xyzw"])
        except (KeyError, TypeError, ValueError) as err:
            raise MessageError(f"{what} transform {parent}→{child} is not numbers") from err
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(quat))) or np.linalg.norm(quat) < 1e-6:
            raise MessageError(f"{what} transform {parent}→{child} is not finite or has a zero rotation")
        out.append((str(parent), str(child), make_transform(xyz, quat)))
    return out
