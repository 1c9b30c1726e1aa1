"""Look-at arcs: camera paths that circle the region means while looking at them (SQP starts).

The original started its optimizer by moving the gripper along a line, 5 cm per step, with IK
keeping the camera pointed at the region means. Here the camera centre swings on arcs about a
target (the trace-weighted centroid of the region means, and each mean on its own when there
are several): up over the occluder, left, right and up diagonally at constant distance, straight
toward the target, and up while approaching (:data:`ARC_DIRECTIONS`), at ``step_fraction`` of
the camera step length per step, looking at the target. All arcs are solved together by a batched
damped-least-squares IK on the camera position and viewing axis (roll free), each step starting
from the previous one's joints; the result is made feasible with
:meth:`ExplorationProblem.project`, so it is only an initial guess.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from occlugrasp_cli.belief import ExplorationProblem
from occlugrasp_cli.geometry import METRES_PER_RADIAN

__all__ = ["ARC_DIRECTIONS", "look_at_arcs"]

# (elevation, azimuth, approach) weights of the camera's motion about the target: up, up-left,
# up-right, left, right (arcs at constant distance), straight toward the target, and up while
# approaching.
ARC_DIRECTIONS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (0.7, 0.7, 0.0),
    (0.7, -0.7, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.7, 0.0, 0.7),
)
_UP = np.array([0.0, 0.0, 1.0])
_MAX_ELEVATION = np.radians(80.0)  # keep the arcs short of looking straight down
_APPROACH_MARGIN = 0.1  # [m] approaching arcs stop this far outside the camera's min range
_JACOBIAN_STEP = 1e-6  # [rad] central-difference step of the IK's Jacobian


def _rotate(
    v: NDArray[np.float64], axis: NDArray[np.float64], angle: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Rodrigues: rotate vectors v (K, 3) about unit axes (K, 3) by angles (K,) [rad]."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, axis=1, keepdims=True) * (1 - c)


def _targets(problem: ExplorationProblem) -> NDArray[np.float64]:
    """(P, 3) points to look at: the trace-weighted centroid, then each mean when M > 1."""
    means = problem.means
    weights = np.trace(problem.covariances, axis1=1, axis2=2)
    centroid = (weights[:, None] * means).sum(axis=0) / weights.sum()
    return np.vstack([centroid[None], means]) if len(means) > 1 else centroid[None]


def _camera_waypoints(
    problem: ExplorationProblem, step_fraction: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Camera positions and viewing axes (K, T, 3) of every arc (every target × direction, all
    arcs stepped together)."""
    T = problem.horizon
    p0 = problem.start_pose[:3, 3]
    targets = _targets(problem)
    targets = targets[np.linalg.norm(p0 - targets, axis=1) >= 1e-6]
    D = len(ARC_DIRECTIONS)
    if not len(targets):
        return np.zeros((0, T, 3)), np.zeros((0, T, 3))
    weights = np.tile(np.asarray(ARC_DIRECTIONS, dtype=float), (len(targets), 1))  # (K, 3)
    w_el, w_az, w_in = weights.T
    norm_w = np.linalg.norm(weights, axis=1)
    centre = np.repeat(targets, D, axis=0)  # (K, 3)
    r = p0 - centre
    side = np.cross(r, _UP)
    length = np.linalg.norm(side, axis=1, keepdims=True)
    side = np.where(length < 1e-9, np.array([1.0, 0.0, 0.0]), side / np.maximum(length, 1e-300))
    step = step_fraction * problem.step_length  # [m] of camera travel per step
    closest = problem.camera.min_range + _APPROACH_MARGIN  # approach no closer than this [m]
    positions, axes = np.empty((len(r), T, 3)), np.empty((len(r), T, 3))
    for t in range(T):
        distance = np.linalg.norm(r, axis=1)
        axis_el = np.cross(r, _UP)
        norm_el = np.linalg.norm(axis_el, axis=1, keepdims=True)
        axis_el = np.where(norm_el > 1e-9, axis_el / np.maximum(norm_el, 1e-300), side)
        # Rotating r about r × up turns it toward (r × up) × r = |r|²·up − (r·up)·r: up.
        elevation = np.arcsin(np.clip(r[:, 2] / distance, -1.0, 1.0))
        el = np.where(elevation < _MAX_ELEVATION, w_el, 0.0)
        omega = el[:, None] * axis_el + w_az[:, None] * _UP
        turn = np.linalg.norm(omega, axis=1)
        turning = turn > 0
        if np.any(turning):
            angle = step * turn[turning] / norm_w[turning] / distance[turning]
            r[turning] = _rotate(r[turning], omega[turning] / turn[turning, None], angle)
        shorter = np.maximum(distance - step * w_in / norm_w, np.minimum(closest, distance))
        r = np.where((w_in > 0)[:, None], r * (shorter / distance)[:, None], r)
        positions[:, t] = centre + r
        axes[:, t] = -r / np.linalg.norm(r, axis=1, keepdims=True)
    return positions, axes


def look_at_arcs(
    problem: ExplorationProblem,
    *,
    step_fraction: float = 0.95,
    iterations: int = 4,
    damping: float = 1e-4,
) -> NDArray[np.float64]:
    """Control sequences (K, T, n) [rad] that follow the look-at arcs (already projected feasible).

    Args:
        problem: the exploration problem (start, step length, limits, region means).
        step_fraction: camera travel per step as a share of the step length.
        iterations: damped least-squares iterations per step.
        damping: λ of the step (JᵀJ + λI)⁻¹ [m²].
    """
    positions, axes = _camera_waypoints(problem, step_fraction)
    K, T = positions.shape[:2]
    n = problem.n_joints
    robot = problem.robot
    q = np.repeat(problem.start[None], K, axis=0)
    joints = np.empty((K, T, n))
    idx = np.arange(n)
    h = _JACOBIAN_STEP
    for t in range(T):
        target = np.concatenate([positions[:, t], METRES_PER_RADIAN * axes[:, t]], axis=1)  # (K, 6)
        # Projected Gauss–Newton: each step stays inside the joint limits and the control box
        # around the previous step's joints, so joints that hit the box leave the rest to others.
        low = np.maximum(problem.joint_lower, q - problem.control_bound)
        high = np.minimum(problem.joint_upper, q + problem.control_bound)
        for _ in range(iterations):
            batch = np.repeat(q[:, None], 2 * n + 1, axis=1)
            batch[:, 1 + idx, idx] += h
            batch[:, 1 + n + idx, idx] -= h
            poses = robot.T_world_camera(batch.reshape(-1, n)).reshape(K, 2 * n + 1, 4, 4)
            feature = np.concatenate([poses[..., :3, 3], METRES_PER_RADIAN * poses[..., :3, 2]], axis=-1)
            error = feature[:, 0] - target  # (K, 6)
            J = np.swapaxes((feature[:, 1 : 1 + n] - feature[:, 1 + n :]) / (2 * h), 1, 2)  # (K, 6, n)
            JtJ = np.swapaxes(J, 1, 2) @ J + damping * np.eye(n)
            dq = np.linalg.solve(JtJ, -(np.swapaxes(J, 1, 2) @ error[..., None]))[..., 0]
            q = np.clip(q + dq, low, high)
        joints[:, t] = q
    controls = np.diff(
        np.concatenate([np.repeat(problem.start[None, None], K, axis=0), joints], axis=1), axis=1
    )
    return problem.project(controls)
