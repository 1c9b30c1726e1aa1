"""Frame checks made from the depth headers: image size against the CameraInfo, stamps out of order."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from occlugrasp_cli.errors import SessionError
from occlugrasp_cli.session import SessionWriter, open_session
from occlugrasp_cli.session.frame_checks import cdr_image_size

from ..conftest import CAMERA_FRAME, MOUNT, SMALL
from ..corpus.make import T0, session


def _intrinsics(**change: object) -> SimpleNamespace:
    return SimpleNamespace(**{**SMALL.to_dict(), "d": (), **change})


@pytest.mark.parametrize(("w", "h"), [(640, 480), (80, 61), (60, 80)])
def test_info_warns_when_camera_info_size_differs_from_the_images(tmp_path: Path, w: int, h: int) -> None:
    path = session(tmp_path, intrinsics=_intrinsics(width=w, height=h))
    desc = open_session(path).describe()
    said = [x for x in desc["warnings"] if "not the size" in x]
    assert said and f"{w}×{h}" in said[0] and "5 of 80×60" in said[0]
    assert desc["depth"]["frames"] == 5


def test_fuse_still_refuses_the_mismatched_frames(tmp_path: Path) -> None:
    path = session(tmp_path, intrinsics=_intrinsics(width=160, height=120))
    with pytest.raises(SessionError, match=r"is 80×60 but .* says 160×120"):
        next(open_session(path).frames())


def test_matching_sizes_and_ordered_stamps_say_nothing(tmp_path: Path) -> None:
    desc = open_session(session(tmp_path)).describe()
    assert not [x for x in desc["warnings"] if "not the size" in x or "out of order" in x]


def test_depth_stamps_out_of_order_are_warned(tmp_path: Path) -> None:
    path = tmp_path / "s"
    with SessionWriter(path) as w:
        w.write_tf_static([("world", CAMERA_FRAME, MOUNT)], T0)
        for t in (0.0, 0.3, 0.1, 0.4, 0.2):
            stamp = T0 + int(t * 1e9)
            w.write_camera_info(SMALL, CAMERA_FRAME, stamp)
            w.write_depth(np.ones((60, 80), np.float32), CAMERA_FRAME, stamp)
    desc = open_session(path).describe()
    said = [x for x in desc["warnings"] if "out of order" in x]
    assert said and said[0].startswith("2 depth frame(s)")
    assert desc["depth"]["frames"] == 5


def test_image_size_of_a_short_message_is_none() -> None:
    assert cdr_image_size(b"\x00\x01\x00\x00") is None


def test_joint_samples_stored_out_of_stamp_order_are_warned(make_session) -> None:
    names = [f"panda_joint{i}" for i in range(1, 8)]

    def extra(w: SessionWriter) -> None:
        for t in (0.31, 0.11, 0.21):  # after the regular samples, stamped back in time
            w.write_joints(names, [0.0] * 7, 1_700_000_000_000_000_000 + int(t * 1e9))

    session = open_session(make_session(extra=extra).path)
    said = [w for w in session.warnings if "sample(s) on /joint_states are stamped earlier" in w]
    assert said and said[0].startswith("2 sample(s)"), session.warnings


def test_lens_distortion_that_is_not_undone_is_warned(tmp_path: Path) -> None:
    path = session(tmp_path, intrinsics=_intrinsics(distortion_model="equidistant", d=(0.2, 0.01, 0.0, 0.0)))
    said = [w for w in open_session(path).warnings if "lens distortion" in w]
    assert said and "equidistant" in said[0] and "does not undistort" in said[0]
    assert not [w for w in open_session(session(tmp_path / "z")).warnings if "lens distortion" in w]
