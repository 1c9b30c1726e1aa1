"""The live path: robot links (the in-process simulator; rosbridge later), safety, and the run loop."""

from __future__ import annotations

from occlugrasp_cli.live.link import (
    KINDS,
    ExecutionStatus,
    GripperResult,
    JointState,
    LinkError,
    RobotInfo,
    RobotLink,
    Trajectory,
)

__all__ = [
    "KINDS",
    "ExecutionStatus",
    "GripperResult",
    "JointState",
    "LinkError",
    "RobotInfo",
    "RobotLink",
    "Trajectory",
]
