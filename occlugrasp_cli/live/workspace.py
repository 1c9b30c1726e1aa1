"""Where a run's map and checks reach: the arm's workspace (the map's default bounds) and boxes
around the arm's motions and the handles, and the configurations the arm was in."""

from __future__ import annotations

import functools
import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane
from ..mapping import Bounds, TsdfMap
from ..robot import ArmGeometry, RobotModel

__all__ = [
    "GRASP_MARGIN",
    "grasp_region",
    "handle_key",
    "inside_map",
    "spread",
    "swept_box",
    "workspace_bounds",
]

GRASP_MARGIN = 0.3  # [m] around the arm and the handles: the map the grasp planner avoids
_REACH_SAMPLES = 4000  # random joint samples whose camera and tool positions span the reach
_LOOK_AHEAD = 0.7  # [m] along the start camera's optical axis: the point it looks at
_SECTOR = 50.0  # [deg] either side of that point's azimuth about the base: the reach kept
_BASE_CLEAR = 0.1  # [m] from the base's vertical axis: closer, the arm reaches over itself
_BELOW_TABLE = 0.03  # [m] how far below the table (or the base) the map goes
_AROUND_CAMERA = 0.1  # [m] the start camera's box, always inside the map
_SWEEP_STEPS = 5  # samples per step of a motion whose swept box is taken


def workspace_bounds(
    robot: RobotModel, tool_frame: str, table: Plane | None, T_world_camera: NDArray[np.float64]
) -> tuple[Bounds, str]:
    """The arm's reachable workspace above the table, in front of the camera's start pose.

    Camera and tool positions of 4000 random joint samples, kept within ±50° of the azimuth about
    the base of the point the start camera looks at, from 3 cm below the table (or the base) up;
    the shorter sides are then grown to the longest (the map's volume is a cube of it anyway).
    """
    q = robot.limits.sample(np.random.default_rng(0), _REACH_SAMPLES)
    pts = np.concatenate([robot.T_world_camera(q)[:, :3, 3], robot.T_world_frame(q, tool_frame)[:, :3, 3]])
    # The sector around the point the camera looks at (0.7 m along its optical axis).
    look = T_world_camera[:3, 3] + _LOOK_AHEAD * T_world_camera[:3, 2]
    az0 = math.atan2(look[1], look[0])
    az = np.arctan2(pts[:, 1], pts[:, 0])
    near = np.abs((az - az0 + np.pi) % (2 * np.pi) - np.pi) <= np.radians(_SECTOR)
    near &= np.hypot(pts[:, 0], pts[:, 1]) >= _BASE_CLEAR
    z0 = float(-table.d) if table is not None else 0.0
    near &= pts[:, 2] >= z0 - _BELOW_TABLE
    p = np.vstack([pts[near], T_world_camera[:3, 3] + _AROUND_CAMERA, T_world_camera[:3, 3] - _AROUND_CAMERA])
    lo3, hi3 = p.min(axis=0), p.max(axis=0)
    lo3[2] = z0 - _BELOW_TABLE
    # The map's volume is a cube of its longest side: up to that side, the shorter ones grow for
    # nothing, the horizontal ones toward the base (plans may look from above it), the height up.
    side = float(np.max(hi3 - lo3))
    for axis in (0, 1):
        spare = side - (hi3[axis] - lo3[axis])
        down = spare if lo3[axis] > 0 else (0.0 if hi3[axis] < 0 else 0.5 * spare)
        lo3[axis], hi3[axis] = lo3[axis] - down, hi3[axis] + spare - down
    hi3[2] = min(float(pts[:, 2].max()), lo3[2] + side)
    why = (
        "the camera's and tool's reach within ±50° of the start view, "
        + (f"from 3 cm below the table (z = {z0:.3f} m)" if table is not None else "from 3 cm below the base")
        + " up to the reach; the shorter sides grown to the longest (toward the base)"
    )
    return Bounds(tuple(lo3.round(3)), tuple(hi3.round(3))), why


def handle_key(centre: NDArray[np.float64]) -> tuple[float, ...]:
    """A handle's centre (3,) [m] as a dict key: rounded to 0.1 mm."""
    return tuple(np.round(np.asarray(centre, dtype=float), 4).tolist())


def swept_box(
    geometry: ArmGeometry, joints: NDArray[np.float64], margin: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lo, hi) [m] around the arm's collision shapes (their bounding spheres) along ``joints``
    (K, n), densified, ± ``margin``."""
    q = np.asarray(joints, dtype=float)
    steps = [np.linspace(a, b, _SWEEP_STEPS + 1)[:-1] for a, b in itertools.pairwise(q)]
    dense = np.vstack([*steps, q[-1:]])
    centre, radius = _bounding_spheres(geometry)
    T = geometry.placements(dense)  # (K, S, 4, 4)
    c = np.einsum("ksij,sj->ksi", T[..., :3, :3], centre) + T[..., :3, 3]
    lo = (c - radius[:, None]).reshape(-1, 3).min(axis=0)
    hi = (c + radius[:, None]).reshape(-1, 3).max(axis=0)
    return lo - margin, hi + margin


@functools.lru_cache(maxsize=8)
def _bounding_spheres(geometry: ArmGeometry) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each shape's bounding sphere in its own frame: centres (S, 3) [m], radii (S,) [m]."""
    centre, radius = [], []
    for g in geometry.geometries:
        g.computeLocalAABB()
        centre.append(np.asarray(g.aabb_center, dtype=float))
        radius.append(float(g.aabb_radius))
    return np.asarray(centre), np.asarray(radius)


def grasp_region(
    geometry: ArmGeometry, q: NDArray[np.float64], handles: Any
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lo, hi) [m]: the arm now and every handle, ± :data:`GRASP_MARGIN` (where a transit and
    approach go; the safety check then covers the planned trajectory's own swept box)."""
    lo, hi = swept_box(geometry, q[None], 0.0)
    c = np.asarray([h.centre for h in handles]).reshape(-1, 3)
    return np.minimum(lo, c.min(axis=0)) - GRASP_MARGIN, np.maximum(hi, c.max(axis=0)) + GRASP_MARGIN


def spread(qs: list[NDArray[np.float64]], step: float = 0.05, most: int = 80) -> NDArray[np.float64]:
    """Configurations (K, n) the arm was in, at least ``step`` [rad] apart (the last always kept)."""
    kept = [qs[0]]
    for q in qs[1:]:
        if np.max(np.abs(q - kept[-1])) >= step:
            kept.append(q)
    kept.append(qs[-1])
    out = np.asarray(kept)
    if len(out) > most:
        out = np.vstack([out[np.linspace(0, len(out) - 2, most - 1).astype(int)], out[-1:]])
    return out


def inside_map(robot: RobotModel, joints: NDArray[np.float64], m: TsdfMap, margin: float = 0.05) -> int:
    """How many steps of ``joints`` (k + 1, n) keep the camera inside the map, ``margin`` [m] from its faces."""
    p = robot.T_world_camera(joints)[:, :3, 3]
    lo, hi = np.asarray(m.bounds.lo) + margin, np.asarray(m.bounds.hi) - margin
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    for k in range(1, len(joints)):
        if not inside[k]:
            return k - 1
    return len(joints) - 1
