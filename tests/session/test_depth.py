from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from occlugrasp_cli.errors import SessionError
from occlugrasp_cli.session.depth import Intrinsics, decode_compressed_depth, decode_image


def image(arr: np.ndarray, encoding: str, big: bool = False, pad: int = 0) -> SimpleNamespace:
    h, w = arr.shape
    dt = arr.dtype.newbyteorder(">" if big else "<")
    rows = arr.astype(dt).view(np.uint8).reshape(h, -1)
    rows = np.hstack([rows, np.zeros((h, pad), np.uint8)])
    return SimpleNamespace(
        encoding=encoding, height=h, width=w, step=rows.shape[1], is_bigendian=int(big), data=rows.tobytes()
    )


@pytest.mark.parametrize("big", [False, True])
@pytest.mark.parametrize("pad", [0, 6])
def test_16uc1_millimetres(big: bool, pad: int) -> None:
    mm = np.array([[0, 1000, 65535], [1, 2500, 400]], dtype=np.uint16)
    out = decode_image(image(mm, "16UC1", big, pad))
    np.testing.assert_allclose(out, mm / 1000.0, rtol=1e-6)
    assert out.dtype == np.float32 and out[0, 0] == 0


def test_32fc1_metres_with_nan_and_inf_as_no_return() -> None:
    m = np.array([[np.nan, 1.25, np.inf], [-1.0, 0.0, 3.5]], dtype=np.float32)
    out = decode_image(image(m, "32FC1"))
    np.testing.assert_array_equal(out, [[0, 1.25, 0], [0, 0, 3.5]])


def test_unsupported_encoding_names_the_supported_ones() -> None:
    with pytest.raises(SessionError, match=r"rgb8.*16UC1.*32FC1"):
        decode_image(image(np.zeros((2, 2), np.uint16), "rgb8"))


def test_short_buffer_is_an_error() -> None:
    msg = image(np.zeros((2, 2), np.uint16), "16UC1")
    msg.data = msg.data[:-1]
    with pytest.raises(SessionError, match="too few"):
        decode_image(msg)


def test_compressed_depth_rejects_other_codecs_and_formats() -> None:
    with pytest.raises(SessionError, match="not depth"):
        decode_compressed_depth(SimpleNamespace(format="jpeg", data=b""))
    with pytest.raises(SessionError, match=r"rvl.*png"):
        decode_compressed_depth(SimpleNamespace(format="16UC1; compressedDepth rvl", data=b"x" * 20))


def test_intrinsics_validate() -> None:
    with pytest.raises(SessionError):
        Intrinsics(0, 10, 1, 1, 0, 0)
    with pytest.raises(SessionError):
        Intrinsics(10, 10, 0, 1, 0, 0)
    K = Intrinsics(10, 8, 5.0, 6.0, 4.5, 3.5).K
    np.testing.assert_array_equal(K, [[5, 0, 4.5], [0, 6, 3.5], [0, 0, 1]])


def test_implausible_intrinsics_are_refused() -> None:
    with pytest.raises(
        SessionError, match=r"camera intrinsics fx must be a finite number >= 1 \[px\], got 1e-06"
    ):
        Intrinsics(640, 480, 1e-6, 525.0, 319.5, 239.5)
    with pytest.raises(SessionError, match=r"fx=2 px over a width of 640 px is a field of view of 179\.28°"):
        Intrinsics(640, 480, 2.0, 525.0, 319.5, 239.5)
    Intrinsics(640, 480, 3.0, 3.0, 319.5, 239.5)  # 178.9°: wide, but a camera's
