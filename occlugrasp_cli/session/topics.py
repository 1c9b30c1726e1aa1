"""Which topics of a recording hold the depth images and their intrinsics, found by message type.

The depth topic is an Image or compressedDepth topic with a depth encoding (one named ``depth``
preferred, ``aligned`` avoided); its intrinsics are the CameraInfo topic of the same frame id,
one beside it preferred.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, NamedTuple

from ..errors import SessionError
from . import schemas
from .bag import Bag, RawMessage
from .depth import IMAGE_ENCODINGS, SUPPORTED_DEPTH, compressed_depth_format

__all__ = ["DepthTopic", "cdr_header", "find_camera_info", "find_depth", "require_topic"]

_COMPRESSED_DEPTH_ENCODINGS = ("16UC1", "32FC1")
# How a depth candidate's topic name ranks it: "depth" in the name is what matters, "aligned"
# (depth registered to the colour camera, its holes filled) is avoided, uncompressed preferred.
_NAMED_DEPTH, _ALIGNED, _UNCOMPRESSED = 2.0, -1.0, 0.5


class DepthTopic(NamedTuple):
    """The chosen depth topic: its ``topic``, message ``type``, ``encoding`` (or compressed format),
    the ``camera_frame`` of its first message, and the ``others`` that would also do, best first."""

    topic: str
    type: str
    encoding: str
    camera_frame: str
    others: list[str]


def cdr_header(data: bytes) -> tuple[int, str]:
    """(stamp_ns, frame_id) from the leading std_msgs/Header of a CDR message, without decoding the rest."""
    end = "<" if data[1] & 1 else ">"
    sec, nsec, n = struct.unpack_from(end + "iII", data, 4)
    frame_id = data[16 : 16 + max(n - 1, 0)].decode(errors="replace")
    return sec * 1_000_000_000 + nsec, frame_id


def _parent_ns(topic: str) -> str:
    topic = topic.removesuffix("/compressedDepth").removesuffix("/compressed")
    return topic.rsplit("/", 1)[0]


def _first(bag: Bag, topics: list[str]) -> dict[str, tuple[RawMessage, Any]]:
    """The first intact message of each topic (a topic without one is left out)."""
    out: dict[str, tuple[RawMessage, Any]] = {}
    for raw, msg in bag.messages(topics):
        out.setdefault(raw.topic, (raw, msg))
        if len(out) == len(topics):
            break
    return out


def require_topic(topic: str | None, what: str, type_name: str, of_type: Sequence[str]) -> None:
    """Refuse a ``topic`` named by an option that is not one of ``of_type``, the recording's ``type_name`` topics."""
    if topic is not None and topic not in of_type:
        short = type_name.rsplit("/", 1)[-1]
        raise SessionError(
            f"{what} topic {topic} is not a {type_name} topic of the recording; "
            f"{short} topics: {', '.join(of_type) or 'none'}"
        )


def _depth_format(bag: Bag, topic: str, msg: Any) -> tuple[bool, str, str]:
    """(usable as depth, the encoding or format, how to name it) of a depth candidate's first message."""
    if bag.topics[topic].type == schemas.IMAGE:
        fmt = str(msg.encoding)
        return fmt in IMAGE_ENCODINGS, fmt, f"encoding {fmt}"
    fmt = str(msg.format)
    parsed = compressed_depth_format(fmt)
    ok = parsed is not None and parsed[1] == "png" and parsed[0] in _COMPRESSED_DEPTH_ENCODINGS
    return ok, fmt, f"format '{fmt}'"


def _image_topics(bag: Bag, depth_topic: str | None) -> list[str]:
    """The image topics that may hold depth: the one named, else all of them."""
    images = bag.topics_of_type(schemas.IMAGE, schemas.COMPRESSED_IMAGE)
    if depth_topic is not None:
        if depth_topic not in bag.topics:
            raise SessionError(
                f"depth topic {depth_topic} is not in the recording; image topics: {', '.join(images) or 'none'}"
            )
        if depth_topic not in images:
            raise SessionError(
                f"topic {depth_topic} is {bag.topics[depth_topic].type}, not an image; supported: {SUPPORTED_DEPTH}"
            )
        images = [depth_topic]
    if not images:
        raise SessionError(
            "no depth topic: the recording has no sensor_msgs/msg/Image or CompressedImage topic "
            f"(topics: {', '.join(bag.topics) or 'none'}); supported: {SUPPORTED_DEPTH}"
        )
    return images


def find_depth(bag: Bag, depth_topic: str | None) -> DepthTopic:
    """The depth topic: ``depth_topic`` if named (and usable), else the best image topic with depth."""
    images = _image_topics(bag, depth_topic)
    first = _first(bag, images)
    candidates: list[tuple[float, str, str]] = []
    rejected: list[str] = []
    for topic in images:
        if topic not in first:
            rejected.append(f"{topic} has no intact message")
            continue
        ok, fmt, label = _depth_format(bag, topic, first[topic][1])
        if not ok:
            rejected.append(f"{topic} has {label}")
            continue
        score = (
            _NAMED_DEPTH * ("depth" in topic)
            + _ALIGNED * ("aligned" in topic)
            + _UNCOMPRESSED * ("compressed" not in topic)
        )
        candidates.append((score, topic, fmt))
    if not candidates:
        raise SessionError(f"no depth topic: {'; '.join(rejected)}; supported: {SUPPORTED_DEPTH}")
    candidates.sort(key=lambda c: (-c[0], c[1]))
    _, topic, encoding = candidates[0]
    _, msg = first[topic]
    return DepthTopic(
        topic=topic,
        type=bag.topics[topic].type,
        encoding=encoding,
        camera_frame=str(msg.header.frame_id).lstrip("/"),
        others=[c[1] for c in candidates[1:]],
    )


def find_camera_info(bag: Bag, camera_info_topic: str | None, depth: DepthTopic) -> str:
    """The CameraInfo topic of ``depth``: the one named, else one of its frame (beside it preferred)."""
    infos = bag.topics_of_type(schemas.CAMERA_INFO)
    require_topic(camera_info_topic, "camera info", schemas.CAMERA_INFO, infos)
    if camera_info_topic is not None:
        infos = [camera_info_topic]
    if not infos:
        raise SessionError(
            f"no sensor_msgs/msg/CameraInfo topic: the intrinsics of {depth.topic} are needed "
            "(record its camera_info topic too)"
        )
    first = _first(bag, infos)  # read for the named topic too: a message that does not decode is said here
    if camera_info_topic is not None:
        return camera_info_topic
    frames = {t: str(m.header.frame_id).lstrip("/") for t, (_, m) in first.items()}
    same_frame = [t for t in infos if frames.get(t) == depth.camera_frame]
    sibling = [t for t in infos if _parent_ns(t) == _parent_ns(depth.topic)]
    ranked = sorted(same_frame, key=lambda t: (t not in sibling, t))
    if not ranked:
        listing = ", ".join(f"{t} ({frames.get(t, '?')})" for t in infos)
        raise SessionError(
            f"no CameraInfo for the depth frame '{depth.camera_frame}' of {depth.topic}; "
            f"CameraInfo topics and their frames: {listing}; name one with --camera-info-topic"
        )
    return ranked[0]
