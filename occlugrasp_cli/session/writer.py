"""Write sessions as rosbag2 folders in MCAP storage (what ``ros2 bag record -s mcap`` makes).

Used by the simulator's recorder and by the live loop. The folder is written under a temporary
name and renamed into place by :meth:`SessionWriter.close`, so an interrupted recording never
leaves a folder that looks complete. ``/tf_static`` and ``/robot_description`` are marked
transient-local in ``offered_qos_profiles`` (channel metadata and ``metadata.yaml``), as a latched
publisher records them, so ``ros2 bag play`` re-latches them.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from mcap.writer import CompressionType, Writer
from numpy.typing import ArrayLike

from .. import __version__
from ..errors import SessionError
from ..transforms import matrix_to_quat_xyzw
from . import cdr, schemas
from .depth import Intrinsics, camera_info_fields, encode_compressed_depth, encode_image

__all__ = ["DEFAULT_TOPICS", "SessionWriter"]

DEFAULT_TOPICS = {
    "depth": "/camera/camera/depth/image_rect_raw",
    "camera_info": "/camera/camera/depth/camera_info",
    "joints": "/joint_states",
    "tf": "/tf",
    "tf_static": "/tf_static",
    "robot_description": "/robot_description",
}

_FOREVER = {"sec": 9223372036, "nsec": 854775807}


def _qos(transient_local: bool) -> str:
    # rosbag2's YAML form of rclcpp QoS: reliability 1 = reliable, durability 1 = transient local, 2 = volatile.
    profile = {
        "history": 3,
        "depth": 0,
        "reliability": 1,
        "durability": 1 if transient_local else 2,
        "deadline": _FOREVER,
        "lifespan": _FOREVER,
        "liveliness": 1,
        "liveliness_lease_duration": _FOREVER,
        "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([profile], sort_keys=False)


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)}


def _why(err: OSError) -> str:
    """An OSError's reason in words, naming the path at fault when it is not the session's."""
    where = f" ({err.filename})" if err.filename else ""
    return f"{err.strerror or err}{where}"


class SessionWriter:
    """Write a rosbag2 session folder ``out`` (``metadata.yaml`` + ``<name>_0.mcap``, zstd chunks).

    Use as a context manager; on an exception the partial recording is deleted. ``topics``
    overrides entries of :data:`DEFAULT_TOPICS`. Times are integer nanoseconds; each message's
    log time is its stamp.
    """

    def __init__(
        self,
        out: str | Path,
        *,
        topics: dict[str, str] | None = None,
        overwrite: bool = False,
        chunk_size: int = 4 * 1024 * 1024,
    ) -> None:
        self.out = Path(out)
        unknown = set(topics or {}) - set(DEFAULT_TOPICS)
        if unknown:
            raise SessionError(f"unknown topic roles {sorted(unknown)}; valid: {', '.join(DEFAULT_TOPICS)}")
        self.topics = {**DEFAULT_TOPICS, **(topics or {})}
        if self.out.exists() and not overwrite:
            raise SessionError(f"{self.out} already exists; choose another folder or overwrite it")
        self._overwrite = overwrite
        self._file_name = f"{self.out.name}_0.mcap"
        up = self.out.parent
        while not up.exists() and up != up.parent:
            up = up.parent
        if up.exists() and not up.is_dir():
            raise SessionError(f"can't write the session {self.out}: {up} is a file, not a folder")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.tmp-", dir=self.out.parent))
        except OSError as err:
            raise SessionError(
                f"can't write the session {self.out}: {_why(err)}; choose a folder you can write"
            ) from err
        try:
            umask = os.umask(0)
            os.umask(umask)
            self._tmp.chmod(0o777 & ~umask)  # mkdtemp makes it owner-only; a session is a normal folder
            self._fh = (self._tmp / self._file_name).open("wb")
        except OSError as err:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise SessionError(f"can't write the session {self.out}: {_why(err)}") from err
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"occlugrasp {__version__}")
        self._schemas: dict[str, tuple[int, cdr.Encoder]] = {}
        self._channels: dict[str, int] = {}
        self._counts: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._qos: dict[str, str] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._closed = False

    # -- low level ---------------------------------------------------------------------

    def write(
        self, topic: str, type_name: str, message: dict[str, Any], stamp_ns: int, *, latched: bool = False
    ) -> None:
        """Serialize ``message`` (a dict of the ROS 2 fields) as ``type_name`` on ``topic``."""
        if self._closed:
            raise SessionError("the session writer is closed")
        if type_name not in self._schemas:
            text = schemas.schema_text(type_name)
            sid = self._writer.register_schema(type_name, "ros2msg", text.encode())
            self._schemas[type_name] = (sid, cdr.encoder(type_name, text))
        sid, encode = self._schemas[type_name]
        if topic not in self._channels:
            qos = _qos(latched)
            self._channels[topic] = self._writer.register_channel(
                topic, "cdr", sid, metadata={"offered_qos_profiles": qos}
            )
            self._counts[topic], self._types[topic], self._qos[topic] = 0, type_name, qos
        elif self._types[topic] != type_name:
            raise SessionError(f"topic {topic} already carries {self._types[topic]}, not {type_name}")
        stamp_ns = int(stamp_ns)
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=stamp_ns,
            publish_time=stamp_ns,
            sequence=self._counts[topic],
            data=encode(message),
        )
        self._counts[topic] += 1
        self._start = stamp_ns if self._start is None else min(self._start, stamp_ns)
        self._end = stamp_ns if self._end is None else max(self._end, stamp_ns)

    # -- typed helpers -----------------------------------------------------------------

    def write_robot_description(self, urdf: str, stamp_ns: int) -> None:
        self.write(self.topics["robot_description"], schemas.STRING, {"data": urdf}, stamp_ns, latched=True)

    @staticmethod
    def _transform(parent: str, child: str, T: ArrayLike, stamp_ns: int) -> dict[str, Any]:
        T = np.asarray(T, dtype=float)
        q = matrix_to_quat_xyzw(T[:3, :3])
        return {
            "header": {"stamp": _time(stamp_ns), "frame_id": parent},
            "child_frame_id": child,
            "transform": {
                "translation": dict(zip("xyz", T[:3, 3].tolist(), strict=True)),
                "rotation": dict(zip("xyzw", q.tolist(), strict=True)),
            },
        }

    def write_tf_static(self, transforms: Sequence[tuple[str, str, ArrayLike]], stamp_ns: int) -> None:
        """``transforms``: (parent, child, T_parent_child (4, 4)) tuples, written once, latched."""
        msg = {"transforms": [self._transform(p, c, T, stamp_ns) for p, c, T in transforms]}
        self.write(self.topics["tf_static"], schemas.TF_MESSAGE, msg, stamp_ns, latched=True)

    def write_tf(self, transforms: Sequence[tuple[str, str, ArrayLike]], stamp_ns: int) -> None:
        msg = {"transforms": [self._transform(p, c, T, stamp_ns) for p, c, T in transforms]}
        self.write(self.topics["tf"], schemas.TF_MESSAGE, msg, stamp_ns)

    def write_camera_info(self, intrinsics: Intrinsics, frame_id: str, stamp_ns: int) -> None:
        header = {"stamp": _time(stamp_ns), "frame_id": frame_id}
        msg = {"header": header, **camera_info_fields(intrinsics)}
        self.write(self.topics["camera_info"], schemas.CAMERA_INFO, msg, stamp_ns)

    def write_depth(self, depth_m: ArrayLike, frame_id: str, stamp_ns: int, encoding: str = "16UC1") -> None:
        """(H, W) depth [m], 0/NaN = no return, as ``encoding`` 16UC1, 32FC1 or compressedDepth-16UC1."""
        depth = np.asarray(depth_m, dtype=np.float32)
        header = {"stamp": _time(stamp_ns), "frame_id": frame_id}
        if encoding.startswith("compressedDepth"):
            inner = encoding.partition("-")[2] or "16UC1"
            fmt, data = encode_compressed_depth(depth, inner)
            topic = self.topics["depth"] + "/compressedDepth"
            self.write(
                topic, schemas.COMPRESSED_IMAGE, {"header": header, "format": fmt, "data": data}, stamp_ns
            )
            return
        step, data = encode_image(depth, encoding)
        h, w = depth.shape
        msg = {
            "header": header,
            "height": h,
            "width": w,
            "encoding": encoding,
            "is_bigendian": 0,
            "step": step,
            "data": data,
        }
        self.write(self.topics["depth"], schemas.IMAGE, msg, stamp_ns)

    def write_joints(
        self, names: Sequence[str], positions: ArrayLike, stamp_ns: int, velocities: ArrayLike | None = None
    ) -> None:
        msg = {
            "header": {"stamp": _time(stamp_ns), "frame_id": ""},
            "name": list(names),
            "position": np.asarray(positions, dtype=float).tolist(),
            "velocity": [] if velocities is None else np.asarray(velocities, dtype=float).tolist(),
            "effort": [],
        }
        self.write(self.topics["joints"], schemas.JOINT_STATE, msg, stamp_ns)

    def add_file(self, name: str, data: bytes | str) -> None:
        """Put a file beside the recording (e.g. the simulator's ground truth); moved into place with it."""
        if "/" in name or name in ("metadata.yaml", self._file_name) or name.startswith("."):
            raise SessionError(f"can't add a file named {name!r} to a session folder")
        target = self._tmp / name
        if isinstance(data, str):
            target.write_text(data)
        else:
            target.write_bytes(data)

    @property
    def staging_dir(self) -> Path:
        """The folder being written (renamed to ``out`` by :meth:`close`)."""
        return self._tmp

    # -- finishing ---------------------------------------------------------------------

    def _metadata(self) -> dict[str, Any]:
        start = self._start or 0
        duration = (self._end or 0) - start
        total = sum(self._counts.values())
        return {
            "rosbag2_bagfile_information": {
                "version": 8,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": total,
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": topic,
                            "type": self._types[topic],
                            "serialization_format": "cdr",
                            "offered_qos_profiles": self._qos[topic],
                            "type_description_hash": "",
                        },
                        "message_count": self._counts[topic],
                    }
                    for topic in self._channels
                ],
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self._file_name],
                "files": [
                    {
                        "path": self._file_name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": total,
                    }
                ],
                "custom_data": {"recorder": f"occlugrasp {__version__}"},
                "ros_distro": "occlugrasp",
            }
        }

    def close(self) -> Path:
        """Finish the MCAP file, write ``metadata.yaml`` and move the folder into place."""
        if self._closed:
            return self.out
        self._writer.finish()
        self._fh.close()
        (self._tmp / "metadata.yaml").write_text(yaml.safe_dump(self._metadata(), sort_keys=False))
        self._closed = True
        if self.out.exists():
            if not self._overwrite:
                shutil.rmtree(self._tmp, ignore_errors=True)
                raise SessionError(f"{self.out} appeared while recording; nothing written")
            old = self.out.with_name(f".{self.out.name}.old-{self._tmp.name[-8:]}")
            self.out.rename(old)
            self._tmp.rename(self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            self._tmp.rename(self.out)
        return self.out

    def abort(self) -> None:
        """Drop the recording: nothing is left on disk."""
        if not self._closed:
            self._closed = True
            self._fh.close()
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            try:
                self.close()
            except OSError as err:  # a full disk, a folder removed under us
                self.abort()
                raise SessionError(
                    f"can't write the session {self.out}: {_why(err)}; nothing was kept"
                ) from err
        else:
            self.abort()
            if isinstance(exc, OSError):
                raise SessionError(
                    f"can't write the session {self.out}: {_why(exc)}; nothing was kept"
                ) from exc
