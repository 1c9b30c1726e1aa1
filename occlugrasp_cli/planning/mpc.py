"""Model-predictive use of the planners: plan from (joints, frontier set), then what to execute.

The live loop (paper Sec. IV-B, "Executing Controls and Replanning") plans T steps, executes the
first ones, fuses the new frames, re-extracts the frontiers and plans again. As the original did,
:func:`controls_to_execute` executes all but the last control (T − 1), stopping early before a
step that would take the gripper or the camera below the table, or the camera past 1 m of travel.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli import checks
from occlugrasp_cli.belief import BeliefError, BeliefOptions, CameraModel, ExplorationProblem
from occlugrasp_cli.choices import METHODS
from occlugrasp_cli.frontiers import FrontierSet, Plane
from occlugrasp_cli.planning.errors import PlanningError
from occlugrasp_cli.planning.result import Planner, PlanResult, nothing_to_explore
from occlugrasp_cli.planning.sampling import SamplingOptions, SamplingPlanner
from occlugrasp_cli.planning.sqp import OptimizingPlanner, SQPOptions
from occlugrasp_cli.robot import RobotModel

__all__ = ["METHODS", "Execution", "controls_to_execute", "make_planner", "make_problem", "plan_exploration"]


def make_planner(method: str, *, samples: int = 200, sqp: SQPOptions | None = None) -> Planner:
    """The planner for ``--method``: ``"optimize"`` (SQP) or ``"sample"`` (``samples`` N sequences).

    Raises:
        PlanningError: an unknown method (naming the valid ones) or N < 1.
    """
    if method == "optimize":
        return OptimizingPlanner(sqp)
    if method == "sample":
        return SamplingPlanner(
            SamplingOptions(checks.integer(samples, "the number of samples", PlanningError, ge=1))
        )
    raise PlanningError(f"unknown planning method {method!r}; valid: {', '.join(METHODS)}")


def _start(robot: RobotModel, joints: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(joints, dtype=float)
    n = robot.n_joints
    if q.shape != (n,):
        raise PlanningError(
            f"start joints must be {n} angles [rad] ({', '.join(robot.joint_names)}), got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        bad = [robot.joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]
        raise PlanningError(f"start joints are not finite: {', '.join(bad)}")
    problems = robot.limits.violations(q)
    if problems:
        raise PlanningError("the start state is outside the joint limits: " + "; ".join(problems))
    return q


def make_problem(
    robot: RobotModel,
    frontiers: FrontierSet,
    joints: ArrayLike,
    *,
    horizon: int = 5,
    regions: int = 2,
    camera: CameraModel | None = None,
    options: BeliefOptions | None = None,
) -> ExplorationProblem:
    """The exploration problem from the current joints (n,) [rad] and frontier set, validated.

    Raises:
        PlanningError: T < 1 or M < 1, a start state of the wrong shape, not finite or outside the
            joint limits (naming the joints), a robot without a camera frame, or bad belief inputs.
    """
    horizon = checks.integer(horizon, "the horizon T (steps)", PlanningError, ge=1)
    regions = checks.integer(regions, "the number of regions M", PlanningError, ge=1)
    if robot.camera_frame is None:
        raise PlanningError(f"robot {robot.name} has no camera frame; planning needs the camera mount")
    q = _start(robot, joints)
    try:
        return ExplorationProblem.from_frontiers(
            robot, frontiers, q, horizon=horizon, regions=regions, camera=camera, options=options
        )
    except BeliefError as err:
        raise PlanningError(str(err)) from err


def plan_exploration(
    robot: RobotModel,
    frontiers: FrontierSet,
    joints: ArrayLike,
    planner: Planner,
    rng: np.random.Generator,
    *,
    horizon: int = 5,
    regions: int = 2,
    camera: CameraModel | None = None,
    options: BeliefOptions | None = None,
) -> PlanResult:
    """Plan T steps from ``joints`` (n,) [rad] toward the frontier set's M largest regions.

    A frontier set without regions gives a not-found result with status ``nothing_to_explore``
    (zero controls; the reason says why there is nothing), not an error. ``plan_time`` covers
    building the problem too.

    Raises:
        PlanningError: see :func:`make_problem`.
    """
    t0 = time.perf_counter()
    problem = make_problem(
        robot, frontiers, joints, horizon=horizon, regions=regions, camera=camera, options=options
    )
    if problem.n_regions == 0:
        why = frontiers.reason or "the frontier set has no occluded region"
        return nothing_to_explore(
            problem,
            method=planner.method,
            plan_time=time.perf_counter() - t0,
            samples=getattr(getattr(planner, "options", None), "samples", None),
            reason=f"nothing to explore: {why}",
        )
    result = planner.plan(problem, rng)
    return result.with_timing(time.perf_counter() - t0)


@dataclass(frozen=True, eq=False)
class Execution:
    """The part of a plan to execute now.

    Attributes:
        steps: k controls to execute (0 … T − 1).
        controls: (k, n) [rad].
        joints: (k + 1, n) waypoints x₀ … x_k [rad].
        camera_travel: path length of the camera centre over those steps [m].
        reason: why it stops there.
    """

    steps: int
    controls: NDArray[np.float64]
    joints: NDArray[np.float64]
    camera_travel: float
    reason: str


def controls_to_execute(
    result: PlanResult,
    robot: RobotModel,
    table: Plane | None,
    *,
    max_steps: int | None = None,
    max_travel: float = 1.0,
    table_clearance: float = 0.0,
    frames: Sequence[str] | None = None,
) -> Execution:
    """The first controls of ``result`` to execute before replanning.

    Args:
        result: a plan (a not-found plan executes nothing).
        robot: the arm the plan is for (with its camera frame).
        table: the table plane, or None (no height check).
        max_steps: most steps; default T − 1 (the original's), at least 1.
        max_travel: most camera travel [m] (the original stopped past 1 m).
        table_clearance: least height above the table of every checked frame [m].
        frames: frames that must stay above the table; default the camera and the arm's tip link.
    """
    T = result.horizon
    limit = (
        max(T - 1, 1) if max_steps is None else checks.integer(max_steps, "max_steps", PlanningError, ge=1)
    )
    limit = min(limit, T)
    q = result.joints
    if not result.found:
        return Execution(
            0, np.zeros((0, q.shape[1])), q[:1].copy(), 0.0, f"nothing to execute: {result.status}"
        )
    names = list(frames) if frames is not None else [f for f in (robot.camera_frame, robot.tip_link) if f]
    camera = robot.T_world_camera(q)[:, :3, 3]
    step_travel = np.linalg.norm(np.diff(camera, axis=0), axis=1)
    steps, travel, reason = (
        limit,
        0.0,
        f"{limit} of {T} steps (all but the last)" if limit == T - 1 else f"{limit} of {T} steps",
    )
    for t in range(limit):
        if travel + step_travel[t] > max_travel:
            steps, reason = (
                t,
                f"stopped before step {t + 1}: the camera would travel more than {max_travel:g} m",
            )
            break
        if table is not None:
            low = [
                name
                for name in names
                if float(robot.T_world_frame(q[t + 1], name)[:3, 3] @ table.normal + table.d)
                < table_clearance
            ]
            if low:
                steps, reason = t, f"stopped before step {t + 1}: {', '.join(low)} would go below the table"
                break
        travel += float(step_travel[t])
    return Execution(steps, result.controls[:steps].copy(), q[: steps + 1].copy(), travel, reason)
