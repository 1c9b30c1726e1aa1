"""Robots: URDF → reduced pinocchio arm model, built-in robots, camera mount, batched FK, collision shapes.

Example::

    robot = builtin_robot("panda").with_camera("panda_hand", T_hand_camera)
    T_world_camera = robot.T_world_camera(q)  # q (N, 7) [rad] → (N, 4, 4) [m]
"""

from __future__ import annotations

from occlugrasp_cli.robot.builtin import BUILTIN_ROBOTS, builtin_robot, load_robot, robot_data_dir
from occlugrasp_cli.robot.collision import OPEN_HAND, ArmGeometry
from occlugrasp_cli.robot.ik import IKOptions, IKResult, look_at, solve_ik
from occlugrasp_cli.robot.kinematics import FrameChain
from occlugrasp_cli.robot.limits import JointLimits
from occlugrasp_cli.robot.model import RobotModel

__all__ = [
    "BUILTIN_ROBOTS",
    "OPEN_HAND",
    "ArmGeometry",
    "FrameChain",
    "IKOptions",
    "IKResult",
    "JointLimits",
    "RobotModel",
    "builtin_robot",
    "load_robot",
    "look_at",
    "robot_data_dir",
    "solve_ik",
]
