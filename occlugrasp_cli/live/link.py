"""The robot link: what the run loop needs of an arm with a wrist depth camera, whatever drives it.

A link is asynchronous as a real arm is: joint states and posed depth frames arrive on their own and
are collected with :meth:`RobotLink.joint_states` and :meth:`RobotLink.frames` (everything since the
last call); :meth:`RobotLink.execute` starts a timed joint trajectory and returns at once;
:meth:`RobotLink.wait` blocks up to a timeout (in robot time) and says how the execution stands:
running, succeeded, stopped, or a fault (a controller error, a collision reflex, a lost link).
Backends: the in-process simulator (:class:`~occlugrasp_cli.live.simlink.SimLink`, ``sim:NAME``) and
a ROS 2 arm over rosbridge (:class:`~occlugrasp_cli.live.roslink.RosbridgeLink`). Every trajectory
goes through :mod:`.safety` before it is sent; a link never has to trust the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import OcclugraspError
from ..grasping.poses import Gripper
from ..robot import RobotModel
from ..session import DepthFrame, Intrinsics

__all__ = [
    "KINDS",
    "ExecutionStatus",
    "GripperResult",
    "JointState",
    "LinkError",
    "RobotInfo",
    "RobotLink",
    "Trajectory",
    "new_view",
]

# A frame is a new view when the camera moved or turned this much since the last one kept: frames
# from (nearly) where the last was seen add no view, only noise averaging.
KEY_MOVE, KEY_TURN = 0.08, float(np.radians(6.0))  # [m], [rad]

# What a trajectory is for; the safety limits depend on it (camera speed while exploring, tool speed
# while grasping) and so does the map check (only the approach may enter the target's neighbourhood).
KINDS = ("explore", "transit", "approach", "retreat", "carry")


def new_view(T_last: NDArray[np.float64] | None, T: NDArray[np.float64]) -> bool:
    """Whether a camera at ``T`` (4, 4) moved ≥ :data:`KEY_MOVE` or turned ≥ :data:`KEY_TURN` from
    ``T_last`` (4, 4; None: nothing kept yet)."""
    if T_last is None:
        return True
    moved = float(np.linalg.norm(T[:3, 3] - T_last[:3, 3]))
    cos = np.clip((np.trace(T_last[:3, :3].T @ T[:3, :3]) - 1) / 2, -1.0, 1.0)
    return moved >= KEY_MOVE or float(np.arccos(cos)) >= KEY_TURN


class LinkError(OcclugraspError):
    """A robot link can't be opened as asked (bad URI, unknown scene) or was used wrongly."""


