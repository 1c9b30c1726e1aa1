"""The exploration problem's inputs, checked: start joints within the limits, regions as Gaussians."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.robot import RobotModel

__all__ = ["checked_regions", "checked_start_joints"]


def checked_start_joints(robot: RobotModel, start_joints: ArrayLike) -> NDArray[np.float64]:
    """x₀ (n,) [rad], refused unless n finite angles within the joint limits (naming the joints)."""
    n = robot.n_joints
    x0 = np.array(start_joints, dtype=float)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise BeliefError(f"start joints must be {n} finite angles [rad], got shape {x0.shape}")
    bad = robot.limits.violations(x0)
    if bad:
        raise BeliefError("start joints outside the joint limits: " + "; ".join(bad))
    return x0


def checked_regions(
    means: ArrayLike, covariances: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Region means (M, 3) [m] and covariances (M, 3, 3) [m²], refused unless finite, as many, and
    each covariance symmetric positive definite."""
    mu = np.array(means, dtype=float).reshape(-1, 3)
    cov = np.array(covariances, dtype=float).reshape(-1, 3, 3)
    if len(mu) != len(cov):
        raise BeliefError(f"{len(mu)} region means for {len(cov)} covariances")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))):
        raise BeliefError("region means and covariances must be finite")
    if len(cov) and (
        not np.allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-12) or np.min(np.linalg.eigvalsh(cov)) <= 0
    ):
        raise BeliefError("region covariances must be symmetric positive definite")
    return mu, cov
