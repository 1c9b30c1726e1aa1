"""Grasp poses around a handle: the hand closes across the handle's axis, approaching from free space.

Tool frame conventions (the Panda's ``panda_hand_tcp``, between the fingertip pads): +z is the
approach direction (out of the palm toward the fingers), +y the direction the fingers close along,
+x completes the frame. A grasp puts the tool point on the handle's axis with +x along the axis,
so the fingers close across it; the pre-grasp is the same orientation ``pregrasp_distance`` back
along −z.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import OcclugraspError
from ..geometry import horizontal_basis, unit

ArrayLike3 = NDArray[np.float64] | tuple[float, float, float] | list[float]

GRASP_SPEED = 0.08  # [m/s] the paper's grasp speed
SIDE_TILT = np.radians(25.0)  # [rad] the tilted-down side grasps' angle
UPRIGHT_Z = (
    0.5  # a handle whose unit axis has |z| ≥ this (within 60° of vertical) is upright: tilted and end grasps
)
# The approach corridor's probes: from this far outside the handle's surface [m] (the fingertips)
# to this far behind the pre-grasp [m] (the palm), at this many depths and positions across the opening.
_CORRIDOR_START = 0.015
_CORRIDOR_BEYOND = 0.04
_CORRIDOR_DEPTHS = 8
_CORRIDOR_ACROSS = 5
# A candidate's score before IK: its free share, plus these per unit cosine between the approach and
# the direction from the base (reachable) and from the viewpoint (the seen side), minus this per
# unit of upward approach (a hand from below has the arm under the table), minus these for a tilted
# side grasp (level ones first) and for an end grasp (the pads hold only the handle's end).
_BASE_WEIGHT = 0.3
_VIEW_WEIGHT = 0.2
_BELOW_PENALTY = 0.5
_TILT_PENALTY = 0.05
_END_PENALTY = 0.2
_END_MARGIN = 0.005  # [m] the pads of an end grasp stop this far short of the handle's end
_END_CLEARANCE = 0.01  # [m] an end grasp's finger probes start this far beyond the end
_PAD_SAMPLES = 5  # points of the axis checked across the pads' extent

__all__ = [
    "GRASP_SPEED",
    "GRIPPERS",
    "UPRIGHT_Z",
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
    speed: float = GRASP_SPEED
    # Boxes (lo, hi) [m] inside the open hand's palm, then its fingers, in the tool frame: a cheap
    # first test of a grasp pose against the map before IK (slightly inside the real shapes).
    body: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()

    @property
    def max_radius(self) -> float:
        """Largest handle radius the open fingers go around [m]."""
        return 0.5 * self.max_opening

    def body_points(
        self, T_world_tcp: NDArray[np.float64], step: float = 0.01, parts: slice = slice(None)
    ) -> NDArray[np.float64]:
        """(K, 3) world points [m] filling :attr:`body` (its boxes ``parts``: ``slice(0, 1)`` the
        palm, ``slice(1, None)`` the fingers) at the tool pose, ``step`` apart."""
        local = _body_grid(self.body[parts], step)
        return local @ T_world_tcp[:3, :3].T + T_world_tcp[:3, 3]


@functools.lru_cache(maxsize=64)
def _body_grid(
    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...], step: float
) -> NDArray[np.float64]:
    """(K, 3) points [m] filling the boxes (lo, hi) ``step`` apart (read-only: it is cached)."""
    pts = []
    for lo, hi in boxes:
        axes = [
            np.linspace(a, b, max(2, int(np.ceil((b - a) / step)) + 1)) for a, b in zip(lo, hi, strict=True)
        ]
        pts.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    local = np.vstack(pts) if pts else np.zeros((0, 3))
    local.setflags(write=False)
    return local


# PR2's gripper opens ~9 cm; its tool point is 18 cm in front of the palm (r_gripper_tool_frame,
# which approaches along x; r_gripper_grasp_frame is that point with this module's axes, see
# robot/builtin.py).
GRIPPERS: dict[str, Gripper] = {
    "panda": Gripper(
        "panda",
        "panda_hand_tcp",
        0.08,
        body=(
            ((-0.025, -0.09, -0.095), (0.025, 0.09, -0.05)),  # palm
            ((-0.008, 0.043, -0.04), (0.008, 0.057, 0.005)),  # open fingers
            ((-0.008, -0.057, -0.04), (0.008, -0.043, 0.005)),
        ),
    ),
    "pr2": Gripper("pr2", "r_gripper_grasp_frame", 0.09),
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


def corridor_points(
    centre: NDArray[np.float64],
    approach: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: float,
    gripper: Gripper,
) -> NDArray[np.float64]:
    """(K, 3) probe points [m] where the fingers and palm pass on the way in, from just outside the
    handle back to beyond the pre-grasp, across the finger opening (the fingers travel at ±y)."""
    closing = unit(np.cross(approach, axis))
    start = radius + _CORRIDOR_START
    along = np.linspace(start, gripper.pregrasp_distance + _CORRIDOR_BEYOND, _CORRIDOR_DEPTHS)
    across = np.linspace(-0.5 * gripper.max_opening, 0.5 * gripper.max_opening, _CORRIDOR_ACROSS)
    pts = centre - along[:, None, None] * approach + across[None, :, None] * closing
    return pts.reshape(-1, 3)


def grasp_candidates(
    centre: ArrayLike3,
    axis: ArrayLike3,
    radius: float,
    length: float,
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
        centre: (3,) handle centre [m]; axis: (3,) its axis (any sign); radius, length: [m].
        gripper: the hand.
        is_free: maps probe points (K, 3) to whether each lies in observed free space.
        base: (3,) robot base position [m]: approaches from the base's side reach more easily.
        viewpoint: (3,) where the camera saw the handle from (its observed side), if known.
        n_approaches: approach directions tried, evenly around the axis.
        min_free: least share of free corridor probes a candidate needs.

    Side grasps approach across the axis with the tool x along it, and (for upright handles) tilted
    25° down, the fingers still closing across the axis; both hand orientations are returned for
    each approach, and IK picks the one the arm reaches. End
    grasps come down along an upright handle onto its upper end, the fingers closing across it
    (``n_approaches / 2`` rotations about the axis): a handle whose sides are walled in by its
    neighbours (in a box, behind a taller object) can still be taken from above.
    """
    c = np.asarray(centre, dtype=float)
    a = unit(np.asarray(axis, dtype=float))
    u, v = horizontal_basis(a)
    toward = c - np.asarray(base, dtype=float)
    toward = toward - (toward @ a) * a
    toward = unit(toward) if np.linalg.norm(toward) > 1e-9 else u
    seen_from = None
    if viewpoint is not None:
        s = c - np.asarray(viewpoint, dtype=float)
        s = s - (s @ a) * a
        seen_from = unit(s) if np.linalg.norm(s) > 1e-9 else None
    up = a if a[2] >= 0 else -a
    # Upright handles are also approached tilted down (the palm then passes above what lies
    # low in front of the handle, often unseen); the fingers still close across the axis.
    tilts = (0.0, SIDE_TILT) if up[2] >= UPRIGHT_Z else (0.0,)
    out: list[GraspPose] = []
    phis = np.arange(n_approaches) * (2 * np.pi / n_approaches)
    ways = [(phi, tilt) for phi in phis for tilt in tilts]
    zs = [np.cos(t) * (np.cos(f) * u + np.sin(f) * v) - np.sin(t) * up for f, t in ways]
    # Every corridor's probes in one lookup: (approaches, probes) whether each is free.
    probes = [corridor_points(c, z, a, radius, gripper) for z in zs]
    frees = np.asarray(is_free(np.vstack(probes))).reshape(len(ways), -1).mean(axis=1)
    for (phi, tilt), z, free_share in zip(ways, zs, frees, strict=True):
        d = np.cos(phi) * u + np.sin(phi) * v
        closing = unit(np.cross(d, up))
        free = float(free_share)
        if free < min_free:
            continue
        score = (
            free
            + _BASE_WEIGHT * float(d @ toward)
            + (_VIEW_WEIGHT * float(d @ seen_from) if seen_from is not None else 0.0)
        )
        # A hand coming from below has the arm under the table: prefer approaches from above.
        score -= _BELOW_PENALTY * max(0.0, float(z[2])) + _TILT_PENALTY * (tilt > 0)
        for y in (closing, -closing):
            T = np.eye(4)
            T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = np.cross(y, z), y, z, c
            P = T.copy()
            P[:3, 3] = c - gripper.pregrasp_distance * z
            out.append(GraspPose(T, P, z, free, score))
    out += _end_grasps(c, a, length, gripper, is_free, min_free, n_approaches // 2)
    out.sort(key=lambda g: -g.score)
    return out


def _end_grasps(
    c: NDArray[np.float64],
    a: NDArray[np.float64],
    length: float,
    gripper: Gripper,
    is_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    min_free: float,
    n_rotations: int,
) -> list[GraspPose]:
    """Grasps from above along the axis, the pads on the handle's upper end (rotations about it)."""
    up = a if a[2] >= 0 else -a
    if up[2] < UPRIGHT_Z:  # a lying handle has no end to take from above
        return []
    z = -up
    tip = c + (0.5 * length - gripper.pad_half_depth - _END_MARGIN) * up
    u, v = horizontal_basis(up)
    out = []
    for phi in np.arange(n_rotations) * (np.pi / n_rotations):  # y and -y close the same way
        x = np.cos(phi) * u + np.sin(phi) * v
        y = np.cross(z, x)
        # The fingers come down on either side of the end: probe the columns they pass through.
        along = np.linspace(
            0.5 * length + _END_CLEARANCE,
            0.5 * length + gripper.pregrasp_distance + _CORRIDOR_BEYOND,
            _CORRIDOR_DEPTHS,
        )
        probes = [c + t * up + side * 0.5 * gripper.max_opening * y for t in along for side in (-1.0, 1.0)]
        free = float(np.mean(is_free(np.asarray(probes))))
        if free < min_free:
            continue
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, tip
        P = T.copy()
        P[:3, 3] = tip - gripper.pregrasp_distance * z
        # Below the side grasps of equal freedom: the pads hold only the end of the handle.
        out.append(GraspPose(T, P, z, free, free - _END_PENALTY))
    return out


def between_fingers(
    T_world_tcp: NDArray[np.float64],
    centre: ArrayLike3,
    axis: ArrayLike3,
    radius: float,
    length: float,
    gripper: Gripper,
    *,
    max_angle_deg: float = 30.0,
) -> bool:
    """Whether a cylinder (``centre``, ``axis``, ``radius``, ``length`` [m]) lies between the open
    fingers of a hand at ``T_world_tcp``, as a side grasp (axis along the tool x) or an end grasp
    (axis along the tool z), within ``max_angle_deg``: where its axis crosses the pads' region it
    is inside the cylinder's length, within the pads' width (x) and depth (z), and leaves room for
    its radius on both sides of the closing direction (y)."""
    R, t = T_world_tcp[:3, :3], T_world_tcp[:3, 3]
    c = R.T @ (np.asarray(centre, dtype=float) - t)
    a = R.T @ unit(np.asarray(axis, dtype=float))
    cos_max = np.cos(np.radians(max_angle_deg))
    if abs(a[0]) >= cos_max:
        k, half = 0, gripper.pad_half_width
    elif abs(a[2]) >= cos_max:
        k, half = 2, gripper.pad_half_depth
    else:
        return False
    # Points of the axis across the pads' extent along it.
    s = (np.linspace(-half, half, _PAD_SAMPLES) - c[k]) / a[k]
    if np.any(np.abs(s) > 0.5 * length):
        return False
    p = c + s[:, None] * a
    return bool(
        np.all(np.abs(p[:, 0]) <= gripper.pad_half_width + 1e-9)
        and np.all(np.abs(p[:, 2]) <= gripper.pad_half_depth + 1e-9)
        and np.all(np.abs(p[:, 1]) + radius <= 0.5 * gripper.max_opening)
    )
