"""Checks of a recording's depth frames made from their headers alone (no pixels decoded): image
sizes against the CameraInfo, stamps out of order."""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .depth import Intrinsics

__all__ = ["cdr_image_size", "frame_warnings", "out_of_order"]


def cdr_image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) of a CDR ``sensor_msgs/Image`` from its leading fields; None if it can't be read."""
    try:
        end = "<" if data[1] & 1 else ">"
        (n,) = struct.unpack_from(end + "I", data, 12)
        at = 16 + n
        at += -(at - 4) % 4  # CDR aligns to 4 from the end of the encapsulation header
        height, width = struct.unpack_from(end + "II", data, at)
    except (struct.error, IndexError):
        return None
    return int(width), int(height)


def frame_warnings(
    stamps_ns: NDArray[np.int64],
    sizes: Counter[tuple[int, int]],
    intrinsics: Sequence[tuple[int, Intrinsics]],
    depth_topic: str,
    camera_info_topic: str,
) -> list[str]:
    """What is wrong with the depth frames as a whole, one line each: frames stamped before the
    frame stored before them, lens distortion that is not undone, and image sizes that none of the
    CameraInfo messages describe."""
    out = [
        w
        for w in (
            out_of_order(
                stamps_ns,
                f"depth frame(s) on {depth_topic}",
                "posed at its own stamp and fused in storage order",
            ),
        )
        if w
    ]
    distorted = sorted({i.distortion_model or "?" for _, i in intrinsics if any(abs(v) > 1e-12 for v in i.d)})
    if distorted:
        out.append(
            f"{camera_info_topic} gives lens distortion ({', '.join(distorted)}, nonzero coefficients): "
            "occlugrasp takes the depth images as rectified and does not undistort them"
        )
    known = {(intr.width, intr.height) for _, intr in intrinsics}
    odd = {size: n for size, n in sizes.items() if size not in known}
    if odd:
        said = ", ".join(f"{w}×{h}" for w, h in sorted(known))
        seen = ", ".join(f"{n} of {w}×{h}" for (w, h), n in sorted(odd.items()))
        out.append(
            f"depth images on {depth_topic} ({seen}) are not the size {camera_info_topic} gives "
            f"({said}): those frames can't be fused with these intrinsics"
        )
    return out


def out_of_order(stamps_ns: NDArray[np.int64], what: str, how: str) -> str | None:
    """A warning when some of ``stamps_ns`` (in storage order) are earlier than the one before."""
    back = int(np.count_nonzero(np.diff(stamps_ns) < 0)) if len(stamps_ns) > 1 else 0
    if not back:
        return None
    return f"{back} {what} are stamped earlier than the one stored before them (out of order): each is {how}"
