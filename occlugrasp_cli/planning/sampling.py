"""Trajectory sampling (paper Sec. IV-B): N random control sequences, the cheapest feasible kept.

Controls are drawn as the original did, uₜ ~ (1/T)(π/4)·Uniform[−1, 1]ⁿ per step (so no joint
turns more than π/4 over the horizon), then made feasible by
:meth:`ExplorationProblem.project` (clipped to the control box and the joint limits, scaled so
the camera keeps its step length). All N are evaluated in one batched call at the problem's
final slope; samples that violate a clearance constraint are discarded.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from occlugrasp_cli import checks
from occlugrasp_cli.belief import ExplorationProblem
from occlugrasp_cli.belief.evaluation import rows_per_chunk
from occlugrasp_cli.planning.errors import PlanningError
from occlugrasp_cli.planning.result import (
    FEASIBLE,
    PlanResult,
    hold_result,
    nothing_to_explore,
    result_from_controls,
)

__all__ = ["SamplingOptions", "SamplingPlanner", "sample_controls"]


@dataclass(frozen=True)
class SamplingOptions:
    """Settings of :class:`SamplingPlanner`.

    Attributes:
        samples: N ≥ 1 control sequences.
        amplitude: the distribution's total per-joint range over the horizon [rad] (π/4: each
            step draws from (amplitude/T)·Uniform[−1, 1]).
    """

    samples: int = 200
    amplitude: float = math.pi / 4

    def __post_init__(self) -> None:
        checks.integer(self.samples, "the number of samples", PlanningError, ge=1)
        from occlugrasp_cli.limits import SAMPLES

        SAMPLES.check(int(self.samples), f"--samples {int(self.samples)}", option="--samples")
        checks.number(self.amplitude, "the sampling amplitude", PlanningError, gt=0, unit="rad")


def sample_controls(
    problem: ExplorationProblem, n: int, rng: np.random.Generator, amplitude: float = math.pi / 4
) -> np.ndarray:
    """``n`` feasible-by-projection control sequences (n, T, n_joints) [rad] from the original's distribution."""
    T = problem.horizon
    raw = (amplitude / T) * rng.uniform(-1.0, 1.0, (n, *problem.shape))
    return problem.project(raw)


class SamplingPlanner:
    """Keep the cheapest of N random control sequences (see the module docstring)."""

    method = "sample"

    def __init__(self, options: SamplingOptions | None = None) -> None:
        self.options = options or SamplingOptions()

    def plan(self, problem: ExplorationProblem, rng: np.random.Generator) -> PlanResult:
        """Sample, evaluate and keep the cheapest feasible sequence; never None."""
        t0 = time.perf_counter()
        N = self.options.samples
        if problem.n_regions == 0:
            return nothing_to_explore(
                problem, method=self.method, plan_time=time.perf_counter() - t0, samples=N
            )
        U = sample_controls(problem, N, rng, self.options.amplitude)
        costs = np.empty(N)
        chunk = rows_per_chunk(problem.horizon)  # samples per evaluator call, bounding memory
        for s in range(0, N, chunk):
            ev = problem.evaluate(U[s : s + chunk], detail=False)
            costs[s : s + chunk] = np.where(ev.violation <= FEASIBLE, ev.cost, np.inf)
        best = int(np.argmin(costs))
        hold_cost = float(problem.cost(np.zeros((1, *problem.shape)))[0])
        if not np.isfinite(costs[best]):
            return hold_result(
                problem,
                status="infeasible",
                reason=f"none of the {N} samples keeps the camera clear of the table and the boxes",
                method=self.method,
                plan_time=time.perf_counter() - t0,
                samples=N,
            )
        result = result_from_controls(
            problem,
            U[best],
            found=True,
            status="sampled",
            reason=f"cheapest of {N} samples ({int(np.isfinite(costs).sum())} feasible)",
            method=self.method,
            initial_cost=hold_cost,
            iterations=1,
            evaluations=N + 1,
            plan_time=0.0,
            samples=N,
        )
        return result.with_timing(time.perf_counter() - t0)
