"""Builders of bench_reliability's bad inputs: sessions, scenes, motions and special files.

Every builder writes into the case's own folder ``d`` (a fresh temporary folder); nothing here is
committed or large on disk (big inputs are sparse or generated). Sessions are the kitchen sample
(``d/k``) or small synthetic Panda recordings written with the real writer (``d/s``).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import socket
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import yaml
from mcap.reader import SeekingReader

from occlugrasp_cli.robot import builtin_robot
from occlugrasp_cli.session import SessionWriter, schemas
from tests.conftest import CAMERA_FRAME, MOUNT, SMALL, joint_path, plane_depth

ROOT = Path(__file__).resolve().parents[1]
KITCHEN = ROOT / "sample_sessions" / "kitchen"
T0 = 1_710_000_000_000_000_000
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
Builder = Callable[[Path], Any]


def kitchen(d: Path) -> Path:
    """A copy of the kitchen sample at ``d/k``."""
    if not (d / "k").exists():
        shutil.copytree(KITCHEN, d / "k")
    return d / "k"


def mcap_of(path: Path) -> Path:
    return next(path.glob("*.mcap"))


def synth(
    d: Path,
    *,
    frames: int = 6,
    joints: bool = True,
    mount: bool = True,
    mount_parent: str = "panda_link8",
    names: list[str] | None = None,
    intrinsics: object = SMALL,
    depth: Callable[[int, np.ndarray], np.ndarray] | None = None,
    depth_stamps: list[float] | None = None,
    joint_offset_s: float = 0.0,
    joint_scale: Callable[[np.ndarray], np.ndarray] | None = None,
    encoding: str = "16UC1",
    extra: Callable[[SessionWriter], None] | None = None,
    description: bool = True,
    chunk_size: int = 4096,
    depth_frame: str = CAMERA_FRAME,
) -> Path:
    """A small synthetic Panda session at ``d/s``; every knob is one way to make it bad."""
    robot = builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)
    path = d / "s"
    stamps = depth_stamps if depth_stamps is not None else [0.02 + 0.1 * k for k in range(frames)]
    with SessionWriter(path, chunk_size=chunk_size) as w:
        if description:
            w.write_robot_description(robot.urdf, T0)
        if mount:
            w.write_tf_static([(mount_parent, CAMERA_FRAME, MOUNT)], T0)
        if joints:
            for t in np.arange(0, max(stamps) + 0.05, 0.01):
                q = joint_path(np.array([t]))[0]
                q = joint_scale(q) if joint_scale is not None else q
                w.write_joints(names or JOINTS, q, T0 + int(round((t + joint_offset_s) * 1e9)))
        for k, t in enumerate(stamps):
            T = robot.T_world_camera(joint_path(np.array([t])))[0]
            img = plane_depth(T, SMALL, -0.05)
            img = depth(k, img) if depth is not None else img
            stamp = T0 + int(round(t * 1e9))
            w.write_camera_info(intrinsics, depth_frame, stamp)  # type: ignore[arg-type]
            w.write_depth(img, depth_frame, stamp, encoding=encoding)
        if extra is not None:
            extra(w)
    return path


def intrinsics(**change: Any) -> SimpleNamespace:
    return SimpleNamespace(**{**SMALL.to_dict(), "d": (), **change})


def raw_tf(parent: str, child: str, xyz: list[float], quat: list[float]) -> dict[str, Any]:
    return {
        "header": {"stamp": {"sec": T0 // 10**9, "nanosec": 0}, "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", xyz, strict=True)),
            "rotation": dict(zip("xyzw", quat, strict=True)),
        },
    }


def write_raw_mount(w: SessionWriter, xyz: list[float], quat: list[float]) -> None:
    tf = raw_tf("panda_link8", CAMERA_FRAME, xyz, quat)
    w.write(w.topics["tf_static"], schemas.TF_MESSAGE, {"transforms": [tf]}, T0, latched=True)


def write_raw_depth(w: SessionWriter, stamp_ns: int, **fields: Any) -> None:
    msg = {
        "header": {
            "stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9},
            "frame_id": CAMERA_FRAME,
        },
        "height": 60,
        "width": 80,
        "encoding": "16UC1",
        "is_bigendian": 0,
        "step": 160,
        "data": bytes(9600),
        **fields,
    }
    w.write(w.topics["depth"], schemas.IMAGE, msg, stamp_ns)


def edit_metadata(path: Path, edit: Callable[[dict[str, Any]], Any]) -> Path:
    meta = path / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    edit(doc["rosbag2_bagfile_information"])
    meta.write_text(yaml.safe_dump(doc))
    return path


def chunks(mcap: Path) -> list[Any]:
    with mcap.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def flip_in_chunk(path: Path, chunk: int, where: float, mask: int = 0x01) -> Path:
    """Flip ``mask`` in one byte at fraction ``where`` of chunk ``chunk``'s compressed records."""
    mcap = mcap_of(path)
    cs = chunks(mcap)
    c = cs[chunk % len(cs)]
    data = bytearray(mcap.read_bytes())
    # a chunk record: opcode, length, then 8+8+8+4 bytes of header, the compression string, its size
    start = c.chunk_start_offset + 9 + 28 + 4 + len(c.compression) + 8
    end = c.chunk_start_offset + c.chunk_length
    data[start + int((end - start - 1) * where)] ^= mask
    mcap.write_bytes(bytes(data))
    return path


def truncate(path: Path, fraction: float) -> Path:
    mcap = mcap_of(path)
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * fraction)])
    return path


# -- special files ----------------------------------------------------------------------------


def special(kind: str, path: Path) -> Path:
    """Make ``path`` a special file: fifo, socket, dev-zero / dev-null / urandom links, a loop, a
    dangling link, a folder, or an empty file."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "socket":
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(path))
        s.close()
    elif kind in ("zero", "null", "urandom"):
        path.symlink_to(f"/dev/{kind}")
    elif kind == "loop":
        path.symlink_to(path.name)
    elif kind == "dangling":
        path.symlink_to(path.parent / "nowhere" / "at-all")
    elif kind == "folder":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "proc":
        path.symlink_to("/proc/self/status")
    else:
        raise ValueError(kind)
    return path


SPECIALS = ("fifo", "socket", "zero", "null", "urandom", "loop", "dangling", "folder", "empty", "proc")


# -- scenes and motions -----------------------------------------------------------------------

SCENE_OK = ROOT / "tests" / "corpus" / "files" / "scene_ok.json"


def scene(d: Path, edit: Callable[[dict[str, Any]], Any], name: str = "scene.json") -> Path:
    doc = copy.deepcopy(json.loads(SCENE_OK.read_text()))
    edit(doc)
    path = d / name
    path.write_text(json.dumps(doc))
    return path


def scene_text(d: Path, text: str | bytes, name: str = "scene.json") -> Path:
    path = d / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def motion(d: Path, doc: Any, name: str = "motion.json") -> Path:
    path = d / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


START = [0.0, -1.2, 0.0, -2.9, 0.0, 2.7, 0.785]


def setdeep(doc: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """``doc`` with ``a.b.0.c`` set to ``value`` (list indices as numbers)."""
    keys = dotted.split(".")
    node: Any = doc
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = keys[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return doc


def delkey(doc: dict[str, Any], dotted: str) -> dict[str, Any]:
    keys = dotted.split(".")
    node: Any = doc
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    del node[keys[-1]]
    return doc
