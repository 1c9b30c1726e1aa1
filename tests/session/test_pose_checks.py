"""A pose source that can't move the camera, a robot that doesn't match, a tf cycle: never a clean "posed"."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.session import SessionOptions, open_session
from occlugrasp_cli.session.tf import TransformBuffer
from occlugrasp_cli.transforms import invert, make_transform

from ..conftest import CAMERA_FRAME, MOUNT
from ..test_cli_errors import assert_one_line_error, run


def test_a_session_without_joint_states_is_not_posed_at_the_mount(make_session, tmp_path: Path) -> None:
    # The camera hangs from panda_link8 and the URDF is recorded, but no joints: every frame would
    # sit at the static mount (world = panda_link8), a moving camera fused as if it stood still.
    truth = make_session(with_joints=False)
    assert_one_line_error(
        run(["info", str(truth.path)], tmp_path), "panda_link8", "no joint states", "--world-frame"
    )


def test_the_link_frame_can_still_be_asked_for_with_a_warning(make_session) -> None:
    truth = make_session(with_joints=False)
    session = open_session(truth.path, SessionOptions(world_frame="panda_link8"))
    assert session.pose_source == "tf"
    assert any("same pose" in w for w in session.warnings), session.warnings


def test_a_robot_whose_links_the_camera_does_not_hang_from_is_refused(make_session, tmp_path: Path) -> None:
    truth = make_session()  # a Panda session
    assert_one_line_error(
        run(["info", str(truth.path), "--robot", "pr2"], tmp_path), "panda_link8", "not a link of robot pr2"
    )


def test_a_static_tf_camera_without_a_robot_is_posed_with_a_warning(make_session) -> None:
    # A tripod: world → camera through /tf_static only. Right to pose, but said.
    truth = make_session(
        with_joints=False,
        with_description=False,
        with_mount=False,
        extra=lambda w: w.write_tf_static([("world", CAMERA_FRAME, MOUNT)], 1),
    )
    session = open_session(truth.path)
    assert session.poses.valid.all()
    np.testing.assert_allclose(session.poses.T_world_camera[0], MOUNT)
    assert any("same pose" in w for w in session.warnings), session.warnings


def test_a_tf_cycle_through_the_camera_is_an_error(make_session, tmp_path: Path) -> None:
    # The reverse of the mount, camera → panda_link8, closes a loop; a lookup through it took the
    # reverse edge as the mount.
    truth = make_session(extra=lambda w: w.write_tf_static([(CAMERA_FRAME, "panda_link8", invert(MOUNT))], 2))
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "cycle", "panda_link8", CAMERA_FRAME)


def test_the_buffer_keeps_loops_out_of_the_tree() -> None:
    tf = TransformBuffer()
    T = make_transform([1.0, 0, 0], [0, 0, 0, 1])
    tf.add("a", "b", 0, T, True)
    tf.add("b", "c", 0, T, True)
    tf.add("c", "a", 0, T, True)  # closes a → b → c → a
    assert tf.cycles == [("a", "c", "b", "a")]
    assert tf.ancestors("c") == ["c", "b", "a"]
    np.testing.assert_allclose(tf.lookup("a", "c")[:3, 3], [2.0, 0, 0])
    assert not tf.moves("a", "c")
    tf.add("a", "d", 5, T, False)
    assert tf.moves("c", "d")


@pytest.mark.parametrize("value", [float("inf"), float("nan"), 1e12])
def test_a_tolerance_that_is_no_tolerance_is_refused(value: float) -> None:
    with pytest.raises(OcclugraspError, match="--pose-tolerance"):
        SessionOptions(pose_tolerance_ms=value)


def test_a_transform_with_a_zero_quaternion_is_ignored_and_said(make_session, tmp_path: Path) -> None:
    def bad_mount(w) -> None:
        w.write_tf_static([("panda_link8", CAMERA_FRAME, np.full((4, 4), np.nan))], 1)

    truth = make_session(with_mount=False, extra=bad_mount)
    # Without its (broken) mount the camera is connected to nothing: an error, not a NaN pose.
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), CAMERA_FRAME)


def test_joint_samples_far_outside_the_limits_and_shared_stamps_are_warned(make_session) -> None:
    names = ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4", "panda_joint5"]
    names += ["panda_joint6", "panda_joint7"]

    def extra(w) -> None:
        w.write_joints(names, [0.0, 0.0, 0.0, 3.0, 0.0, 2.0, 0.0], 1_700_000_000_010_000_000)
        w.write_depth(np.zeros((60, 80), np.float32), CAMERA_FRAME, 1_700_000_000_020_000_000)

    truth = make_session(extra=extra)
    session = open_session(truth.path)
    text = " | ".join(session.warnings)
    assert "outside panda's joint limits" in text and "panda_joint4 = 3.000" in text, text
    assert "share a stamp" in text, text


def test_nan_joint_samples_are_dropped_not_fused(make_session) -> None:
    names = [f"panda_joint{i}" for i in range(1, 8)]

    def extra(w) -> None:
        for t in range(0, 800_000_000, 10_000_000):  # NaN samples over the whole recording
            w.write_joints(names, [float("nan")] * 7, 1_700_000_000_000_000_000 + t + 5_000_000)

    truth = make_session(extra=extra)
    session = open_session(truth.path)
    assert np.all(np.isfinite(session.poses.T_world_camera[session.poses.valid]))
    assert session.poses.valid.all()
    assert any("NaN or inf" in w for w in session.warnings), session.warnings


def test_a_camera_on_a_link_the_joints_do_not_move_is_warned(make_session) -> None:
    # Mounted on the base link: the arm's joints move, the camera does not.
    truth = make_session(
        with_mount=False, extra=lambda w: w.write_tf_static([("panda_link0", CAMERA_FRAME, MOUNT)], 1)
    )
    session = open_session(truth.path)
    assert session.pose_source == "joints" and session.poses.valid.all()
    text = " | ".join(session.warnings)
    assert "mounted on link 'panda_link0', which the joints on /joint_states do not move" in text, text
    assert "every frame has the same pose" in text


def test_a_camera_the_joints_move_is_not_warned(make_session) -> None:
    session = open_session(make_session().path)
    assert not any("do not move" in w for w in session.warnings), session.warnings


def test_joint_samples_sharing_a_stamp_are_warned(make_session) -> None:
    names = [f"panda_joint{i}" for i in range(1, 8)]

    def extra(w) -> None:  # a second, different sample at the stamp of the joint sample at 0.2 s
        w.write_joints(names, [0.1] * 7, 1_700_000_000_200_000_000)

    session = open_session(make_session(extra=extra).path)
    text = " | ".join(session.warnings)
    assert "1 joint sample(s) on /joint_states share a stamp with another sample" in text, text
    assert not any("share a stamp" in w for w in open_session(make_session().path).warnings)


def test_joint_messages_with_fewer_positions_than_names_are_said(make_session) -> None:
    names = [f"panda_joint{i}" for i in range(1, 8)]

    def extra(w) -> None:
        for k in range(4):
            w.write_joints(names, [0.1] * 5, 1_700_000_000_000_000_000 + k * 10_000_000 + 3_000_000)

    session = open_session(make_session(extra=extra).path)
    said = [w for w in session.warnings if "fewer positions than joint names" in w]
    assert said and said[0].startswith("4 message(s) on /joint_states"), session.warnings
    assert session.poses.valid.all()


def test_frames_skipped_for_one_reason_are_counted_together_with_the_range_of_gaps(make_session) -> None:
    from occlugrasp_cli.session.poses import PoseTable

    gap = "no /tf sample of world → cam within 20 ms"
    reasons = (
        "",
        f"{gap} (nearest 100 ms away)",
        f"{gap} (nearest 300 ms away)",
        "no joint sample within 20 ms",
    )
    table = PoseTable(np.zeros(4, np.int64), np.zeros((4, 4, 4)), None, np.array([1, 0, 0, 0], bool), reasons)
    assert table.skipped == {f"{gap} (nearest 100–300 ms away)": 2, "no joint sample within 20 ms": 1}
