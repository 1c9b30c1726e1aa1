"""Grasp poses around a handle: the hand closes across the handle's axis, approaching from free space.

Tool frame conventions (the Panda's ``panda_hand_tcp``, between the fingertip pads): +z is the
approach direction (out of the palm toward the fingers), +y the direction the fingers close along,
+x completes the frame. A grasp puts the tool point on the handle's axis with +x along the axis,
so the fingers close across it; the pre-grasp is the same orientation ``pregrasp_distance`` back
along −z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import OcclugraspError

ArrayLike3 = NDArray[np.float64] | tuple[float, float, float] | list[float]

__all__ = [
    "GRIPPERS",
    "GraspError",
    "GraspPose",
    "Gripper",
    "between_fingers",
    "grasp_candidates",
    "gripper_for",
]


class GraspError(OcclugraspError):
    """A grasp request that can't be met as asked (unknown handle id, bad option, robot without a hand)."""


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper as the grasp stage needs it.

    Attributes:
        robot: the robot it belongs to.
        tcp_frame: the frame between the fingertip pads (z approach, y closing).
        max_opening: widest gap between the fingers [m] (Panda: 0.08).
        pad_half_width: half the pads' extent along x [m].
        pad_half_depth: half the pads' extent along z [m].
        pregrasp_distance: how far back along −z the pre-grasp is [m] (the paper: 10 cm).
        speed: tool-point speed while grasping [m/s] (the paper: 8 cm/s).
    """

    robot: str
    tcp_frame: str
    max_opening: float
    pad_half_width: float = 0.01
    pad_half_depth: float = 0.012
    pregrasp_distance: float = 0.10
    speed: float = 0.08

    @property
    def max_radius(self) -> float:
        """Largest handle radius the open fingers go around [m]."""
        return 0.5 * self.max_opening


# PR2's gripper opens ~9 cm; its tool frame is 18 cm in front of the palm (r_gripper_tool_frame).
GRIPPERS: dict[str, Gripper] = {
    "panda": Gripper("panda", "panda_hand_tcp", 0.08),
    "pr2": Gripper("pr2", "r_gripper_tool_frame", 0.09),
}


def gripper_for(robot_name: str, frames: Callable[[str], bool] | None = None) -> Gripper:
    """The gripper of a built-in robot; ``frames`` (``RobotModel.has_frame``) checks its tool frame exists."""
    gripper = GRIPPERS.get(robot_name)
    if gripper is None or (frames is not None and not frames(gripper.tcp_frame)):
        raise GraspError(
            f"grasping needs a known gripper; robot {robot_name!r} has none (known: {', '.join(GRIPPERS)})"
        )
    return gripper


@dataclass(frozen=True)
class GraspPose:
    """One way to grasp a handle.

    Attributes:
        T_world_tcp: (4, 4) tool-frame pose at the grasp [m].
        T_world_pregrasp: (4, 4) tool-frame pose ``pregrasp_distance`` back along the approach [m].
        approach: (3,) unit approach direction (the tool frame's +z) in the world.
        free_fraction: share of the approach corridor's probe points that lie in observed free space.
        score: how good the candidate looks before IK (higher is better): free corridor, then an
            approach from the robot's side and from where the camera saw the handle.
    """

    T_world_tcp: NDArray[np.float64]
    T_world_pregrasp: NDArray[np.float64]
    approach: NDArray[np.float64]
    free_fraction: float
    score: float


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / np.linalg.norm(v)


def _perpendicular_basis(axis: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors spanning the plane normal to ``axis``; the first as horizontal as possible."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = _unit(np.cross(axis, helper))
    return u, np.cross(axis, u)


def corridor_points(
    centre: NDArray[np.float64],
    approach: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: float,
    gripper: Gripper,
) -> NDArray[np.float64]:
    """(K, 3) probe points [m] where the fingers and palm pass on the way in, from just outside the
    handle back to beyond the pre-grasp, across the finger opening (the fingers travel at ±y)."""
    closing = np.cross(approach, axis)
    start = radius + 0.015
    along = np.linspace(start, gripper.pregrasp_distance + 0.04, 8)
    across = np.linspace(-0.5 * gripper.max_opening, 0.5 * gripper.max_opening, 5)
    pts = centre - along[:, None, None] * approach + across[None, :, None] * closing
    return pts.reshape(-1, 3)


def grasp_candidates(
    centre: ArrayLike3,
    axis: ArrayLike3,
    radius: float,
    gripper: Gripper,
    *,
    is_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    base: ArrayLike3 = (0.0, 0.0, 0.0),
    viewpoint: ArrayLike3 | None = None,
    n_approaches: int = 16,
    min_free: float = 0.8,
) -> list[GraspPose]:
    """Grasp poses around a handle, best first; those whose corridor is mostly not free are dropped.

    Args:
        centre: (3,) handle centre [m]; axis: (3,) its axis (any sign); radius: [m].
        gripper: the hand.
        is_free: maps probe points (K, 3) to whether each lies in observed free space.
        base: (3,) robot base position [m]: approaches from the base's side reach more easily.
        viewpoint: (3,) where the camera saw the handle from (its observed side), if known.
        n_approaches: approach directions tried, evenly around the axis.
        min_free: least share of free corridor probes a candidate needs.

    Both hand orientations (x along +axis and −axis) are returned for each approach: IK picks
    the one the arm reaches.
    """
    c = np.asarray(centre, dtype=float)
    a = _unit(np.asarray(axis, dtype=float))
    u, v = _perpendicular_basis(a)
    toward = c - np.asarray(base, dtype=float)
    toward = toward - (toward @ a) * a
    toward = _unit(toward) if np.linalg.norm(toward) > 1e-9 else u
    seen_from = None
    if viewpoint is not None:
        s = c - np.asarray(viewpoint, dtype=float)
        s = s - (s @ a) * a
        seen_from = _unit(s) if np.linalg.norm(s) > 1e-9 else None
    out: list[GraspPose] = []
    for phi in np.arange(n_approaches) * (2 * np.pi / n_approaches):
        z = np.cos(phi) * u + np.sin(phi) * v
        free = float(np.mean(is_free(corridor_points(c, z, a, radius, gripper))))
        if free < min_free:
            continue
        score = (
            free + 0.3 * float(z @ toward) + (0.2 * float(z @ seen_from) if seen_from is not None else 0.0)
        )
        # A hand coming from below has the arm under the table: prefer approaches from above.
        score -= 0.5 * max(0.0, float(z[2]))
        for x in (a, -a):
            T = np.eye(4)
            T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, c
            P = T.copy()
            P[:3, 3] = c - gripper.pregrasp_distance * z
            out.append(GraspPose(T, P, z, free, score))
    out.sort(key=lambda g: -g.score)
    return out


def between_fingers(
    T_world_tcp: NDArray[np.float64],
    centre: ArrayLike3,
    axis: ArrayLike3,
    radius: float,
    length: float,
    gripper: Gripper,
    *,
    max_angle_deg: float = 20.0,
) -> bool:
    """Whether a cylinder (``centre``, ``axis``, ``radius``, ``length`` [m]) lies between the open
    fingers of a hand at ``T_world_tcp``: its axis crosses the pads' region (|x| ≤ pad half width,
    |z| ≤ pad half depth), with room for its radius on both sides of the closing direction, at most
    ``max_angle_deg`` from the tool x axis, and the pads fall on the cylinder's length."""
    R, t = T_world_tcp[:3, :3], T_world_tcp[:3, 3]
    c = R.T @ (np.asarray(centre, dtype=float) - t)
    a = R.T @ _unit(np.asarray(axis, dtype=float))
    if abs(a[0]) < np.cos(np.radians(max_angle_deg)):
        return False
    # Points of the axis segment at the pads' x range.
    s = (np.linspace(-gripper.pad_half_width, gripper.pad_half_width, 5) - c[0]) / a[0]
    if np.any(np.abs(s) > 0.5 * length):
        return False
    p = c + s[:, None] * a
    return bool(
        np.all(np.abs(p[:, 2]) <= gripper.pad_half_depth)
        and np.all(np.abs(p[:, 1]) + radius <= 0.5 * gripper.max_opening)
    )
