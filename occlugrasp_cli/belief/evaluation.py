"""What evaluating a batch of trajectories gives (:class:`Evaluation`), and how many to evaluate at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["ROW_STEPS", "Evaluation", "rows_per_chunk"]


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Everything the cost of a batch of N trajectories is made of (T steps, M regions, n joints).

    Attributes:
        cost: (N,) total cost.
        control_cost: (N,) α_u Σ‖uₜ‖².
        trace_cost: (N,) β Σₜ Σₘ tr(Σᵐₜ₊₁).
        penalty: (N,) clearance penalties.
        joints: (N, T + 1, n) x₀ … x_T [rad].
        camera_poses: (N, T + 1, 4, 4) T_world_camera [m].
        trace: (N, T + 1, M) tr(Σᵐₜ) [m²], t = 0 … T.
        covariance: (N, T + 1, M, 3, 3) Σᵐₜ [m²].
        signed_distance: (N, T, M) sd_visible of each region mean at x₁ … x_T [m].
        rho: (N, T, M) centring term [m].
        visibility: (N, T, M) δ at the evaluation slope.
        violation: (N,) largest violation of any hard constraint (0 when feasible) [m or rad].
        slope: the α used [1/m].
    """

    cost: NDArray[np.float64]
    control_cost: NDArray[np.float64]
    trace_cost: NDArray[np.float64]
    penalty: NDArray[np.float64]
    joints: NDArray[np.float64]
    camera_poses: NDArray[np.float64]
    trace: NDArray[np.float64]
    covariance: NDArray[np.float64]
    signed_distance: NDArray[np.float64]
    rho: NDArray[np.float64]
    visibility: NDArray[np.float64]
    violation: NDArray[np.float64]
    slope: float


ROW_STEPS = 10_000  # sequences × steps evaluated at once: 2000 × 5, the sampler's measured chunk


def rows_per_chunk(horizon: int) -> int:
    """How many control sequences of ``horizon`` steps to evaluate in one batched call."""
    return max(1, ROW_STEPS // max(int(horizon), 1))
