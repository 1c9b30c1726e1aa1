"""Planners of exploration trajectories (paper Sec. IV-B) and the MPC helpers around them.

Example::

    planner = make_planner("optimize")  # or make_planner("sample", samples=200)
    result = plan_exploration(robot, frontier_set, q0, planner, np.random.default_rng(0), horizon=5, regions=2)
    run = controls_to_execute(result, robot, frontier_set.table)  # the first T − 1 controls
"""

from __future__ import annotations

from occlugrasp_cli.planning.arcs import look_at_arcs
from occlugrasp_cli.planning.errors import PlanningError
from occlugrasp_cli.planning.mpc import (
    METHODS,
    Execution,
    controls_to_execute,
    make_planner,
    make_problem,
    plan_exploration,
)
from occlugrasp_cli.planning.qp import QPResult, TrustRegionQP
from occlugrasp_cli.planning.result import STATUSES, Planner, PlanResult
from occlugrasp_cli.planning.sampling import SamplingOptions, SamplingPlanner, sample_controls
from occlugrasp_cli.planning.sqp import HESSIANS, OptimizingPlanner, SQPOptions, damped_bfgs

__all__ = [
    "HESSIANS",
    "METHODS",
    "STATUSES",
    "Execution",
    "OptimizingPlanner",
    "PlanResult",
    "Planner",
    "PlanningError",
    "QPResult",
    "SQPOptions",
    "SamplingOptions",
    "SamplingPlanner",
    "TrustRegionQP",
    "controls_to_execute",
    "damped_bfgs",
    "look_at_arcs",
    "make_planner",
    "make_problem",
    "plan_exploration",
    "sample_controls",
]
