"""Joint-space dynamics x_{t+1} = x_t + u_t, and feasible controls by clipping and scaling.

Step by step, for all N sequences at once: u_t is clipped to the joint limits and, if the camera
would then move more than the step length, scaled down until it moves 99.9–100 % of it (regula
falsi on the scale, a few FK calls; a scale that is not found keeps the best feasible one, at
worst u_t = 0). Scaling keeps the control box and the joint limits, which are convex.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal, overload

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from occlugrasp_cli.robot import RobotModel

__all__ = ["PROJECT_ITERATIONS", "project_controls", "rollout", "scale_to_step"]

PROJECT_ITERATIONS = 6  # regula falsi steps (one FK call each) on a step's scale
_STEP_TOLERANCE = 1e-3  # a scaled step moves the camera at least (1 − this) of the step length
_LIMIT_SLACK = 1e-12  # [rad] rounding a cumulative sum may put a joint past its limit


def rollout(start: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Joints (N, T + 1, n) [rad] reached from ``start`` (n,) by controls ``u`` (N, T, n) [rad]."""
    N, T, n = u.shape
    X = np.empty((N, T + 1, n))
    X[:, 0] = start
    np.cumsum(u, axis=1, out=X[:, 1:])
    X[:, 1:] += start
    return X


def project_controls(
    robot: RobotModel,
    u: NDArray[np.float64],
    start: NDArray[np.float64],
    joint_limits: tuple[NDArray[np.float64], NDArray[np.float64]],
    step_length: float,
) -> NDArray[np.float64]:
    """Controls (N, T, n) [rad] from ``u`` (N, T, n) (within the control box) that keep the joints
    within ``joint_limits`` (lower, upper (n,) [rad]) and the camera's steps within ``step_length`` [m]."""
    lower, upper = joint_limits
    N, T, n = u.shape
    # Fast path: already feasible (typical for SQP steps), checked with one FK call.
    X = rollout(start, u)
    inside = np.all(X[:, 1:] >= lower - _LIMIT_SLACK) and np.all(X[:, 1:] <= upper + _LIMIT_SLACK)
    p_start = None
    if inside:
        p = robot.T_world_camera(X.reshape(-1, n))[:, :3, 3].reshape(N, -1, 3)
        if np.all(np.linalg.norm(np.diff(p, axis=1), axis=-1) <= step_length):
            return u
        p_start = p[:, 0]  # the same bits as another FK call of the start (FK is batch-invariant)
    out = np.empty_like(u)
    x = np.repeat(start[None], N, axis=0)
    if p_start is None:
        p_start = np.repeat(robot.T_world_camera(start)[None, :3, 3], N, axis=0)
    p_prev = p_start
    for t in range(T):
        x_new = np.clip(x + u[:, t], lower, upper)
        step = x_new - x
        p = robot.T_world_camera(x_new)[:, :3, 3]
        length = np.linalg.norm(p - p_prev, axis=1)
        over = np.flatnonzero(length > step_length)
        if len(over):
            scale, p_scaled = scale_to_step(
                robot, x[over], step[over], p_prev[over], length[over], step_length, positions=True
            )
            step[over] *= scale[:, None]
            x_new[over] = x[over] + step[over]
            # The camera at the scaled step, as scale_to_step computed it (forward kinematics gives
            # the same bits whatever the batch; one FK call fewer per step).
            p[over] = p_scaled
        out[:, t] = step
        x = x_new
        p_prev = p
    return out


@overload
def scale_to_step(
    robot: RobotModel,
    x: NDArray[np.float64],
    step: NDArray[np.float64],
    p_prev: NDArray[np.float64],
    length: NDArray[np.float64],
    limit: float,
    *,
    positions: Literal[False] = False,
) -> NDArray[np.float64]: ...


@overload
def scale_to_step(
    robot: RobotModel,
    x: NDArray[np.float64],
    step: NDArray[np.float64],
    p_prev: NDArray[np.float64],
    length: NDArray[np.float64],
    limit: float,
    *,
    positions: Literal[True],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...


def scale_to_step(
    robot: RobotModel,
    x: NDArray[np.float64],
    step: NDArray[np.float64],
    p_prev: NDArray[np.float64],
    length: NDArray[np.float64],
    limit: float,
    *,
    positions: bool = False,
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Scales s (K,) in [0, 1) with camera displacement ‖p(x + s·step) − p_prev‖ in
    [(1 − 1e-3)·ℓ, ℓ] (ℓ = ``limit`` [m]; ``length`` (K,) the displacement at s = 1), by regula
    falsi (Illinois) on s from the bracket [0, 1]; always on the feasible side (0 when nothing
    better is found). With ``positions``, also the camera positions (K, 3) [m] at x + s·step
    (``robot.T_world_camera``'s, without another call; ``p_prev`` must be the camera at x)."""
    lo_s, lo_f = np.zeros(len(x)), np.full(len(x), -limit)  # f(s) = displacement − ℓ
    lo_p = np.array(p_prev, dtype=float)  # the camera at lo_s: at s = 0, where it was (p_prev is its FK)
    hi_s, hi_f = np.ones(len(x)), length - limit
    side = np.zeros(len(x))  # which end moved last (Illinois: halve the other one's f)
    for _ in range(PROJECT_ITERATIONS):
        todo = lo_f < -_STEP_TOLERANCE * limit
        if not np.any(todo):
            break
        s = lo_s - lo_f * (hi_s - lo_s) / (hi_f - lo_f)
        s = np.where(todo, np.clip(s, lo_s + 1e-12, hi_s - 1e-12), lo_s)
        p = robot.T_world_camera(x + s[:, None] * step)[:, :3, 3]
        f = np.linalg.norm(p - p_prev, axis=1) - limit
        below = todo & (f <= 0)
        above = todo & (f > 0)
        hi_f = np.where(below & (side < 0), 0.5 * hi_f, hi_f)
        lo_f = np.where(above & (side > 0), 0.5 * lo_f, lo_f)
        lo_s, lo_f = np.where(below, s, lo_s), np.where(below, f, lo_f)
        lo_p = np.where(below[:, None], p, lo_p)
        hi_s, hi_f = np.where(above, s, hi_s), np.where(above, f, hi_f)
        side = np.where(below, -1.0, np.where(above, 1.0, side))
    return (lo_s, lo_p) if positions else lo_s
