"""Goals as ros2_control's trajectory controller and the grippers take them, and what their results
say: a trajectory's state (:class:`Goal`), the hold a stop sends, the points a controller accepts."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .link import GripperResult
from .rosconfig import RobotConfig

__all__ = [
    "Goal",
    "at_rest_at_both_ends",
    "gripper_goal",
    "gripper_result",
    "hold_trajectory",
    "strictly_timed",
    "trajectory_result",
]

_HOLD_S = 0.1  # [s] time_from_start of the hold point a stop sends
_GRASP_SPEED = 0.05  # [m/s] franka_msgs Grasp: how fast the fingers close
_GRASP_INNER = 0.005  # [m] franka_msgs Grasp: how much narrower than asked (0) the grasp may end
_MOVE_SPEED = 0.1  # [m/s] franka_msgs Move: how fast the fingers open
_APART = 0.001  # [m] a GripperCommand's end position beyond this: the fingers stopped apart


def hold_trajectory(joint_names: tuple[str, ...], q: NDArray[np.float64]) -> dict[str, Any]:
    """A ``JointTrajectory`` that holds the arm at ``q`` [rad]: one point, at rest, :data:`_HOLD_S` ahead."""
    ns = int(_HOLD_S * 1e9)
    point = {
        "positions": [float(x) for x in q],
        "velocities": [0.0] * len(q),
        "accelerations": [],
        "effort": [],
        "time_from_start": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000},
    }
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(joint_names),
        "points": [point],
    }


class Goal:
    """One trajectory's state, set from the connections' threads."""

    def __init__(self, duration_s: float, t0_ns: int, last: NDArray[np.float64]) -> None:
        self.duration_s, self.t0_ns, self.last = duration_s, t0_ns, last
        self.state, self.reason = "running", ""
        self.done = threading.Event()
        self.id: str | None = None  # the action goal's, in action mode
        self.halting = False  # a lost connection's stop is under way

    def end(self, state: str, reason: str = "") -> bool:
        """End it (the first end wins); whether this call ended it."""
        if self.done.is_set():
            return False
        self.state, self.reason = state, reason
        self.done.set()
        return True


def strictly_timed(points: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    """The points without repeats (a point at the time and place of the one before: no motion), and
    why the rest is no trajectory a joint trajectory controller takes ("" when it is one)."""
    out: list[dict[str, Any]] = []
    for k, p in enumerate(points):
        if out:
            prev = out[-1]
            t, t_prev = _seconds(p["time_from_start"]), _seconds(prev["time_from_start"])
            if t <= t_prev:
                if np.allclose(p["positions"], prev["positions"], rtol=0.0, atol=1e-9):
                    continue
                return (
                    out,
                    f"the trajectory's times do not increase at point {k} ({t_prev:g} s, then {t:g} s)",
                )
        out.append(p)
    return out, ""


def at_rest_at_both_ends(points: list[dict[str, Any]]) -> None:
    """Zero velocities at the first point (the arm is at rest there) and the last (ros2_control's
    controller refuses a trajectory that ends moving unless allow_nonzero_velocity_at_trajectory_end);
    a velocity that is not finite (points at one time) becomes 0 too."""
    for k, p in enumerate(points):
        v = p.get("velocities") or []
        if k in (0, len(points) - 1):
            p["velocities"] = [0.0] * len(v)
        elif not all(math.isfinite(x) for x in v):
            p["velocities"] = [x if math.isfinite(x) else 0.0 for x in v]


def _seconds(t: dict[str, int]) -> float:
    return t["sec"] + t["nanosec"] / 1e9


def trajectory_result(goal: Goal, reply: dict[str, Any]) -> None:
    """An ``action_result`` of a trajectory goal (the control connection's thread)."""
    values, status = reply.get("values"), reply.get("status")
    if not reply.get("result"):
        goal.end("fault", f"the controller refused the trajectory: {values}")
        return
    if isinstance(values, dict) and isinstance(values.get("result"), dict):  # rosbridge < 2.0 nested it
        values, status = values["result"], values.get("status", status)
    code = values.get("error_code") if isinstance(values, dict) else None
    text = values.get("error_string", "") if isinstance(values, dict) else str(values)
    if status == 4 and code == 0:
        goal.end("succeeded")
    elif status == 5:
        goal.end("stopped", text or "cancelled")
    else:
        goal.end("fault", f"the controller aborted the trajectory (status {status}, error {code}): {text}")


def gripper_goal(config: RobotConfig, max_opening: float, close: bool) -> tuple[str, str, dict[str, Any]]:
    """(action, action type, goal) that closes or opens the gripper ``config.gripper`` names
    (``max_opening`` [m] between the fingers; a GripperCommand's position is one finger's)."""
    if config.gripper == "gripper_command":
        position = 0.0 if close else 0.5 * max_opening
        command = {"position": position, "max_effort": config.grasp_force}
        return config.gripper_action, "control_msgs/action/GripperCommand", {"command": command}
    if close:
        args = {
            "width": 0.0,
            "speed": _GRASP_SPEED,
            "force": config.grasp_force,
            "epsilon": {"inner": _GRASP_INNER, "outer": max_opening},
        }
        return config.grasp_action, "franka_msgs/action/Grasp", args
    return config.move_action, "franka_msgs/action/Move", {"width": max_opening, "speed": _MOVE_SPEED}


def gripper_result(gripper: str, reply: dict[str, Any], close: bool, opening: float) -> GripperResult:
    """What a gripper goal's ``action_result`` ``reply`` says; ``opening`` [m] the fingers' now."""
    values = reply.get("values")
    if not reply.get("result") or not isinstance(values, dict):
        return GripperResult(False, opening, False, f"the gripper refused: {values}")
    if gripper == "gripper_command":
        # Closing on something stops the fingers apart: stalled, or short of the goal. Short of the
        # goal counts only for a goal that succeeded: an aborted one (the arm still moving, say)
        # left the fingers apart where they were, holding nothing unless it says it stalled.
        apart = float(values.get("position") or 0.0) > _APART
        short = apart and not values.get("reached_goal") and reply.get("status") in (None, 4)
        holding = bool(values.get("stalled")) or short
        if close:
            return GripperResult(
                True, opening, holding, "holding" if holding else "nothing between the fingers"
            )
        return GripperResult(True, opening, False, "opened")
    success = bool(values.get("success"))
    error = str(values.get("error") or "")
    if close:
        return GripperResult(
            True, opening, success, "holding" if success else (error or "nothing between the fingers")
        )
    return GripperResult(success, opening, False, "opened" if success else error)
