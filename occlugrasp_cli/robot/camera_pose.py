"""Camera poses: a ROS optical camera frame placed at a point and looking at another one."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.errors import RobotError

__all__ = ["look_at"]


def look_at(
    position_world: ArrayLike, target_world: ArrayLike, up_world: ArrayLike = (0.0, 0.0, 1.0)
) -> NDArray[np.float64]:
    """Pose of a camera (ROS optical frame) at ``position_world`` looking at ``target_world``.

    +z points at the target, +x to the image's right, +y down; the image's up (−y) is as close
    to ``up_world`` as possible, so x is horizontal for the default up. Looking along ``up_world``
    (or against it) leaves the roll undefined; then the world x axis (or y, if x is the viewing
    axis) takes the place of ``up_world``.

    Args:
        position_world: (3,) camera position [m].
        target_world: (3,) point to look at [m].
        up_world: (3,) direction the image's up should follow (any length but 0).

    Returns:
        (4, 4) T_world_camera [m], right-handed.

    Raises:
        RobotError: the points coincide, or an input is not three finite numbers / up is zero.
    """
    p = np.asarray(position_world, dtype=float)
    t = np.asarray(target_world, dtype=float)
    up = np.asarray(up_world, dtype=float)
    for name, v in (("position_world", p), ("target_world", t), ("up_world", up)):
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise RobotError(f"look_at: {name} must be 3 finite numbers, got shape {v.shape}")
    forward = t - p
    distance = float(np.linalg.norm(forward))
    if distance < 1e-12:
        raise RobotError(
            "look_at: the camera position and the target coincide; the view direction is undefined"
        )
    if float(np.linalg.norm(up)) == 0.0:
        raise RobotError("look_at: up_world must not be the zero vector")
    z = forward / distance
    candidates = (up / np.linalg.norm(up), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    for candidate in candidates:
        x = np.cross(z, candidate)  # looking along +X with up +Z: x = -Y, the image's right
        norm = float(np.linalg.norm(x))
        if norm > 1e-9:
            break
    x /= norm
    y = np.cross(z, x)  # down
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T
