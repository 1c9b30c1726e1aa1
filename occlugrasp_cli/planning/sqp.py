"""Trajectory optimization (paper Sec. IV-B): SQP with a trust region, damped BFGS, cvxpy + Clarabel.

Outer loop — continuation on the sigmoid slope: α = α₀, 3α₀, 9α₀, … (at most ``stages``, α₀ = 1:
1, 3, 9, 27, 81). At a gentle slope the visibility is smooth and the gradient reaches far; each
stage starts where the previous one ended. The loop stops early when the cost at the stage's α
and at the final slope differ by less than ``stage_tolerance`` (relative): the trajectory no
longer depends on the smoothing. (The original stopped when the *visibilities* at α and at α = ∞
differed by < 0.1; with a physical depth-noise model a region seen with δ = 0.05 is still
resolved, so agreement of δ within 0.1 does not mean agreement of the cost.)

Inner loop — trust region: the QP (:mod:`.qp`) minimizes the quadratic model
gᵀd + ½dᵀBd inside the control box, the joint limits, the linearized camera-step constraint and
a trust box of half-width Δ (0.1 rad at the start of every stage) on the controls and on the
joints. The step is made exactly feasible by :meth:`ExplorationProblem.project` and accepted
when it is feasible (clearances included) and the actual decrease is ≥ ``accept_ratio`` of the
model's; then Δ grows by ``expand``, else it shrinks by ``shrink``. A stage ends when the QP
predicts a decrease < ``min_improvement``, Δ falls below ``min_trust_box``, or after
``max_iterations`` QP solves.

Gradient: central differences (step 2⁻¹⁴), taken per camera pose in the joints and chained to
the controls (:meth:`ExplorationProblem.cost_and_gradient`), computed only for accepted steps (a
candidate's cost and constraints come first, in one evaluation); a stage that took no step hands
the next one its poses (only the visibility and the information are recomputed at the new slope).
After a rejected step the camera-step model and B's factor are reused, and the QPs whose shrinking
trust box still holds the rejected step (they would return it again) are skipped. Hessian: damped
BFGS (Powell, θ = 1 if sᵀy ≥ 0.2 sᵀBs else 0.8 sᵀBs/(sᵀBs − sᵀy)), B₀ = b₀·I, reset every stage. Measured on the benchmark (36 problems, T = 5): b₀ = 1, 3, 10, 30,
100 gave the same median cost within 0.5 % and median QP solves 8.5, 4.5, 6, 4, 3; b₀ = 30 is
the default. Rescaling B₀ by yᵀy/sᵀy (Shanno–Phua) or carrying B across stages did not help
(more solves, same costs); both remain as options (``hessian``).

Stopping: the original's "predicted improvement < 0.05" was absolute, for its cost scale; here
a stage has converged when the predicted decrease is below min(1e-3, 2 % of the cost) + 1 % of
the cost (tighter relative tolerances took twice the solves for < 0.5 % lower costs). Until
issue 17 the absolute part was 1e-3 at any cost: on problems whose whole cost is ~0.01 (pantry,
two small regions in view) that stopped at the initialization, above sampling N = 200 (an
absolute 3e-4 everywhere fixed it too, for 6 % more QP solves over all problems). Before solving a QP its largest
possible decrease is bounded cheaply (:func:`_decrease_bound`); when even that is below the
threshold the QP is skipped — so the gentle stages, where every trajectory sees the regions,
cost no QP at all.

Initialization: the cheapest (at the final slope) of staying put, the look-at arcs
(:mod:`.arcs`) and ``candidates`` random sequences from the sampling distribution. The best
trajectory at the final slope over the initialization and every stage's end is returned, so the
result is never costlier than its initialization.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occlugrasp_cli import checks
from occlugrasp_cli.belief import FD_STEP, ExplorationProblem
from occlugrasp_cli.planning.arcs import look_at_arcs
from occlugrasp_cli.planning.errors import PlanningError
from occlugrasp_cli.planning.qp import TrustRegionQP
from occlugrasp_cli.planning.result import (
    FEASIBLE,
    PlanResult,
    hold_result,
    nothing_to_explore,
    result_from_controls,
)
from occlugrasp_cli.planning.sampling import sample_controls

__all__ = ["HESSIANS", "OptimizingPlanner", "SQPOptions", "damped_bfgs"]

HESSIANS = ("bfgs", "bfgs-scaled", "bfgs-carry")


@dataclass(frozen=True)
class SQPOptions:
    """Settings of :class:`OptimizingPlanner` (angles [rad], costs in the objective's units).

    Attributes:
        initial_slope: α₀ [1/m].
        slope_factor: α grows by this factor per stage.
        stages: most continuation stages (α₀ … α₀·factor^(stages−1)).
        stage_tolerance: stop the continuation when |c_α − c_final| ≤ this × |c_final|.
        trust_box: initial half-width Δ of the trust box on controls and joints.
        min_trust_box: a stage ends when Δ falls below this.
        max_trust_box: Δ never grows past this.
        shrink: Δ factor after a rejected step.
        expand: Δ factor after an accepted step.
        accept_ratio: least actual / predicted decrease of an accepted step.
        min_improvement: a stage has converged when the QP predicts a decrease below
            ``min(min_improvement, 2·relative_improvement·|c|) + relative_improvement·|c|`` (c:
            the current cost).
        relative_improvement: see ``min_improvement``.
        max_iterations: most QP solves per stage.
        initial_hessian: b₀ of B₀ = b₀·I [cost/rad²]. The original used 1; on the benchmark's 36
            problems b₀ = 30 needs half the QP solves (median 4 against 8.5) for the same costs
            (median within 0.3 %), see the module docstring.
        hessian: ``"bfgs"`` (B₀ = b₀·I at every stage, the original's), ``"bfgs-scaled"`` (B₀
            rescaled by yᵀy/sᵀy at the first accepted step of each stage, Shanno–Phua) or
            ``"bfgs-carry"`` (B carried from one stage to the next).
        candidates: random sequences tried for the initialization (0: arcs and staying put only).
            16 until issue 17; on bathroom-11 of bench_plan.py the arcs' best start led to a
            plateau (cost 17.3, sampling N = 200: 4.7) that 64 random starts avoid (1.4–1.5).
        arcs: try the look-at arcs for the initialization.
        camera_step_constraint: give the QP the linearized camera-step constraint (SOC);
            without it only the projection keeps the camera's step length.
        fd_step: finite-difference step [rad].
    """

    initial_slope: float = 1.0
    slope_factor: float = 3.0
    stages: int = 5
    stage_tolerance: float = 0.01
    trust_box: float = 0.1
    min_trust_box: float = 1e-3
    max_trust_box: float = 1.0
    shrink: float = 0.75
    expand: float = 1.25
    accept_ratio: float = 0.1
    min_improvement: float = 1e-3
    relative_improvement: float = 1e-2
    max_iterations: int = 100
    initial_hessian: float = 30.0
    hessian: str = "bfgs"
    candidates: int = 64
    arcs: bool = True
    camera_step_constraint: bool = True
    fd_step: float = FD_STEP

    def __post_init__(self) -> None:
        for name in (
            "initial_slope",
            "trust_box",
            "min_trust_box",
            "max_trust_box",
            "initial_hessian",
            "fd_step",
        ):
            checks.number(getattr(self, name), f"SQP option {name}", PlanningError, gt=0)
        # inf passes where it means something: a tolerance that stops at once, a jump to the largest box
        for name in ("stage_tolerance", "min_improvement", "relative_improvement"):
            checks.number(getattr(self, name), f"SQP option {name}", PlanningError, ge=0, finite=False)
        for name in ("slope_factor", "expand"):
            checks.number(getattr(self, name), f"SQP option {name}", PlanningError, ge=1, finite=False)
        for name in ("shrink", "accept_ratio"):
            checks.number(getattr(self, name), f"SQP option {name}", PlanningError, gt=0, lt=1)
        for name, low in (("stages", 1), ("max_iterations", 1), ("candidates", 0)):
            checks.integer(getattr(self, name), f"SQP option {name}", PlanningError, ge=low)
        checks.choice(self.hessian, "SQP option hessian", HESSIANS, PlanningError)
        checks.flag(self.arcs, "SQP option arcs", PlanningError)
        checks.flag(self.camera_step_constraint, "SQP option camera_step_constraint", PlanningError)
        if not self.min_trust_box <= self.trust_box <= self.max_trust_box:
            raise PlanningError("SQP options need min_trust_box <= trust_box <= max_trust_box")

    @property
    def slopes(self) -> tuple[float, ...]:
        """α of every stage [1/m]."""
        return tuple(self.initial_slope * self.slope_factor**s for s in range(self.stages))


def damped_bfgs(
    B: NDArray[np.float64], s: NDArray[np.float64], y: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Powell's damped BFGS update of B (k, k) for step s (k,) and gradient change y (k,).

    θ = 1 if sᵀy ≥ 0.2·sᵀBs, else 0.8·sᵀBs / (sᵀBs − sᵀy); r = θy + (1 − θ)Bs;
    B⁺ = B − BssᵀB / sᵀBs + rrᵀ / sᵀr. B⁺ stays symmetric positive definite.
    """
    Bs = B @ s
    sBs = float(s @ Bs)
    if sBs <= 1e-300:
        return B
    sy = float(s @ y)
    theta = 1.0 if sy >= 0.2 * sBs else 0.8 * sBs / (sBs - sy)
    r = theta * y + (1.0 - theta) * Bs
    out = B - np.outer(Bs, Bs) / sBs + np.outer(r, r) / float(s @ r)
    return 0.5 * (out + out.T)


def _updated_hessian(
    B: NDArray[np.float64], s: NDArray[np.float64], y: NDArray[np.float64], scale_pending: bool
) -> tuple[NDArray[np.float64], bool]:
    """B (k, k) after an accepted step s (k,) with gradient change y (k,): rescaled first to
    (yᵀy / sᵀy)·I while ``scale_pending`` (``"bfgs-scaled"``), then :func:`damped_bfgs`; and
    whether the rescaling is still pending."""
    if scale_pending and float(s @ y) > 0:
        B = (float(y @ y) / float(s @ y)) * np.eye(len(s))
        scale_pending = False
    return damped_bfgs(B, s, y), scale_pending


def _reach(qp: TrustRegionQP, step: NDArray[np.float64]) -> float:
    """The smallest trust-box half-width [rad] that holds a QP step (k,): its largest control and
    joint change. A QP with a smaller box (nothing else changed) can only return the same step
    while its box is at least this."""
    return max(float(np.abs(step).max()), float(np.abs(qp.cumulative @ step).max()))


def _decrease_bound(
    g: NDArray[np.float64],
    bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
    B: NDArray[np.float64],
    diagonal: bool,
) -> float:
    """An upper bound on max over lb ≤ d ≤ ub of −(gᵀd + ½dᵀBd) (the QP's predicted decrease).

    With B = b·I (``diagonal``) the box-only problem separates: each coordinate moves to
    clip(−gᵢ/b, lbᵢ, ubᵢ). Otherwise Σ|gᵢ|·max(−lbᵢ, ubᵢ), as ½dᵀBd ≥ 0.
    """
    lb, ub = bounds
    if diagonal:
        b = float(B[0, 0])
        d = np.clip(-g / b, lb, ub)
        return float(-(g @ d) - 0.5 * b * (d @ d))
    return float(np.abs(g) @ np.maximum(-lb, ub))


def _threshold(opts: SQPOptions, cost: float) -> float:
    """The predicted decrease below which a stage has converged: min(a, 2·r·|c|) + r·|c| (a =
    ``min_improvement``, r = ``relative_improvement``): the original's absolute part, but for a
    cost so small that it would be most of the cost, twice the relative part."""
    relative = opts.relative_improvement * abs(cost)
    return min(opts.min_improvement, 2.0 * relative) + relative


def _camera_step_model(
    problem: ExplorationProblem, C: NDArray[np.floating[Any]], X: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The camera-step constraint linearized at joints X (T + 1, n) for the QP (:mod:`.qp`):
    ∂(p_{t+1} − p_t)/∂u (T, 3, T·n) [m/rad] through the cumulative map C (T·n, T·n) (x = x₀ + C·u),
    the displacements p_{t+1} − p_t (T, 3) [m] and the step length [m]."""
    T, n = problem.shape
    p, J = problem.camera_positions_and_jacobians(X)  # (T + 1, 3), (T + 1, 3, n)
    JC = np.zeros((T + 1, 3, T * n))
    for t in range(1, T + 1):
        JC[t] = J[t] @ C[(t - 1) * n : t * n]
    return JC[1:] - JC[:-1], p[1:] - p[:-1], problem.step_length


@dataclass
class _Stage:
    """What one continuation stage did."""

    controls: NDArray[np.float64]
    iterations: int
    evaluations: int
    cost: float
    trust_box: float
    ended: str  # converged | trust box collapsed | iteration limit | solver failed: ...
    failed: bool
    hessian: NDArray[np.float64]


class OptimizingPlanner:
    """SQP trajectory optimization (see the module docstring)."""

    method = "optimize"

    def __init__(self, options: SQPOptions | None = None) -> None:
        self.options = options or SQPOptions()

    # ---------------------------------------------------------------- initialization

    def initial_candidates(
        self, problem: ExplorationProblem, rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """Feasible-by-projection starting sequences (K, T, n): staying put, arcs, random samples."""
        parts = [np.zeros((1, *problem.shape))]
        if self.options.arcs:
            parts.append(look_at_arcs(problem))
        if self.options.candidates:
            parts.append(sample_controls(problem, self.options.candidates, rng))
        return np.concatenate(parts, axis=0)

    # ---------------------------------------------------------------- one stage

    def _stage(
        self,
        problem: ExplorationProblem,
        qp: TrustRegionQP,
        z0: NDArray[np.float64],
        slope: float,
        B0: NDArray[np.float64] | None = None,
    ) -> _Stage:
        opts = self.options
        T, n = problem.shape
        k = T * n
        z = z0.copy()
        f, g = problem.cost_and_gradient(z, slope, opts.fd_step)
        evaluations = 2 * k + 1
        B = opts.initial_hessian * np.eye(k) if B0 is None else B0.copy()
        scale_pending = opts.hessian == "bfgs-scaled"
        diagonal = B0 is None  # B = b₀·I until the first update
        trust, iterations, ended = opts.trust_box, 0, "iteration limit"
        bound = np.tile(problem.control_bound, T)
        lower, upper = np.tile(problem.joint_lower, T), np.tile(problem.joint_upper, T)
        held = math.inf  # how far the last rejected step reached (∞: none held)
        model: tuple[Any, Any] = (None, None)  # (z, its camera-step model)
        factor: tuple[Any, Any] = (None, None)  # (B, its Cholesky factor)
        while iterations < opts.max_iterations:
            zf = z.ravel()
            X = problem.rollout(z)[0]  # (T + 1, n)
            x = X[1:].ravel()
            bounds = (np.maximum(-trust, -bound - zf), np.minimum(trust, bound - zf))
            joint_bounds = (np.maximum(-trust, lower - x), np.minimum(trust, upper - x))
            # Skip the QP when an upper bound on its predicted decrease is below the threshold (the
            # box-only QP: closed form while B = b·I, else Σ|gᵢ|·wᵢ; ½dᵀBd ≥ 0).
            threshold = _threshold(opts, f)
            if _decrease_bound(g.ravel(), bounds, B, diagonal) < threshold:
                ended = "converged"
                break
            if trust >= held:  # the QP would return the rejected step again: reject it again
                trust *= opts.shrink
                if trust < opts.min_trust_box:
                    ended = "trust box collapsed"
                    break
                continue
            # After a rejected step z and B are the same objects: their step model and factor too.
            if model[0] is not z:
                model = (z, _camera_step_model(problem, qp.cumulative, X) if qp.camera_step else None)
            if factor[0] is not B:
                factor = self._factor(B)
            B, L = factor
            res = qp.solve(g.ravel(), L.T, bounds, joint_bounds, model[1])
            iterations += 1
            if not res.ok:
                return _Stage(z, iterations, evaluations, f, trust, f"solver failed: {res.status}", True, B)
            if res.predicted < threshold:
                ended = "converged"
                break
            z_new = problem.project((z + res.step.reshape(T, n))[None])[0]
            s = (z_new - z).ravel()
            predicted = -(g.ravel() @ s + 0.5 * s @ B @ s)
            accepted = False
            if predicted > 0:
                # The cost and the constraints first; the gradient only for an accepted step.
                ev = problem.evaluate(z_new[None], slope, detail=False)
                evaluations += 1
                ok = bool(ev.violation[0] <= FEASIBLE)
                accepted = ok and (f - float(ev.cost[0])) >= opts.accept_ratio * predicted
            if accepted:
                f_new, g_new = problem.cost_and_gradient(z_new, slope, opts.fd_step)
                evaluations += 2 * k + 1
                diagonal = False
                B, scale_pending = _updated_hessian(B, s, (g_new - g).ravel(), scale_pending)
                z, f, g = z_new, f_new, g_new
                trust, held = min(trust * opts.expand, opts.max_trust_box), math.inf
            else:
                # A step inside the trust box (controls and joints) stays the QP's solution in every
                # smaller box that still holds it: those QPs are skipped (same Δ sequence, fewer solves).
                held = _reach(qp, res.step)
                trust *= opts.shrink
                if trust < opts.min_trust_box:
                    ended = "trust box collapsed"
                    break
        return _Stage(z, iterations, evaluations, f, trust, ended, False, B)

    def _factor(self, B: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.floating[Any]]]:
        """B and its Cholesky factor L (B = LLᵀ); B₀ = b₀·I again if B is no longer positive definite."""
        try:
            return B, np.linalg.cholesky(B)
        except np.linalg.LinAlgError:
            b0 = self.options.initial_hessian
            return b0 * np.eye(len(B)), np.eye(len(B)) * math.sqrt(b0)

    # ---------------------------------------------------------------- the plan

    def plan(self, problem: ExplorationProblem, rng: np.random.Generator) -> PlanResult:
        """Optimize from the best initial candidate through the slope continuation; never None."""
        t0 = time.perf_counter()
        opts = self.options
        if problem.n_regions == 0:
            return nothing_to_explore(
                problem, method=self.method, plan_time=time.perf_counter() - t0, samples=None
            )
        candidates = self.initial_candidates(problem, rng)
        ev = problem.evaluate(candidates, detail=False)
        costs = np.where(ev.violation <= FEASIBLE, ev.cost, np.inf)
        evaluations = len(candidates)
        first = int(np.argmin(costs))
        if not np.isfinite(costs[first]):
            return hold_result(
                problem,
                status="infeasible",
                reason="no initial trajectory keeps the camera clear of the table and the boxes "
                "(is the camera already too close to one?)",
                method=self.method,
                plan_time=time.perf_counter() - t0,
                samples=None,
            )
        initial_cost = float(costs[first])
        best, best_cost = candidates[first], initial_cost
        z, final = best, initial_cost
        qp = TrustRegionQP.get(*problem.shape, opts.camera_step_constraint)
        final_slope = problem.options.final_slope
        stages: list[dict[str, Any]] = []
        iterations = 0
        status, reason = "converged", ""
        B: NDArray[np.float64] | None = None
        for slope in opts.slopes:
            stage = self._stage(problem, qp, z, slope, B if opts.hessian == "bfgs-carry" else None)
            B = stage.hessian
            iterations += stage.iterations
            evaluations += stage.evaluations
            moved = not np.array_equal(stage.controls, z)
            z = stage.controls
            if moved:  # a stage that took no step leaves the trajectory and its final cost as they were
                final = float(problem.cost(z[None], final_slope)[0])
                evaluations += 1
            if moved and final < best_cost and bool(problem.feasible(z[None], FEASIBLE)[0]):
                best, best_cost = z, final
            stages.append(_stage_record(slope, stage, final))
            if stage.failed:
                status = "solver_failed"
                reason = f"the QP failed at slope {slope:g} ({stage.ended}); kept the best trajectory so far"
                break
            if stage.ended == "iteration limit":
                status = "iteration_limit"
            if abs(stage.cost - final) <= opts.stage_tolerance * abs(final):
                break
        if not reason:
            reason = (
                f"{len(stages)} stage{'s' if len(stages) > 1 else ''}, {iterations} QP solves; "
                f"cost {initial_cost:.4g} → {best_cost:.4g} at slope {final_slope:g}"
            )
        result = result_from_controls(
            problem,
            best,
            found=True,
            status=status,
            reason=reason,
            method=self.method,
            initial_cost=initial_cost,
            iterations=iterations,
            evaluations=evaluations,
            plan_time=0.0,
            stages=tuple(stages),
        )
        return result.with_timing(time.perf_counter() - t0)


def _stage_record(slope: float, stage: _Stage, final: float) -> dict[str, Any]:
    """What :attr:`PlanResult.stages` keeps of one continuation stage (``final``: its cost at the final slope)."""
    return {
        "slope": slope,
        "iterations": stage.iterations,
        "cost": stage.cost,
        "final_slope_cost": final,
        "trust_box": stage.trust_box,
        "ended": stage.ended,
    }
