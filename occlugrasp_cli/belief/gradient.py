"""The cost's central-difference gradient taken per camera pose
(:meth:`ExplorationProblem.cost_and_gradient`).

The cost is a sum of per-pose terms (the information each camera pose adds, its clearance
penalties) chained through the running information sums, so the differences are taken in the
joints x₁ … x_T — each perturbed joint vector changes one pose: 2·T·n + T poses instead of
(2·T·n + 1)·T — and carried to the controls by the chain rule (x_t = x₀ + Σ_{s<t} u_s:
∂c/∂u_s = Σ_{t>s} ∂c/∂x_t); the control term's gradient is exact.

Only the sigmoid's slope changes between the gradients the SQP takes at the start of its
continuation stages, usually at the same controls (a stage that took no step): what the poses
see of the regions (signed distances, ρ, noise) and their penalties are kept for the last
controls and reused, so such a gradient costs the visibility and the information only. The
values are the same bits as recomputed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from occlugrasp_cli.belief.camera import camera_poses
from occlugrasp_cli.belief.ekf import information_increment, trace_of_inverse
from occlugrasp_cli.belief.projection import rollout
from occlugrasp_cli.belief.visibility import visibility

if TYPE_CHECKING:
    from occlugrasp_cli.belief.problem import ExplorationProblem

__all__ = ["per_step_gradient"]


def _pose_terms(
    problem: ExplorationProblem, u: NDArray[np.float64], h: float
) -> tuple[NDArray[np.float64], ...]:
    """For controls u (T, n) and step h [rad]: the poses' rotations R (P, 3, 3), sd, ρ (P, M) [m],
    noise variances (P, M, 3) [m²] and penalties (P,) of x₁ … x_T and then every x_t ± h·e_j
    (P = T + 2·T·n), from the problem's one-entry cache when u and h are the last ones."""
    key = (u.tobytes(), float(h))
    cached = problem._pose_cache
    if cached is not None and cached[0] == key:
        return cached[1]
    n = problem.n_joints
    x = rollout(problem.start, u[None])[0, 1:]  # (T, n) x₁ … x_T
    idx = np.arange(n)
    moved = np.repeat(x[:, None], 2 * n, axis=1)  # (T, 2n, n): +h·e_j, then −h·e_j
    moved[:, idx, idx] += h
    moved[:, n + idx, idx] -= h
    q = np.concatenate([x, moved.reshape(-1, n)])
    poses = camera_poses(problem.robot, q)
    R, o = poses[:, :3, :3], poses[:, :3, 3]
    sd, rho, var = problem._geometry(R[None], o[None])
    height, box_distance = problem._clearances(o[None])
    penalty = problem._penalty_per_pose(len(q), height, box_distance)[0]  # (P,)
    terms = (R, sd[0], rho[0], var[0], penalty)
    problem._pose_cache = (key, terms)  # one assignment: a reader sees a whole entry
    return terms


def per_step_gradient(
    problem: ExplorationProblem, u: NDArray[np.float64], slope: float, h: float
) -> tuple[float, NDArray[np.float64]]:
    """Cost and gradient (T, n) at controls u (T, n) [rad] and slope α [1/m], differencing each
    pose's terms with step h [rad] (see the module docstring); the problem has regions."""
    T, n = problem.shape
    R, sd, rho, var, penalty = _pose_terms(problem, u, h)
    delta = visibility(sd, rho, slope)
    # Each pose's information (P, M, 3, 3), batched as the cost's evaluation batches it (same bits).
    increment = information_increment(R[None, :, None], var[None], delta[None])[0]
    base, other = increment[:T], increment[T:].reshape(T, 2 * n, *increment.shape[1:])
    running = problem._information0 + np.cumsum(base, axis=0)  # (T, M, 3, 3)
    trace = trace_of_inverse(running)  # (T, M)
    opts = problem.options
    f0 = float(opts.control_weight * np.sum(u * u) + opts.trace_weight * trace.sum() + penalty[:T].sum())
    # Perturbing x_s changes the running information at t ≥ s by (new − old increment at s).
    later = np.tril(np.ones((T, T), dtype=bool))[:, :, None, None]  # (t, s, ·, ·): t ≥ s
    changed = running[:, None, None] + (other - base[:, None])[None]  # (t, s, 2n, M, 3, 3)
    change_trace = trace_of_inverse(changed) - trace[:, None, None]  # (t, s, 2n, M)
    change_trace = np.where(later, change_trace, 0.0)
    change = opts.trace_weight * change_trace.sum(axis=(0, 3)) + (
        penalty[T:].reshape(T, 2 * n) - penalty[:T, None]
    )
    gx = (change[:, :n] - change[:, n:]) / (2 * h)  # (T, n) ∂c/∂x_{s+1}
    gu = np.cumsum(gx[::-1], axis=0)[::-1] + 2.0 * opts.control_weight * u
    return f0, gu
