"""What differs between ROS 2 robots (:class:`RobotConfig`, a robot file's settings; docs/robot.md),
the rosbridge URI, and the arm model of a URDF a robot publishes."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, fields
from urllib.parse import urlsplit

from .. import checks
from ..robot import BUILTIN_ROBOTS, RobotModel, builtin_robot
from ..rosbridge.client import COMPRESSIONS
from .link import LinkError

__all__ = ["GRIPPERS", "TRAJECTORY_MODES", "RobotConfig", "model_from_description", "parse_rosbridge_uri"]

TRAJECTORY_MODES = ("action", "topic")
GRIPPERS = ("franka", "gripper_command")
_CHOICES = {"camera_compression": COMPRESSIONS, "trajectory_mode": TRAJECTORY_MODES, "gripper": GRIPPERS}
_NAMES = (  # the settings that are ROS 2 topic or action names
    "robot_description",
    "joint_states",
    "depth",
    "camera_info",
    "trajectory_action",
    "trajectory_topic",
    "grasp_action",
    "move_action",
    "gripper_action",
)
# A ROS 2 name: tokens of letters, digits and underscores, none starting with a digit, joined by
# '/', absolute ('/'), private ('~/') or relative; no empty token, no '/' at the end.
_ROS_NAME = re.compile(r"(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


@dataclass(frozen=True)
class RobotConfig:
    """What differs between robots (the robot file; defaults: a Panda with a RealSense on its hand).

    Attributes:
        robot: a built-in robot (``panda``, ``pr2``) or a URDF path; None: the URDF the robot
            publishes on ``robot_description``.
        robot_description: the latched ``std_msgs/String`` topic with the URDF.
        tip_link: the arm's last link in a URDF read from the robot (default: a built-in robot's of
            the same name, else the end of the longest chain).
        joint_states, depth, camera_info: topics.
        camera_compression: how rosbridge sends depth: ``cbor`` (binary) or ``none`` (JSON, base64).
        trajectory_mode: ``action`` (``FollowJointTrajectory`` goals) or ``topic`` (``JointTrajectory``
            messages on ``trajectory_topic``, followed through the joint states).
        trajectory_action, trajectory_topic: the trajectory controller's action and command topic.
        gripper: ``franka`` (franka_msgs ``Grasp`` to close, ``Move`` to open) or ``gripper_command``
            (control_msgs ``GripperCommand`` on ``gripper_action``, position = one finger's [m]).
        grasp_action, move_action, gripper_action: the gripper's actions.
        camera_rate_hz: depth frames asked for per second (the server throttles to it) [Hz].
        connect_timeout_s: how long to wait for the connections and the first messages [s].
        state_timeout_s: joint states older than this are stale: nothing is sent [s].
        frame_timeout_s: no depth frame for this long while a trajectory runs stops it [s].
        goal_margin_s: how much longer than its duration a trajectory may run before it is stopped [s].
        gripper_timeout_s: longest a gripper command may take [s].
        start_tolerance: largest difference [rad] of a trajectory's first point from the current
            joints (and, in topic mode, of the joints from its last point at its end).
        grasp_force: [N] the gripper's force when closing.
        reconnect: connect again after a connection drops (commands wait for a fresh state).
    """

    robot: str | None = None
    robot_description: str = "/robot_description"
    tip_link: str | None = None
    joint_states: str = "/joint_states"
    depth: str = "/camera/camera/depth/image_rect_raw"
    camera_info: str = "/camera/camera/depth/camera_info"
    camera_compression: str = "cbor"
    trajectory_mode: str = "action"
    trajectory_action: str = "/panda_arm_controller/follow_joint_trajectory"
    trajectory_topic: str = "/panda_arm_controller/joint_trajectory"
    gripper: str = "franka"
    grasp_action: str = "/panda_gripper/grasp"
    move_action: str = "/panda_gripper/move"
    gripper_action: str = "/panda_gripper/gripper_action"
    camera_rate_hz: float = 10.0
    connect_timeout_s: float = 10.0
    state_timeout_s: float = 0.25
    frame_timeout_s: float = 2.0
    goal_margin_s: float = 5.0
    gripper_timeout_s: float = 15.0
    start_tolerance: float = 0.01
    grasp_force: float = 20.0
    reconnect: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value, what = getattr(self, f.name), f"robot setting {f.name}"
            if f.name in _CHOICES:
                # In the words `sim serve --robot-config`'s test matches (tests/test_cli_serve.py).
                if value not in _CHOICES[f.name]:
                    raise LinkError(f"{what} = {value!r} is unknown; valid: {', '.join(_CHOICES[f.name])}")
            elif f.type == "float":
                checks.number(value, what, LinkError, gt=0)
            elif f.type == "bool":
                checks.flag(value, what, LinkError)
            elif value is not None or "None" not in f.type:
                checks.name(value, what, LinkError)
                if f.name in _NAMES and not _ROS_NAME.fullmatch(value):
                    raise LinkError(
                        f"{what} must be a ROS 2 name (letters, digits, _ and /, e.g. /joint_states), "
                        f"got {value!r}"
                    )


def parse_rosbridge_uri(uri: str) -> tuple[str, int]:
    """(host, port) of ``rosbridge://HOST:PORT``."""
    try:
        parts = urlsplit(uri)
        port = parts.port
    except ValueError:  # an unclosed [IPv6 bracket, a port out of range
        parts, port = urlsplit(""), None
    if parts.scheme != "rosbridge" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise LinkError(
            f"{uri!r} is not a rosbridge URI; valid: rosbridge://HOST:PORT (e.g. rosbridge://127.0.0.1:9090)"
        )
    return parts.hostname, port


def model_from_description(urdf: str, tip_link: str | None = None) -> RobotModel:
    """The arm model of a URDF a robot publishes, named after its ``<robot name>``; a built-in
    robot's name brings its arm chain (tip link, locked joints) unless ``tip_link`` is given."""
    try:
        name = ET.fromstring(urdf).get("name") or "urdf"
    except ET.ParseError as err:
        raise LinkError(f"the robot description is not URDF: {err}") from err
    if tip_link is None and name in BUILTIN_ROBOTS:
        known = builtin_robot(name)
        return RobotModel.from_urdf(urdf, name=name, tip_link=known.tip_link, locked=known.locked)
    return RobotModel.from_urdf(urdf, name=name, tip_link=tip_link)
