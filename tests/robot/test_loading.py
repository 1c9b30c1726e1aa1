"""Loading robots: built-in names, URDF files, and one-line errors for bad descriptions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlugrasp_cli.errors import RobotError
from occlugrasp_cli.robot import BUILTIN_ROBOTS, RobotModel, builtin_robot, load_robot, robot_data_dir

from .test_kinematics import PLANAR

PREFIX = "robot description does not parse as URDF: "

REVOLUTE_WITHOUT_LIMITS = """<robot name="x"><link name="a"/><link name="b"/>
<joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"""


@pytest.mark.parametrize(
    ("urdf", "reason"),
    [
        ("not xml", "syntax error"),
        ("<robot><link", "unclosed token"),
        ("", "no element found"),
        ("<html><body/></html>", "the root element is <html>, not <robot>"),
        (REVOLUTE_WITHOUT_LIMITS, "Joint [j] is of type REVOLUTE but it does not specify limits"),
    ],
)
def test_bad_description_is_one_line_robot_error(
    urdf: str, reason: str, capfd: pytest.CaptureFixture
) -> None:
    with pytest.raises(RobotError) as info:
        RobotModel.from_urdf(urdf)
    message = str(info.value)
    assert message.startswith(PREFIX)
    assert reason in message
    assert "\n" not in message
    assert info.value.exit_code == 2
    assert capfd.readouterr().err == ""  # urdfdom's own printout is captured into the message


def test_unknown_tip_link_lists_links() -> None:
    with pytest.raises(RobotError, match=r"unknown tip link 'link9'.*link1, link2, link3, tool"):
        RobotModel.from_urdf(PLANAR, tip_link="link9")


def test_chain_without_movable_joint() -> None:
    with pytest.raises(RobotError, match="the chain from base to base has no revolute or continuous joint"):
        RobotModel.from_urdf(PLANAR, tip_link="base")
    fixed_only = """<robot name="f"><link name="a"/><link name="b"/>
    <joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>"""
    with pytest.raises(RobotError, match="no revolute or continuous joint"):
        RobotModel.from_urdf(fixed_only)


def test_unknown_builtin_lists_the_builtins() -> None:
    message = "unknown robot 'ur5'; built-in robots: panda, pr2 (or give a path to a .urdf file)"
    for load in (builtin_robot, load_robot):
        with pytest.raises(RobotError) as info:
            load("ur5")
        assert str(info.value) == message


def test_builtins() -> None:
    assert BUILTIN_ROBOTS == ("panda", "pr2")
    for name in BUILTIN_ROBOTS:
        assert load_robot(name) is builtin_robot(name)
        assert builtin_robot(name).name == name
    assert (robot_data_dir() / "panda_description" / "urdf" / "panda.urdf").is_file()


def test_load_robot_from_a_file(tmp_path: Path) -> None:
    path = tmp_path / "planar_arm.urdf"
    path.write_text(PLANAR)
    robot = load_robot(str(path))
    assert robot.name == "planar_arm"
    assert robot.joint_names == ("j1", "j2", "j3")
    np.testing.assert_allclose(robot.T_world_frame(np.zeros(3), "tool")[:3, 3], [1.0, 0.0, 0.1])


def test_load_robot_file_errors(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "arm.urdf"
    with pytest.raises(RobotError, match=f"robot description file not found: {missing}"):
        load_robot(str(missing))
    with pytest.raises(RobotError, match="is not a file"):
        load_robot(str(tmp_path))
    binary = tmp_path / "arm.urdf"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(RobotError, match="not a text file"):
        load_robot(str(binary))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot><link")
    with pytest.raises(RobotError, match=PREFIX):
        load_robot(str(broken))


def test_namespaced_robot_element_is_accepted() -> None:
    urdf = PLANAR.replace('<robot name="planar">', '<robot name="planar" xmlns="http://example.com/urdf">')
    robot = RobotModel.from_urdf(urdf)
    assert robot.base_frame == "base" and robot.tip_link == "link3"
