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
from occlugrasp_cli.live.links import SCHEMES, open_link
from occlugrasp_cli.live.loop import run
from occlugrasp_cli.live.options import OUTCOMES, RUN_SCHEMA, RunError, RunOptions, RunResult
from occlugrasp_cli.live.safety import Guard, SafetyError, SafetyOptions, Verdict, check_trajectory
from occlugrasp_cli.live.simlink import SimLink
from occlugrasp_cli.live.workspace import workspace_bounds

__all__ = [
    "KINDS",
    "OUTCOMES",
    "RUN_SCHEMA",
    "SCHEMES",
    "ExecutionStatus",
    "GripperResult",
    "Guard",
    "JointState",
    "LinkError",
    "RobotInfo",
    "RobotLink",
    "RunError",
    "RunOptions",
    "RunResult",
    "SafetyError",
    "SafetyOptions",
    "SimLink",
    "Trajectory",
    "Verdict",
    "check_trajectory",
    "open_link",
    "run",
    "workspace_bounds",
]
