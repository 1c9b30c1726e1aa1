"""Builders of the corpus's generated inputs (sessions, and files too large to commit).

Each builder takes a fresh folder and returns the path the case's ``{input}`` stands for.
Sessions are small synthetic Panda recordings written with the real writer: 80×60 depth of a
table plane, 100 Hz joints, the wrist mount in /tf_static, the URDF in /robot_description.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml
from mcap.reader import SeekingReader

from occlugrasp_cli.robot import builtin_robot
from occlugrasp_cli.session import SessionWriter, schemas
from occlugrasp_cli.transforms import invert

from ..conftest import CAMERA_FRAME, MOUNT, SMALL, joint_path, plane_depth

T0 = 1_700_000_000_000_000_000
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
BUILDERS: dict[str, Callable[[Path], Path]] = {}


def builder(fn: Callable[[Path], Path]) -> Callable[[Path], Path]:
    BUILDERS[fn.__name__] = fn
    return fn


def session(
    out: Path,
    *,
    frames: int = 5,
    joints: bool = True,
    mount: bool = True,
    chunk_size: int = 8192,
    intrinsics: object = SMALL,
    extra: Callable[[SessionWriter], None] | None = None,
) -> Path:
    robot = builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)
    path = out / "s"
    with SessionWriter(path, chunk_size=chunk_size) as w:
        w.write_robot_description(robot.urdf, T0)
        if mount:
            w.write_tf_static([("panda_link8", CAMERA_FRAME, MOUNT)], T0)
        if joints:
            for t in np.arange(0, frames * 0.1 + 0.05, 0.01):
                w.write_joints(JOINTS, joint_path(np.array([t]))[0], T0 + int(round(t * 1e9)))
        for k in range(frames):
            t = 0.02 + 0.1 * k
            T = robot.T_world_camera(joint_path(np.array([t])))[0]
            w.write_camera_info(intrinsics, CAMERA_FRAME, T0 + int(round(t * 1e9)))  # type: ignore[arg-type]
            w.write_depth(plane_depth(T, SMALL, -0.05), CAMERA_FRAME, T0 + int(round(t * 1e9)))
        if extra is not None:
            extra(w)
    return path


def _mcap(path: Path) -> Path:
    return next(path.glob("*.mcap"))


def _edit_metadata(path: Path, edit: Callable[[dict], None]) -> Path:
    meta_path = path / "metadata.yaml"
    doc = yaml.safe_load(meta_path.read_text())
    edit(doc["rosbag2_bagfile_information"])
    meta_path.write_text(yaml.safe_dump(doc))
    return path


@builder
def panda(out: Path) -> Path:
    return session(out)


@builder
def no_joint_states(out: Path) -> Path:
    return session(out, joints=False)


@builder
def tf_cycle(out: Path) -> Path:
    return session(
        out, extra=lambda w: w.write_tf_static([(CAMERA_FRAME, "panda_link8", invert(MOUNT))], T0 + 1)
    )


@builder
def tripod(out: Path) -> Path:
    return session(
        out,
        joints=False,
        mount=False,
        extra=lambda w: w.write_tf_static([("world", CAMERA_FRAME, MOUNT)], T0),
    )


@builder
def joints_beyond_limits(out: Path) -> Path:
    return session(out, extra=lambda w: w.write_joints(JOINTS, [0, 0, 0, 3.0, 0, 2.0, 0], T0 + 15_000_000))


@builder
def nan_joints(out: Path) -> Path:
    def extra(w: SessionWriter) -> None:
        for t in range(0, 500_000_000, 10_000_000):
            w.write_joints(JOINTS, [float("nan")] * 7, T0 + t + 5_000_000)

    return session(out, extra=extra)


@builder
def shared_stamps(out: Path) -> Path:
    return session(
        out, extra=lambda w: w.write_depth(np.zeros((60, 80), np.float32), CAMERA_FRAME, T0 + 20_000_000)
    )


@builder
def nan_cx(out: Path) -> Path:
    bad = SimpleNamespace(**{**SMALL.to_dict(), "cx": float("nan"), "d": ()})
    return session(out, intrinsics=bad)


@builder
def zero_quaternion_mount(out: Path) -> Path:
    def extra(w: SessionWriter) -> None:
        tf = {
            "header": {"stamp": {"sec": T0 // 10**9, "nanosec": 0}, "frame_id": "panda_link8"},
            "child_frame_id": CAMERA_FRAME,
            "transform": {
                "translation": {"x": 0.0, "y": 0.0, "z": 0.05},
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0},
            },
        }
        w.write(w.topics["tf_static"], schemas.TF_MESSAGE, {"transforms": [tf]}, T0, latched=True)

    return session(out, mount=False, extra=extra)


@builder
def truncated_to_a_tenth(out: Path) -> Path:
    path = session(out)
    mcap = _mcap(path)
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 10])
    return path


@builder
def flipped_chunk_byte(out: Path) -> Path:
    path = session(out)
    mcap = _mcap(path)
    with mcap.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    c = chunks[len(chunks) // 2]
    data = bytearray(mcap.read_bytes())
    data[c.chunk_start_offset + c.chunk_length // 2] ^= 0x10
    mcap.write_bytes(bytes(data))
    return path


@builder
def garbled_zstd(out: Path) -> Path:
    path = session(out)
    mcap = _mcap(path)
    with mcap.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    c = chunks[len(chunks) // 2]
    data = bytearray(mcap.read_bytes())
    end = c.chunk_start_offset + c.chunk_length
    data[end - 64 : end] = bytes(64)  # the compressed frame's tail zeroed
    mcap.write_bytes(bytes(data))
    return path


@builder
def listed_twice(out: Path) -> Path:
    return _edit_metadata(session(out), lambda m: m.update(relative_file_paths=m["relative_file_paths"] * 2))


@builder
def metadata_paths_not_a_list(out: Path) -> Path:
    return _edit_metadata(session(out), lambda m: m.update(relative_file_paths=5))


@builder
def metadata_storage_a_list(out: Path) -> Path:
    return _edit_metadata(session(out), lambda m: m.update(storage_identifier=["mcap"]))


@builder
def metadata_times_garbage(out: Path) -> Path:
    return _edit_metadata(session(out), lambda m: m.update(starting_time="x", duration=[1], message_count={}))


@builder
def metadata_fifo(out: Path) -> Path:
    path = session(out)
    (path / "metadata.yaml").unlink()
    os.mkfifo(path / "metadata.yaml")
    return path


@builder
def mcap_linked_to_dev_zero(out: Path) -> Path:
    path = session(out)
    mcap = _mcap(path)
    mcap.unlink()
    mcap.symlink_to("/dev/zero")
    return path


@builder
def fifo(out: Path) -> Path:
    path = out / "s.mcap"
    os.mkfifo(path)
    return path


@builder
def plain_file(out: Path) -> Path:
    path = out / "plain"
    path.write_text("a file, not a folder\n")
    return path


def _scene(out: Path, edit: Callable[[dict], None]) -> Path:
    doc = json.loads((Path(__file__).parent / "files" / "scene_ok.json").read_text())
    doc = copy.deepcopy(doc)
    edit(doc)
    path = out / "scene.json"
    path.write_text(json.dumps(doc))
    return path


@builder
def scene_2400_boxes(out: Path) -> Path:
    return _scene(
        out,
        lambda d: d["objects"].extend(
            dict(d["objects"][1], name=f"b{i}", xyz=[5.0 + i, 0, 0]) for i in range(2400)
        ),
    )


@builder
def scene_1200_parts(out: Path) -> Path:
    box = {"shape": "box", "size": [0.01, 0.01, 0.01], "xyz": [0, 0, 0]}
    return _scene(
        out,
        lambda d: d["objects"].extend(
            {"name": f"c{i}", "role": "clutter", "xyz": [5.0 + i, 0, 0], "parts": [box] * 10}
            for i in range(120)
        ),
    )


@builder
def scene_nested_200000(out: Path) -> Path:
    path = out / "scene.json"
    path.write_text("[" * 200_000 + "]" * 200_000)
    return path


@builder
def motion_nested_100000(out: Path) -> Path:
    path = out / "motion.json"
    path.write_text('{"waypoints": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return path


@builder
def kitchen(out: Path) -> Path:
    """The kitchen sample session (a real scene: regions to plan for)."""
    import shutil

    src = Path(__file__).resolve().parents[2] / "sample_sessions" / "kitchen"
    return Path(shutil.copytree(src, out / "kitchen"))


@builder
def robot_file_nested(out: Path) -> Path:
    path = out / "robot.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    return path


@builder
def png_bomb(out: Path) -> Path:
    """A compressedDepth PNG far larger than its CameraInfo says (the case sets a low pixel limit)."""
    path = out / "s"
    with SessionWriter(path) as w:
        w.write_tf_static([("world", CAMERA_FRAME, MOUNT)], T0)
        w.write_camera_info(SMALL, CAMERA_FRAME, T0)
        w.write_depth(np.ones((2100, 2100), np.float32), CAMERA_FRAME, T0, encoding="compressedDepth-16UC1")
    return path


@builder
def scene_mesh_fifo(out: Path) -> Path:
    os.mkfifo(out / "part.ply")
    return _scene(
        out,
        lambda d: d["objects"].append(
            {"name": "blob", "role": "clutter", "shape": "mesh", "path": "part.ply", "xyz": [0.3, 0.4, 0.0]}
        ),
    )


@builder
def mcap_padded_to_20_gib(out: Path) -> Path:
    # A real session's MCAP made 20 GiB by a hole at its end: reading or hashing it would take
    # minutes, so its size is refused first (the hole costs no disk).
    path = session(out / "real")
    padded = out / "padded.mcap"
    padded.write_bytes(_mcap(path).read_bytes())
    os.truncate(padded, 20 << 30)
    return padded


@builder
def camera_on_base_link(out: Path) -> Path:
    # The mount names the robot's base: the joints move, the camera stays where it is.
    return session(
        out, mount=False, extra=lambda w: w.write_tf_static([("panda_link0", CAMERA_FRAME, MOUNT)], T0)
    )


@builder
def tiny_fx(out: Path) -> Path:
    bad = SimpleNamespace(**{**SMALL.to_dict(), "fx": 1e-6, "d": ()})
    return session(out, intrinsics=bad)


@builder
def joints_sharing_a_stamp(out: Path) -> Path:
    # A second, different joint sample at the stamp of the one at 0.2 s.
    return session(out, extra=lambda w: w.write_joints(JOINTS, [0.1] * 7, T0 + 200_000_000))
