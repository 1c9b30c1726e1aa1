"""What a planner returns: one trajectory with its predicted belief, and how it was found."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from occlugrasp_cli.belief import ExplorationProblem

__all__ = ["FEASIBLE", "STATUSES", "PlanResult", "Planner", "hold_result", "result_from_controls"]

FEASIBLE = 1e-9  # [m or rad] the largest violation of a hard constraint a plan may have

# converged:          the SQP's last stage met its stopping test
# iteration_limit:    the SQP ran out of iterations in some stage (the best trajectory is kept)
# sampled:            the sampling planner kept its cheapest sample
# solver_failed:      a QP solve failed; the best feasible trajectory found before is kept
# infeasible:         no trajectory met the constraints (controls are zeros, found=False)
# nothing_to_explore: the frontier set has no occluded region (controls are zeros, found=False)
STATUSES = ("converged", "iteration_limit", "sampled", "solver_failed", "infeasible", "nothing_to_explore")


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A planned exploration trajectory of T steps for n joints and M regions.

    Attributes:
        found: a feasible trajectory is returned (False for ``infeasible`` and
            ``nothing_to_explore``, where the controls are zeros: stay put).
        status: one of :data:`STATUSES`.
        reason: one line for people saying what happened.
        method: ``"optimize"`` or ``"sample"``.
        controls: (T, n) u₀ … u_{T−1} [rad].
        joints: (T + 1, n) x₀ … x_T [rad].
        camera_poses: (T + 1, 4, 4) T_world_camera along the trajectory [m].
        cost: the objective at ``slope`` (the final sharp slope, the same for every method, so
            costs compare).
        initial_cost: the objective of what the planner started from at ``slope`` (the SQP's
            initialization; for sampling, staying put).
        trace: (T + 1,) Σₘ tr(Σᵐₜ) predicted along the trajectory [m²], t = 0 … T.
        region_trace: (T + 1, M) tr(Σᵐₜ) per region [m²].
        visibility: (T, M) δ of each region at x₁ … x_T at ``slope``.
        slope: α of ``cost`` [1/m].
        iterations: SQP iterations (QP solves), or 1 for sampling.
        evaluations: trajectories whose cost was computed (finite-difference copies included).
        plan_time: wall time of the plan [s].
        horizon: T.
        samples: N for the sampling planner, else None.
        start_joints: (n,) x₀ [rad].
        stages: per continuation stage of the SQP: slope, iterations, cost at the stage's slope
            and at the final slope, trust box at the end, why it ended. Empty for sampling.
    """

    found: bool
    status: str
    reason: str
    method: str
    controls: NDArray[np.float64]
    joints: NDArray[np.float64]
    camera_poses: NDArray[np.float64]
    cost: float
    initial_cost: float
    trace: NDArray[np.float64]
    region_trace: NDArray[np.float64]
    visibility: NDArray[np.float64]
    slope: float
    iterations: int
    evaluations: int
    plan_time: float
    horizon: int
    samples: int | None
    start_joints: NDArray[np.float64]
    stages: tuple[dict[str, Any], ...] = field(default=())

    @property
    def nothing_to_explore(self) -> bool:
        """Whether there was no occluded region to plan for."""
        return self.status == "nothing_to_explore"

    def with_timing(self, plan_time: float) -> PlanResult:
        """The same result with ``plan_time`` [s] replaced."""
        return PlanResult(**{**self.__dict__, "plan_time": float(plan_time)})

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (arrays as nested lists), in the order of ``plan/<method>.json``."""
        return {
            "method": self.method,
            "samples": self.samples,
            "horizon": self.horizon,
            "start_joints": self.start_joints.tolist(),
            "controls": self.controls.tolist(),
            "joints": self.joints.tolist(),
            "camera_poses": self.camera_poses.tolist(),
            "cost": self.cost,
            "initial_cost": self.initial_cost,
            "slope": self.slope,
            "trace": self.trace.tolist(),
            "region_trace": self.region_trace.tolist(),
            "visibility": self.visibility.tolist(),
            "plan_time": self.plan_time,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "found": self.found,
            "status": self.status,
            "reason": self.reason,
            "stages": [dict(s) for s in self.stages],
        }


class Planner(Protocol):
    """Something that plans an exploration trajectory for a problem.

    ``method`` names it in results and artifacts. ``plan`` must return a :class:`PlanResult`
    (never None) whose trajectory meets every hard constraint of the problem when ``found``.
    """

    method: str

    def plan(self, problem: ExplorationProblem, rng: np.random.Generator) -> PlanResult:
        """Plan from ``problem.start``; ``rng`` is the only source of randomness."""
        ...


def _frozen(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def result_from_controls(
    problem: ExplorationProblem,
    controls: NDArray[np.float64],
    *,
    found: bool,
    status: str,
    reason: str,
    method: str,
    initial_cost: float,
    iterations: int,
    evaluations: int,
    plan_time: float,
    samples: int | None = None,
    stages: tuple[dict[str, Any], ...] = (),
) -> PlanResult:
    """A result for ``controls`` (T, n), its belief evaluated at the problem's final slope."""
    if status not in STATUSES:
        raise ValueError(f"unknown plan status {status!r}")
    ev = problem.evaluate(controls[None], detail=False)
    region_trace = ev.trace[0]
    return PlanResult(
        found=found,
        status=status,
        reason=reason,
        method=method,
        controls=_frozen(controls),
        joints=_frozen(ev.joints[0]),
        camera_poses=_frozen(ev.camera_poses[0]),
        cost=float(ev.cost[0]),
        initial_cost=float(initial_cost),
        trace=_frozen(region_trace.sum(axis=1)),
        region_trace=_frozen(region_trace),
        visibility=_frozen(ev.visibility[0]),
        slope=float(ev.slope),
        iterations=int(iterations),
        evaluations=int(evaluations),
        plan_time=float(plan_time),
        horizon=problem.horizon,
        samples=samples,
        start_joints=_frozen(problem.start),
        stages=stages,
    )


def hold_result(
    problem: ExplorationProblem,
    *,
    status: str,
    reason: str,
    method: str,
    plan_time: float,
    samples: int | None,
) -> PlanResult:
    """A not-found result that stays at the start (zero controls)."""
    zero = np.zeros(problem.shape)
    cost = float(problem.cost(zero[None])[0])
    return result_from_controls(
        problem,
        zero,
        found=False,
        status=status,
        reason=reason,
        method=method,
        initial_cost=cost,
        iterations=0,
        evaluations=1,
        plan_time=plan_time,
        samples=samples,
    )


def nothing_to_explore(
    problem: ExplorationProblem,
    *,
    method: str,
    plan_time: float,
    samples: int | None,
    reason: str = "there is no occluded region to explore",
) -> PlanResult:
    """The result for a problem without regions: stay put, status ``nothing_to_explore``."""
    return hold_result(
        problem,
        status="nothing_to_explore",
        reason=reason,
        method=method,
        plan_time=plan_time,
        samples=samples,
    )
