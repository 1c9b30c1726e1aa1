"""Every bad input gets one line naming the problem, exit code 2, no traceback, nothing written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.session import schemas


def run(args: list[str], cwd: Path):
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return CliRunner().invoke(cli, args, catch_exceptions=False)
    finally:
        os.chdir(old)


def assert_one_line_error(result, *needles: str) -> None:
    assert result.exit_code == 2, (result.exit_code, result.output, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: ")
    assert "Traceback" not in result.output + result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def snapshot(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


def write_rgb_topic(w) -> None:
    """A 1×1 rgb8 image on a colour topic: an image topic that is not depth."""
    msg = {
        "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "c"},
        "height": 1,
        "width": 1,
        "encoding": "rgb8",
        "is_bigendian": 0,
        "step": 3,
        "data": b"\x00\x00\x00",
    }
    w.write("/camera/color/image_raw", schemas.IMAGE, msg, 1)


def test_missing_path(tmp_path: Path) -> None:
    assert_one_line_error(run(["info", str(tmp_path / "nope")], tmp_path), "does not exist")
    assert_one_line_error(run(["status", str(tmp_path / "nope")], tmp_path), "does not exist")


def test_not_mcap(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_text("this is not a recording\n")
    assert_one_line_error(run(["info", str(bad)], tmp_path), "not an MCAP file")
    folder = tmp_path / "folder"
    folder.mkdir()
    assert_one_line_error(run(["info", str(folder)], tmp_path), "no .mcap file")


def test_truncated_mcap_reads_what_is_intact(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=8, chunk_size=8192)
    mcap = next(truth.path.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.7)])
    before = snapshot(tmp_path)
    result = run(["info", str(truth.path)], tmp_path)
    assert result.exit_code == 0, result.stderr
    assert "truncated" in result.output and "messages lost" in result.output
    from occlugrasp_cli.session import open_session

    session = open_session(truth.path)
    (trunc,) = session.bag.truncation
    assert 0 < trunc.messages_read < trunc.messages_expected
    frames = list(session.frames())
    assert 0 < len(frames) < 8
    assert snapshot(tmp_path) == before


def test_truncated_to_nothing_is_a_clear_error(make_session, tmp_path: Path) -> None:
    truth = make_session()
    mcap = next(truth.path.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:200])
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "no depth topic")


def test_no_depth_topic(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=0, extra=write_rgb_topic)
    assert_one_line_error(
        run(["info", str(truth.path)], tmp_path), "no depth topic", "rgb8", "16UC1", "32FC1"
    )
    truth = make_session(frames=0)
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "no depth topic")


def test_named_topic_with_unsupported_encoding(make_session, tmp_path: Path) -> None:
    truth = make_session(extra=write_rgb_topic)
    result = run(["info", str(truth.path), "--depth-topic", "/camera/color/image_raw"], tmp_path)
    assert_one_line_error(result, "rgb8", "16UC1")


def test_no_camera_info(make_session, tmp_path: Path) -> None:
    truth = make_session(with_camera_info=False)
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "CameraInfo")


def test_joint_names_that_do_not_match(make_session, tmp_path: Path) -> None:
    names = [
        "joint_a",
        "joint_b",
        "panda_joint3",
        "panda_joint4",
        "panda_joint5",
        "panda_joint6",
        "panda_joint7",
    ]
    truth = make_session(joint_names=names)
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "panda_joint1", "panda_joint2")


def test_camera_frame_connected_to_nothing(make_session, tmp_path: Path) -> None:
    truth = make_session(with_mount=False)
    assert_one_line_error(
        run(["info", str(truth.path)], tmp_path),
        "camera_depth_optical_frame",
        "neither a robot link nor the world",
    )
    truth = make_session(with_mount=False, with_joints=False, with_description=False)
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "not connected to the world")


def test_urdf_that_does_not_parse(make_session, tmp_path: Path) -> None:
    truth = make_session(
        with_description=False, extra=lambda w: w.write_robot_description("<robot name='x'><link", 1)
    )
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "URDF")


def test_unknown_robot_option(make_session, tmp_path: Path) -> None:
    truth = make_session()
    assert_one_line_error(run(["info", str(truth.path), "--robot", "ur5"], tmp_path), "ur5", "panda", "pr2")


@pytest.mark.parametrize("value", ["0", "-3"])
def test_bad_tolerance(make_session, tmp_path: Path, value: str) -> None:
    truth = make_session()
    assert_one_line_error(run(["info", str(truth.path), "--pose-tolerance", value], tmp_path), "tolerance")
