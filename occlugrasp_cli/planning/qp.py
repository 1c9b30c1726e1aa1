"""The SQP's trust-region QP subproblem, written once per problem shape in cvxpy (DPP) for Clarabel.

For controls z (k = T·n, flattened) and a step d::

    minimize    gᵀd + ½‖Lᵀd‖²                     (B = L Lᵀ, the quasi-Newton Hessian)
    subject to  lb ≤ d ≤ ub                         control box ∩ trust box
                jl ≤ C d ≤ ju                       joint limits ∩ trust box on the joints (C: cumulative sums)
                ‖G_t d + h_t‖ ≤ ℓ,  t = 0 … T − 1   camera step, linearized (optional)

Every number that changes between solves is a cvxpy ``Parameter`` and enters affinely (``Lᵀ``
as a Parameter times the variable, inside ``sum_squares``: ``quad_form`` with a Parameter matrix
is not DPP), so cvxpy compiles the problem once and each solve only re-applies the parameters.
Compiled problems are cached by (T, n, with camera step) for the life of the process.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

__all__ = ["CLARABEL_SETTINGS", "QPResult", "TrustRegionQP", "qp_bytes"]

# Clarabel's defaults are 1e-8; a trust-region step needs far less (the step is re-evaluated and
# accepted on the true cost), and 1e-6 saves about a quarter of the solve time.
CLARABEL_SETTINGS: dict[str, float] = {
    "tol_gap_abs": 1e-6,
    "tol_gap_rel": 1e-6,
    "tol_feas": 1e-6,
    "tol_ktratio": 1e-5,
}

_CACHE: dict[tuple[int, int, bool], TrustRegionQP] = {}
_LOCK = threading.Lock()


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP solve: ``ok``; ``step`` (k,) [rad] (zeros when not ok); cvxpy ``status``;
    ``predicted`` decrease −(gᵀd + ½dᵀBd) of the quadratic model (0 when not ok)."""

    ok: bool
    step: NDArray[np.float64]
    status: str
    predicted: float


def qp_bytes(k: int) -> float:
    """Estimated peak memory [B] of compiling the QP for ``k`` controls (fitted to measurements)."""
    return 1.4e9 * (k / 140) ** 4


class TrustRegionQP:
    """The parametrized QP of one problem shape; use :meth:`get` to share compiled instances."""

    def __init__(self, horizon: int, n_joints: int, camera_step: bool) -> None:
        T, n = horizon, n_joints
        k = T * n
        from occlugrasp_cli.limits import PLAN_GIB

        # cvxpy's canonicalization of the k×k Parameter grows like k⁴ (measured: 0.15 GB at
        # k = 84, 1.4 GB at k = 140; > 8 GB at T = 50 on 7 joints): refuse before compiling.
        PLAN_GIB.check(
            qp_bytes(k) / 2**30,
            f"the optimizer for {T} steps of {n} joints",
            hint="lower --horizon (or use --method sample)",
        )
        self.horizon, self.n_joints, self.camera_step = T, n, camera_step
        self.cumulative = np.kron(np.tril(np.ones((T, T))), np.eye(n))  # x_{1..T} = x0 + C z
        d = cp.Variable(k)
        self._d = d
        self.Lt = cp.Parameter((k, k))
        self.g = cp.Parameter(k)
        self.lb = cp.Parameter(k)
        self.ub = cp.Parameter(k)
        self.jl = cp.Parameter(k)
        self.ju = cp.Parameter(k)
        Cd = self.cumulative @ d
        constraints = [d >= self.lb, d <= self.ub, Cd >= self.jl, Cd <= self.ju]
        # One Parameter for all T linearized steps (fewer Parameters: less cvxpy overhead per solve).
        self.G = cp.Parameter((3 * T, k))
        self.h = cp.Parameter(3 * T)
        self.step_length = cp.Parameter(nonneg=True)
        if camera_step:
            moved = self.G @ d + self.h
            constraints += [cp.norm(moved[3 * t : 3 * t + 3]) <= self.step_length for t in range(T)]
        objective = cp.Minimize(self.g @ d + 0.5 * cp.sum_squares(self.Lt @ d))
        self.problem = cp.Problem(objective, constraints)
        assert self.problem.is_dpp()
        self.solves = 0

    @classmethod
    def get(cls, horizon: int, n_joints: int, camera_step: bool) -> TrustRegionQP:
        """The compiled QP for this shape (built on first use, then shared; not thread-safe to solve)."""
        key = (int(horizon), int(n_joints), bool(camera_step))
        with _LOCK:
            qp = _CACHE.get(key)
            if qp is None:
                qp = _CACHE[key] = cls(*key)
        return qp

    def solve(
        self,
        gradient: NDArray[np.float64],
        hessian_factor_t: NDArray[np.float64],
        bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
        joint_bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
        camera_step: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None,
    ) -> QPResult:
        """Solve for the step.

        Args:
            gradient: (k,) g.
            hessian_factor_t: (k, k) Lᵀ with B = L Lᵀ.
            bounds: (lb, ub), each (k,), on the step d [rad]; lb ≤ 0 ≤ ub.
            joint_bounds: (jl, ju), each (k,), on the joint change C d [rad].
            camera_step: (G (T, 3, k), h (T, 3), ℓ [m]) when built with ``camera_step``.
        """
        self.g.value = gradient
        self.Lt.value = hessian_factor_t
        self.lb.value, self.ub.value = bounds
        self.jl.value, self.ju.value = joint_bounds
        if self.camera_step:
            assert camera_step is not None
            G, h, length = camera_step
            self.G.value = G.reshape(3 * self.horizon, -1)
            self.h.value = h.reshape(-1)
            self.step_length.value = float(length)
        self.solves += 1
        try:
            self.problem.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            return QPResult(False, np.zeros(len(gradient)), f"solver error: {exc}", 0.0)
        status = str(self.problem.status)
        step = self._d.value
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or step is None or not np.all(np.isfinite(step)):
            return QPResult(False, np.zeros(len(gradient)), status, 0.0)
        step = np.clip(np.asarray(step, dtype=float), bounds[0], bounds[1])
        model = gradient @ step + 0.5 * float(np.sum((hessian_factor_t @ step) ** 2))
        return QPResult(True, step, status, -model)
