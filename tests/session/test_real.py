"""The real handheld-Kinect recording (rosbags-written, poses on /tf, no joints)."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.session import open_session
from occlugrasp_cli.session.bag import open_bag
from occlugrasp_cli.session.tf import TransformBuffer

from ..conftest import REAL_SESSION

pytestmark = pytest.mark.skipif(
    not REAL_SESSION.exists(), reason="../shared/data/real is not beside the checkout"
)


def test_every_frame_of_the_real_recording_gets_its_tf_pose() -> None:
    session = open_session(REAL_SESSION)
    assert session.pose_source == "tf"
    assert session.world_frame == "world"
    assert session.camera_frame == "camera_depth_optical_frame"
    assert session.poses.valid.all() and len(session.poses.valid) == 5
    # Independently: the /tf message at each stamp, read straight from the bag.
    bag = open_bag(REAL_SESSION)
    expected = {}
    for _, msg in bag.messages(["/tf"]):
        tf = TransformBuffer()
        tf.add_message(msg, static=False)
        stamp = msg.transforms[0].header.stamp
        stamp_ns = stamp.sec * 10**9 + stamp.nanosec
        expected[stamp_ns] = tf.lookup("world", "camera_depth_optical_frame", stamp_ns, 0)
    frames = list(session.frames())
    assert len(frames) == 5
    for f in frames:
        np.testing.assert_allclose(f.T_world_camera, expected[f.stamp_ns], atol=1e-12)
        assert f.joints is None
        valid = f.depth[f.depth > 0]
        # A room seen by a Kinect: returns from about 1.3 m to 7.8 m, 0 where there was none.
        assert valid.size > 0.5 * f.depth.size
        assert valid.min() > 1.0 and valid.max() < 8.5
    assert session.intrinsics.fx == pytest.approx(570.342205)


def test_info_describes_the_real_recording() -> None:
    d = open_session(REAL_SESSION).describe()
    assert d["depth"]["topic"] == "/camera/depth/image_rect_raw"
    assert d["depth"]["encoding"] == "16UC1"
    assert d["depth"]["frames"] == 5 and d["depth"]["rate_hz"] == pytest.approx(10.0)
    assert d["poses"] == {"frames": 5, "posed": 5, "skipped": {}, "tolerance_ms": 20.0}
    assert d["robot"] is None and d["joints"] is None
    lo, hi = d["depth"]["range_m"]
    assert 1.0 < lo < hi < 8.5
