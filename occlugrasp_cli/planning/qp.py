"""The SQP's trust-region QP subproblem, written once per problem shape in cvxpy (DPP) for Clarabel.

For controls z (k = T·n, flattened) and a step d::

    minimize    gᵀd + ½‖Lᵀd‖²                     (B = L Lᵀ, the quasi-Newton Hessian)
    subject to  lb ≤ d ≤ ub                         control box ∩ trust box
                jl ≤ C d ≤ ju                       joint limits ∩ trust box on the joints (C: cumulative sums)
                ‖G_t d + h_t‖ ≤ ℓ,  t = 0 … T − 1   camera step, linearized (optional)

Two backends solve the same QP with the same solver. ``"clarabel"`` (the default) hands Clarabel
the matrices directly: P = B (upper triangle), the box and joint rows as one nonnegative cone
(their sparse pattern built once per shape) and one 4-dimensional second-order cone per camera
step; one Clarabel solver per shape and plan takes each solve's numbers (``update``: no new
setup). ``"cvxpy"`` is the cvxpy (DPP) formulation it replaced, kept as the reference the tests
compare against: every number that changes between solves is a ``Parameter`` entering affinely (``Lᵀ`` times the variable inside ``sum_squares``: ``quad_form``
with a Parameter matrix is not DPP), compiled once. Measured by bench/bench_plan.py --baseline
(69 problems, the 2-core machine under load): 8.7 ms per solve through cvxpy, 2.8 ms directly
(most of it Clarabel's own solve), the same steps within the solver tolerance.
Compiled problems are cached by (T, n, with camera step, backend) for the life of the process.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import clarabel  # type: ignore[import-untyped]
import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["CLARABEL_SETTINGS", "QP_BACKENDS", "QPResult", "TrustRegionQP", "qp_bytes"]

QP_BACKENDS = ("clarabel", "cvxpy")

# Clarabel's defaults are 1e-8; a trust-region step needs far less (the step is re-evaluated and
# accepted on the true cost), and 1e-6 saves about a quarter of the solve time. Without iterative
# refinement of the KKT solves a QP takes a third less time (issue 17, 53 QPs of three bench
# problems: 2.4 → 1.6 ms); the steps moved by ≤ 9e-6 rad, inside these tolerances, and on the 39
# problems of bench_plan.py --seeds 6 every plan made the same QP solves, its joints within
# 2.4e-5 rad and its cost within 2.3e-7 (relative) of those with refinement.
CLARABEL_SETTINGS: dict[str, float | bool] = {
    "tol_gap_abs": 1e-6,
    "tol_gap_rel": 1e-6,
    "tol_feas": 1e-6,
    "tol_ktratio": 1e-5,
    "iterative_refinement_enable": False,
}

_CACHE: dict[tuple[int, int, bool, str], TrustRegionQP] = {}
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

    def __init__(self, horizon: int, n_joints: int, camera_step: bool, backend: str = "clarabel") -> None:
        if backend not in QP_BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r}; valid: {', '.join(QP_BACKENDS)}")
        T, n = horizon, n_joints
        k = T * n
        from occlugrasp_cli.limits import PLAN_GIB

        # cvxpy's canonicalization of the k×k Parameter grows like k⁴ (measured: 0.15 GB at
        # k = 84, 1.4 GB at k = 140; > 8 GB at T = 50 on 7 joints): refuse before compiling.
        # (The direct backend needs far less; the same conservative limit is kept for both.)
        PLAN_GIB.check(
            qp_bytes(k) / 2**30,
            f"the optimizer for {T} steps of {n} joints",
            hint="lower --horizon (or use --method sample)",
        )
        self.horizon, self.n_joints, self.camera_step, self.backend = T, n, camera_step, backend
        self.cumulative = np.kron(np.tril(np.ones((T, T))), np.eye(n))  # x_{1..T} = x0 + C z
        self.solves = 0
        if backend == "clarabel":
            self._build_direct(k)
        else:
            self._build_cvxpy(k)

    def _build_direct(self, k: int) -> None:
        """The fixed parts of Clarabel's A d + s = b, s ∈ K: rows [I; −I; C; −C] (nonnegative
        cone), then per camera step [0; −G_t] (second-order cone of dimension 4)."""
        T = self.horizon
        eye = np.eye(k)
        linear = np.vstack([eye, -eye, self.cumulative, -self.cumulative])  # (4k, k)
        self._linear = linear
        self._cones: list[Any] = [clarabel.NonnegativeConeT(4 * k)]
        if self.camera_step:
            self._cones += [clarabel.SecondOrderConeT(4) for _ in range(T)]
        # P's upper triangle in CSC order (column j: rows 0 … j), every entry kept, as the COO
        # conversion did: built from these indices without scipy's conversion each solve.
        cols, rows = np.tril_indices(k)
        self._upper = (rows, cols)
        self._upper_ptr = np.concatenate([[0], np.cumsum(np.arange(1, k + 1))])
        # A's pattern, fixed for the shape: the linear rows' nonzeros and, per camera step t, rows
        # 1–3 of its block over the controls u_0 … u_t that move the camera by then. A fixed
        # pattern lets one Clarabel solver take every solve's numbers (update) instead of a new
        # solver's setup each time (a quarter of a solve, issue 17).
        pattern = linear != 0
        if self.camera_step:
            steps = np.zeros((T, 4, k), dtype=bool)
            for t in range(T):
                steps[t, 1:, : (t + 1) * self.n_joints] = True
            pattern = np.vstack([pattern, steps.reshape(-1, k)])
        at_cols, at_rows = np.nonzero(pattern.T)  # column by column, rows in order (CSC)
        ptr = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(np.bincount(at_cols, minlength=k), out=ptr[1:])
        self._pattern = (at_rows, at_cols, ptr, pattern.shape)
        self._outside = ~pattern[4 * k :].reshape(-1, 4, k)  # camera-step entries the pattern lacks
        self._solver: Any = None
        self._lock = threading.Lock()
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        for name, value in CLARABEL_SETTINGS.items():
            setattr(self._settings, name, value)

    def _build_cvxpy(self, k: int) -> None:
        T = self.horizon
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
        if self.camera_step:
            moved = self.G @ d + self.h
            constraints += [cp.norm(moved[3 * t : 3 * t + 3]) <= self.step_length for t in range(T)]
        objective = cp.Minimize(self.g @ d + 0.5 * cp.sum_squares(self.Lt @ d))
        self.problem = cp.Problem(objective, constraints)
        assert self.problem.is_dpp()

    @classmethod
    def get(cls, horizon: int, n_joints: int, camera_step: bool, backend: str = "clarabel") -> TrustRegionQP:
        """The compiled QP for this shape (built on first use, then shared), for one plan: its
        solver starts anew. A reused Clarabel solver keeps the scaling of the data it was set up
        with (its answers moved by ~1e-6 with what it solved before), so without this a plan, and
        a sweep's trial, would depend on the plans its process made earlier."""
        key = (int(horizon), int(n_joints), bool(camera_step), str(backend))
        with _LOCK:
            qp = _CACHE.get(key)
            if qp is None:
                qp = _CACHE[key] = cls(*key)
        if qp.backend == "clarabel":
            with qp._lock:
                qp._solver = None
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
        self.solves += 1
        if self.backend == "clarabel":
            with self._lock:  # the shared solver: one solve at a time
                return self._solve_direct(gradient, hessian_factor_t, bounds, joint_bounds, camera_step)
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
        try:
            self.problem.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            return QPResult(False, np.zeros(len(gradient)), f"solver error: {exc}", 0.0)
        status = str(self.problem.status)
        ok = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        return _result(ok, self._d.value, status, gradient, hessian_factor_t, bounds)

    def _solve_direct(
        self,
        gradient: NDArray[np.float64],
        hessian_factor_t: NDArray[np.float64],
        bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
        joint_bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
        camera_step: tuple[NDArray[np.float64], NDArray[np.float64], float] | None,
    ) -> QPResult:
        k = len(gradient)
        Lt = np.asarray(hessian_factor_t, dtype=float)
        B = Lt.T @ Lt
        rows, cols = self._upper
        (lb, ub), (jl, ju) = bounds, joint_bounds
        b = [ub, -lb, ju, -jl]
        A = self._linear
        if self.camera_step:
            assert camera_step is not None
            G, h, length = camera_step
            G = np.asarray(G, dtype=float).reshape(self.horizon, 3, k)
            blocks = np.zeros((self.horizon, 4, k))
            blocks[:, 1:] = -G
            A = np.vstack([A, blocks.reshape(-1, k)])
            tail = np.empty((self.horizon, 4))
            tail[:, 0] = float(length)
            tail[:, 1:] = np.asarray(h, dtype=float).reshape(self.horizon, 3)
            b.append(tail.ravel())
        a_rows, a_cols, a_ptr, a_shape = self._pattern
        data = (B[rows, cols], np.asarray(gradient, dtype=float), A[a_rows, a_cols], np.concatenate(b))
        # A camera-step model beyond the pattern (not the SQP's: a caller's own) gets a solver of its own.
        general = self.camera_step and bool(np.any(blocks[self._outside]))
        try:
            solver = None if general else self._solver
            if solver is None:
                P = sp.csc_matrix((data[0], rows, self._upper_ptr), shape=(k, k))
                A_csc = (
                    sp.csc_matrix(A) if general else sp.csc_matrix((data[2], a_rows, a_ptr), shape=a_shape)
                )
                solver = clarabel.DefaultSolver(P, data[1], A_csc, data[3], self._cones, self._settings)
                if not general:
                    self._solver = solver if solver.is_data_update_allowed() else None
            else:
                solver.update(P=data[0], q=data[1], A=data[2], b=data[3])
            solution = solver.solve()
        except (ArithmeticError, ValueError, RuntimeError) as exc:
            self._solver = None  # the next solve starts a new solver
            return QPResult(False, np.zeros(k), f"solver error: {exc}", 0.0)
        status = str(solution.status)
        ok = solution.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
        if not ok and solver is self._solver:
            self._solver = None  # a failed solve: the next one sets up (and equilibrates) anew
        return _result(ok, np.asarray(solution.x, dtype=float), status, gradient, Lt, bounds)


def _result(
    ok: bool,
    step: NDArray[np.float64] | None,
    status: str,
    gradient: NDArray[np.float64],
    hessian_factor_t: NDArray[np.float64],
    bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
) -> QPResult:
    """The QPResult of a solve: the step clipped to the box, and the model's predicted decrease."""
    if not ok or step is None or not np.all(np.isfinite(step)):
        return QPResult(False, np.zeros(len(gradient)), status, 0.0)
    step = np.clip(np.asarray(step, dtype=float), bounds[0], bounds[1])
    model = gradient @ step + 0.5 * float(np.sum((hessian_factor_t @ step) ** 2))
    return QPResult(True, step, status, -model)
