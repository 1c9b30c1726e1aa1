"""Depth images: decoding ``sensor_msgs`` Image / compressedDepth to metres, and camera intrinsics.

Decoded depth is ``(H, W) float32`` in metres with **0 meaning no return** (the recorded 0, NaN
and inf all become 0), which is what TSDF integration expects: a pixel without a return carves
nothing.
"""

from __future__ import annotations

import io
import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import OcclugraspError, SessionError

__all__ = [
    "IMAGE_ENCODINGS",
    "MAX_FOV_DEG",
    "SUPPORTED_DEPTH",
    "Intrinsics",
    "camera_info_fields",
    "compressed_depth_format",
    "decode_compressed_depth",
    "decode_image",
    "encode_compressed_depth",
    "encode_image",
]

MAX_FOV_DEG = 179.0  # [deg] a wider field of view is no pinhole camera: a focal length not in pixels
# encoding -> (numpy dtype, scale to metres)
IMAGE_ENCODINGS: dict[str, tuple[str, float]] = {
    "16UC1": ("u2", 1e-3),
    "mono16": ("u2", 1e-3),
    "32FC1": ("f4", 1.0),
}
SUPPORTED_DEPTH = (
    "sensor_msgs/msg/Image with encoding 16UC1 (mm) or 32FC1 (m), "
    "or sensor_msgs/msg/CompressedImage in compressedDepth png format"
)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera: image size [px], focal lengths and centre [px].

    ``distortion_model`` and ``d`` are kept from CameraInfo for reference; depth images are
    assumed rectified (``image_rect_raw``), as depth cameras publish them.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = ""
    d: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for size in ("width", "height"):
            checks.integer(getattr(self, size), f"camera intrinsics {size}", SessionError, ge=1)
        for k in ("fx", "fy", "cx", "cy"):
            checks.number(getattr(self, k), f"camera intrinsics {k}", SessionError, unit="px")
        for focal, size in (("fx", "width"), ("fy", "height")):
            f = checks.number(
                getattr(self, focal), f"camera intrinsics {focal}", SessionError, ge=1, unit="px"
            )
            fov = math.degrees(2.0 * math.atan(getattr(self, size) / (2.0 * f)))
            if fov > MAX_FOV_DEG:
                raise SessionError(
                    f"camera intrinsics {focal}={f:g} px over a {size} of {getattr(self, size)} px is a field of "
                    f"view of {fov:.2f}°; a pinhole camera sees less than {MAX_FOV_DEG:g}° (is k in pixels?)"
                )

    @property
    def K(self) -> NDArray[np.float64]:
        """Camera matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_camera_info(cls, msg: Any) -> Intrinsics:
        k = list(msg.k)
        if len(k) != 9 or k[0] == 0:
            raise SessionError("a CameraInfo message has no camera matrix k (all zeros: uncalibrated camera)")
        return cls(
            int(msg.width),
            int(msg.height),
            float(k[0]),
            float(k[4]),
            float(k[2]),
            float(k[5]),
            str(msg.distortion_model),
            tuple(float(x) for x in msg.d),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion_model": self.distortion_model,
            "d": list(self.d),
        }


def camera_info_fields(intrinsics: Intrinsics) -> dict[str, Any]:
    """The fields of a ``sensor_msgs/CameraInfo`` of a rectified pinhole camera, all but ``header``."""
    i = intrinsics
    return {
        "height": i.height,
        "width": i.width,
        "distortion_model": i.distortion_model or "plumb_bob",
        "d": list(i.d) or [0.0] * 5,
        "k": [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def _clean(depth_m: NDArray[np.floating]) -> NDArray[np.float32]:
    out = np.asarray(depth_m, dtype=np.float32)
    bad = ~np.isfinite(out) | (out <= 0)
    if bad.any():
        out = out.copy() if not out.flags.writeable else out
        out[bad] = 0.0
    return out


def decode_image(msg: Any, topic: str = "") -> NDArray[np.float32]:
    """``sensor_msgs/msg/Image`` (16UC1 / mono16 in mm, 32FC1 in m) → (H, W) float32 [m], 0 = no return."""
    enc = str(msg.encoding)
    if enc not in IMAGE_ENCODINGS:
        where = f" on {topic}" if topic else ""
        raise SessionError(
            f"unsupported depth encoding '{enc}'{where}; supported: {', '.join(IMAGE_ENCODINGS)} "
            "(Image) and compressedDepth png (CompressedImage)"
        )
    kind, scale = IMAGE_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = int(kind[1])
    data = bytes(msg.data)
    if step < w * itemsize or len(data) < step * h:
        raise SessionError(
            f"a depth image{' on ' + topic if topic else ''} holds {len(data)} bytes, "
            f"too few for {w}×{h} {enc} with step {step}"
        )
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    # Rows may be padded: view the buffer with the recorded step.
    rows = np.frombuffer(data, dtype=np.uint8, count=step * h).reshape(h, step)[:, : w * itemsize]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    if kind == "u2":
        return arr.astype(np.float32) * np.float32(scale)
    return _clean(arr.astype(np.float32))


def encode_image(depth_m: NDArray[np.floating], encoding: str = "16UC1") -> tuple[int, bytes]:
    """(H, W) depth [m], 0 or NaN = no return → (step, data) for an Image of ``encoding``."""
    depth = _clean(depth_m)
    w = depth.shape[1]
    if encoding in ("16UC1", "mono16"):
        mm = np.rint(depth * 1000.0)
        mm[(mm > 65535)] = 0  # beyond what 16 bits hold: no return rather than a wrong range
        return w * 2, mm.astype("<u2").tobytes()
    if encoding == "32FC1":
        return w * 4, depth.astype("<f4").tobytes()
    raise SessionError(f"unsupported depth encoding '{encoding}'; supported: {', '.join(IMAGE_ENCODINGS)}")


_CONFIG_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport ConfigHeader


def compressed_depth_format(fmt: str) -> tuple[str, str] | None:
    """(encoding, codec) of a CompressedImage ``format`` string, or None when it isn't compressedDepth.

    image_transport writes e.g. ``"16UC1; compressedDepth png"`` (older releases omit ``png``).
    """
    if "compresseddepth" not in fmt.lower():
        return None
    encoding = fmt.split(";")[0].strip()
    tail = fmt.lower().split("compresseddepth", 1)[1].strip()
    return encoding, tail or "png"


def decode_compressed_depth(msg: Any, topic: str = "") -> NDArray[np.float32]:
    """``CompressedImage`` in compressedDepth format → (H, W) float32 [m], 0 = no return."""
    from PIL import Image as PILImage

    parsed = compressed_depth_format(str(msg.format))
    where = f" on {topic}" if topic else ""
    if parsed is None:
        raise SessionError(
            f"compressed image format '{msg.format}'{where} is not depth; supported: {SUPPORTED_DEPTH}"
        )
    encoding, codec = parsed
    if codec != "png":
        raise SessionError(f"compressedDepth codec '{codec}'{where} is not supported; supported: png")
    if encoding not in ("16UC1", "32FC1"):
        raise SessionError(
            f"compressedDepth encoding '{encoding}'{where} is not supported; supported: 16UC1, 32FC1"
        )
    data = bytes(msg.data)
    if len(data) <= _CONFIG_HEADER.size:
        raise SessionError(f"a compressedDepth image{where} is empty")
    _, quant_a, quant_b = _CONFIG_HEADER.unpack_from(data)
    try:
        png = PILImage.open(io.BytesIO(data[_CONFIG_HEADER.size :]))
        # The header is read lazily: refuse a giant image (a PNG bomb) before it is inflated.
        from ..limits import CAMERA_PIXELS

        CAMERA_PIXELS.check(
            png.size[0] * png.size[1],
            f"a compressedDepth image{where} of {png.size[0]}×{png.size[1]}",
            hint="record a smaller image",
        )
        arr = np.asarray(png, dtype=np.uint16)
    except OcclugraspError:
        raise
    except Exception as err:
        raise SessionError(f"a compressedDepth image{where} is not a valid PNG: {err}") from err
    if encoding == "16UC1":
        return arr.astype(np.float32) * np.float32(1e-3)
    # 32FC1 is stored as quantized inverse depth: v = A / z + B, 0 = no return.
    v = arr.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(arr > 0, quant_a / (v - quant_b), 0.0)
    return _clean(z)


def encode_compressed_depth(
    depth_m: NDArray[np.floating],
    encoding: str = "16UC1",
    depth_max: float = 10.0,
    quantization: float = 100.0,
) -> tuple[str, bytes]:
    """(H, W) depth [m] → (format, data) of a compressedDepth ``CompressedImage``, as image_transport writes."""
    from PIL import Image as PILImage

    depth = _clean(depth_m)
    if encoding == "16UC1":
        arr = np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)
        header = _CONFIG_HEADER.pack(0, 0.0, 0.0)
    elif encoding == "32FC1":
        quant_a = quantization * (quantization + 1.0)
        quant_b = 1.0 - quant_a / depth_max
        valid = (depth > 0) & (depth < depth_max)
        inv = np.zeros(depth.shape, dtype=np.float64)
        inv[valid] = quant_a / depth[valid] + quant_b
        arr = np.clip(np.rint(inv), 0, 65535).astype(np.uint16)
        header = _CONFIG_HEADER.pack(0, quant_a, quant_b)
    else:
        raise SessionError(f"compressedDepth encoding '{encoding}' is not supported; supported: 16UC1, 32FC1")
    buf = io.BytesIO()
    PILImage.fromarray(arr).save(buf, format="PNG")
    return f"{encoding}; compressedDepth png", header + buf.getvalue()
