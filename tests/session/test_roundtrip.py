"""SessionWriter → open_session round trips, with every depth encoding we write."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from occlugrasp_cli.session import open_session
from occlugrasp_cli.transforms import interpolate_transforms


@pytest.mark.parametrize(
    ("encoding", "atol"),
    [
        ("16UC1", 0.5e-3 + 1e-6),
        ("32FC1", 1e-6),
        ("compressedDepth-16UC1", 0.5e-3 + 1e-6),
        ("compressedDepth-32FC1", 2e-3),
    ],
)
def test_frames_round_trip(make_session, encoding: str, atol: float) -> None:
    truth = make_session(encoding=encoding)
    session = open_session(truth.path)
    frames = list(session.frames())
    assert len(frames) == len(truth.depths)
    for k, frame in enumerate(frames):
        assert frame.stamp_ns == truth.stamps_ns[k]
        assert frame.depth.dtype == np.float32
        assert frame.depth.shape == (60, 80)
        np.testing.assert_allclose(frame.depth, truth.depths[k], atol=atol)
        np.testing.assert_allclose(frame.T_world_camera, truth.T_world_camera[k], atol=1e-9)
        assert frame.joints is not None and frame.joints.shape == (7,)
    assert session.intrinsics.fx == 70.0 and session.intrinsics.width == 80


def test_bare_mcap_reads_like_the_folder(make_session) -> None:
    truth = make_session()
    mcap = next(truth.path.glob("*.mcap"))
    a = [f.stamp_ns for f in open_session(truth.path).frames()]
    b = [f.stamp_ns for f in open_session(mcap).frames()]
    assert a == b == truth.stamps_ns.tolist()


def test_joints_are_interpolated_at_the_image_stamp(make_session) -> None:
    # Depth stamps fall between joint samples when the joint samples are offset by 5 ms.
    truth = make_session()
    session = open_session(truth.path)
    js, jq = session.joint_stamps, session.joint_positions
    stamp = int(js[10] + (js[11] - js[10]) * 0.3)
    s = (stamp - js[10]) / (js[11] - js[10])
    session.frame_stamps = np.array([stamp])
    poses = session._compute_poses()
    np.testing.assert_allclose(poses.joints[0], jq[10] + s * (jq[11] - jq[10]), atol=1e-12)
    T10, T11 = session.robot.T_world_camera(jq[10]), session.robot.T_world_camera(jq[11])
    # FK of interpolated joints is close to (not equal to) interpolated FK over 10 ms.
    assert np.abs(poses.T_world_camera[0] - interpolate_transforms(T10, T11, s)).max() < 1e-3


def test_frames_beyond_the_tolerance_are_skipped_and_counted(make_session) -> None:
    # No joint samples in (0.205, 0.455) s: the frames at 0.32 and 0.42 s are > 20 ms from one.
    truth = make_session(frames=6, joint_gap=(0.205, 0.455))
    session = open_session(truth.path)
    assert session.poses.valid.tolist() == [True, True, True, False, False, True]
    assert session.poses.skipped == {"no joint sample within 20 ms": 2}
    assert [f.stamp_ns for f in session.frames()] == truth.stamps_ns[[0, 1, 2, 5]].tolist()
    # A looser tolerance recovers them (the nearest samples are 110 ms and 40 ms away).
    loose = open_session(truth.path, pose_tolerance_ms=150)
    assert loose.poses.valid.all()


def test_metadata_and_qos(make_session) -> None:
    truth = make_session()
    meta = yaml.safe_load((truth.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    by_name = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert by_name["/camera/camera/depth/image_rect_raw"]["message_count"] == 6
    assert meta["message_count"] == sum(t["message_count"] for t in meta["topics_with_message_count"])
    for topic, durability in [("/tf_static", 1), ("/robot_description", 1), ("/joint_states", 2)]:
        qos = yaml.safe_load(by_name[topic]["topic_metadata"]["offered_qos_profiles"])
        assert qos[0]["durability"] == durability, topic
    session = open_session(truth.path)
    assert "durability: 1" in session.bag.topics["/tf_static"].metadata["offered_qos_profiles"]


def test_writer_leaves_nothing_on_error(tmp_path) -> None:
    from occlugrasp_cli.session import SessionWriter

    out = tmp_path / "rec"
    with pytest.raises(RuntimeError), SessionWriter(out) as w:
        w.write_joints(["a"], [0.0], 1)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