class JointState(NamedTuple):
    """The arm's joints at ``stamp_ns`` [ns]: ``position`` (n,) [rad], ``velocity`` (n,) [rad/s]."""

    stamp_ns: int
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RobotInfo:
    """What a link says of its robot.

    Attributes:
        uri: the link's URI (``sim:pantry?seed=3``, ``rosbridge://host:port``).
        robot: the arm model with its camera frame (URDF, joint names, limits, mount).
        gripper: the parallel gripper on its tool frame.
        intrinsics: the depth camera's.
        camera_rate_hz: depth frames per second [Hz].
        camera_frame_id: the depth images' optical frame.
        reported_joints: joint names as the robot reports them (the arm's, then e.g. fingers).
        drop_joints: (n,) [rad] where to carry a grasped object, if the robot's side knows; else None.
        min_range: the depth camera's minimum range [m]: it returns nothing from closer surfaces.
        objects: how many graspable objects there are (simulation only; None on a real robot).
        truth_files: simulation only: files to keep beside the recording (``truth.json``,
            ``truth_mesh.ply`` as ``sim record`` writes them), by name.
    """

    uri: str
    robot: RobotModel
    gripper: Gripper
    intrinsics: Intrinsics
    camera_rate_hz: float
    camera_frame_id: str
    reported_joints: tuple[str, ...]
    drop_joints: NDArray[np.float64] | None = None
    # Depth cameras for arms see from 0.1–0.5 m (RealSense D4xx ~0.2–0.3 m, Kinect 0.5 m): a
    # cautious middle when the robot's side does not say.
    min_range: float = 0.3
    objects: int | None = None
    truth_files: dict[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A timed joint trajectory: ``t_s`` (K,) [s] from 0, increasing; ``q`` (K, n) [rad] passed
    through linearly between samples. ``kind`` is one of :data:`KINDS`; ``target`` (3,) [m] is the
    handle a grasp trajectory is for (None otherwise); ``allowed`` are spheres (centre (3,) [m],
    radius [m]) the arm may enter despite the map: the target handle's neighbourhood, for an
    ``approach`` only."""

    t_s: NDArray[np.float64]
    q: NDArray[np.float64]
    kind: str
    target: NDArray[np.float64] | None = None
    allowed: tuple[tuple[NDArray[np.float64], float], ...] = ()

    def __post_init__(self) -> None:
        checks.choice(self.kind, "trajectory kind", KINDS, LinkError)

    @property
    def duration(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def at(self, t_s: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Joints [rad] at time(s) ``t_s`` [s], clamped to the trajectory: (n,) or (len(t), n)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.stack([np.interp(t, self.t_s, self.q[:, j]) for j in range(self.q.shape[1])], axis=-1)
        return out[0] if np.ndim(t_s) == 0 else out

    def to_message(self, joint_names: tuple[str, ...], stamp_ns: int) -> dict[str, Any]:
        """The trajectory as a ``trajectory_msgs/msg/JointTrajectory`` (fields as a dict)."""
        points = []
        # Points repeated at one time give velocities that are not finite: a link drops or zeroes them.
        with np.errstate(divide="ignore", invalid="ignore"):
            qd = np.gradient(self.q, self.t_s, axis=0) if len(self.t_s) > 1 else np.zeros_like(self.q)
        for t, q, v in zip(self.t_s, self.q, qd, strict=True):
            ns = int(round(float(t) * 1e9))
            points.append(
                {
                    "positions": q.tolist(),
                    "velocities": v.tolist(),
                    "accelerations": [],
                    "effort": [],
                    "time_from_start": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000},
                }
            )
        return {
            "header": {
                "stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
                "frame_id": "",
            },
            "joint_names": list(joint_names),
            "points": points,
        }


State = Literal["idle", "running", "succeeded", "stopped", "fault"]


class ExecutionStatus(NamedTuple):
    """How the current (or last) execution stands.

    ``state``: idle (nothing sent yet), running, succeeded, stopped (by :meth:`RobotLink.stop`), or
    fault (the robot refused or aborted it; ``reason`` says why). ``t_s`` [s] of the trajectory
    executed so far; ``q`` (n,) [rad] the joints now.
    """

    state: State
    t_s: float
    q: NDArray[np.float64]
    reason: str = ""

    @property
    def done(self) -> bool:
        return self.state != "running"


class GripperResult(NamedTuple):
    """A finished gripper command: ``opening`` [m] between the fingers at the end, ``holding`` whether
    something is between them (a real gripper's width or grasp-action result says so), ``reason``.
    ``truth`` is the simulator's judgement of a grasp (object, outcome, why), None on a real robot."""

    ok: bool
    opening: float
    holding: bool
    reason: str = ""
    truth: dict[str, Any] | None = None


@runtime_checkable
class RobotLink(Protocol):
    """An arm with a wrist depth camera, as the run loop drives it (module docstring)."""

    def describe(self) -> RobotInfo:
        """The robot: model, mount, camera, joint names and limits."""
        ...

    def now_ns(self) -> int:
        """The robot's clock [ns] (simulated time in simulation)."""
        ...

    def joint_states(self) -> list[JointState]:
        """Joint states since the last call, oldest first (the last one is the current state)."""
        ...

    def frames(self) -> list[DepthFrame]:
        """Posed depth frames since the last call, oldest first."""
        ...

    def execute(self, trajectory: Trajectory) -> None:
        """Start a trajectory (already checked by :mod:`.safety`); returns at once.

        Raises:
            LinkError: another execution is running.
        """
        ...

    def wait(self, timeout_s: float) -> ExecutionStatus:
        """Let up to ``timeout_s`` [s] of robot time pass (less when the execution ends first)."""
        ...

    def gripper(self, close: bool) -> GripperResult:
        """Close (grasp) or open the gripper; returns when it has finished."""
        ...

    def stop(self) -> None:
        """Stop the arm now (the execution ends ``stopped``)."""
        ...

    def close(self) -> None:
        """Release the link (stops the arm first)."""
        ...
