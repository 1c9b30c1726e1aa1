"""Collision-free joint paths (OMPL), the straight approach check, and timing a path at a tool speed.

:func:`plan_path` plans in the arm's joint space (a box of the joint limits) with an OMPL
planner (RRT-Connect by default), the validity of a state being :meth:`CollisionChecker.is_free`,
motions checked every ``resolution`` [rad]. The found path is shortened (OMPL's rope shortcut,
vertex reduction and random partial shortcuts, a fixed number of steps so that a seed gives one
path) and every segment is then checked again densely by the checker itself, whatever OMPL did.

Seeding: OMPL draws from one process-wide seed; ``plan_path`` sets it from the ``rng`` passed in
before each plan, so the same rng state gives the same path (as long as the planner finishes
within its time budget: a plan cut off by the clock depends on the machine's speed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from .. import checks
from ..robot import RobotModel
from .checker import CollisionChecker, joint_steps
from .poses import GRASP_SPEED, GraspError

__all__ = ["GRASP_SPEED", "PLANNERS", "PathOptions", "PathResult", "plan_path", "straight_path", "time_path"]


# Non-optimizing planners: they return the first path found (optimizing ones would use the whole budget).
PLANNERS: dict[str, type] = {
    "rrtconnect": og.RRTConnect,
    "rrt": og.RRT,
    "kpiece": og.KPIECE1,
    "bkpiece": og.BKPIECE1,
    "lbkpiece": og.LBKPIECE1,
}

_MAX_RESOLUTION = 0.5  # [rad] the coarsest motion-check step accepted

# OMPL's lines are noise on the terminal, its errors too: "Unable to sample any valid states for
# goal tree" is a plan not found, which the result says (PathResult.found, .status).
ou.setLogLevel(ou.LOG_NONE)


@dataclass(frozen=True)
class PathOptions:
    """How to plan a joint path.

    Attributes:
        planner: one of :data:`PLANNERS` (``rrtconnect``, ``rrt``, ``kpiece``, ``bkpiece``, ``lbkpiece``).
        time_budget: planning time limit [s] (shortcutting and the final check come on top).
        resolution: largest joint step between checked states [rad] (OMPL's motion checks and the
            final re-check).
        range: longest tree extension [rad]; 0 lets OMPL choose (a fifth of the space's extent).
        simplify: shorten the found path (rope shortcut, vertex reduction, partial shortcuts).
        shortcut_steps: random partial-shortcut attempts when simplifying.
    """

    planner: str = "rrtconnect"
    time_budget: float = 1.0
    resolution: float = 0.02
    range: float = 0.0
    simplify: bool = True
    shortcut_steps: int = 100

    def __post_init__(self) -> None:
        checks.choice(self.planner, "path option planner", PLANNERS, GraspError)
        checks.number(self.time_budget, "path option time_budget", GraspError, gt=0, unit="s")
        checks.number(
            self.resolution, "path option resolution", GraspError, gt=0, le=_MAX_RESOLUTION, unit="rad"
        )
        checks.number(self.range, "path option range (0: OMPL's default)", GraspError, ge=0, unit="rad")
        checks.flag(self.simplify, "path option simplify", GraspError)
        checks.integer(self.shortcut_steps, "path option shortcut_steps", GraspError, ge=0)


@dataclass(frozen=True)
class PathResult:
    """A planned joint path, or why there is none.

    Attributes:
        found: whether ``path`` is a collision-free path from the start to the goal.
        path: (K, n) joint waypoints [rad], start and goal included; (0, n) when not found.
            Straight joint-space segments between waypoints are collision-free at ``resolution``.
        status: e.g. ``"solved in 0.12 s (rrtconnect, 7 waypoints)"`` or ``"no path within 1.0 s"``
            or ``"start in collision: panda_link4 hits the map at (0.52, 0.10, 0.31)"``.
        seconds: time taken [s] (planning, shortening and checks).
        checks: configurations the checker looked at.
    """

    found: bool
    path: NDArray[np.float64]
    status: str
    seconds: float
    checks: int
    planner: str = field(default="")

    @property
    def length(self) -> float:
        """Joint-space length of the path [rad] (sum of Euclidean segment lengths); 0 when not found."""
        if len(self.path) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(self.path, axis=0), axis=1)))


def _joints(checker: CollisionChecker, q: ArrayLike, what: str) -> NDArray[np.float64]:
    n = checker.robot.n_joints
    a = np.asarray(q, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise GraspError(f"{what} must be {n} finite joint angles [rad], got shape {a.shape}")
    return a


def _end_problem(checker: CollisionChecker, q: NDArray[np.float64], what: str) -> str | None:
    """Why ``q`` can't be a path end (outside the limits or in collision), or None."""
    violations = checker.robot.limits.violations(q)
    if violations:
        return f"{what} outside the joint limits: {violations[0]}"
    contact = checker.first_contact(q)
    if contact is not None:
        return f"{what} in collision: {contact}"
    return None


def _first_segment_contact(
    checker: CollisionChecker, path: NDArray[np.float64], resolution: float
) -> tuple[int, str] | None:
    for k in range(len(path) - 1):
        if not checker.segment_is_free(path[k], path[k + 1], resolution):
            a, b = path[k], path[k + 1]
            steps = joint_steps(a, b, resolution)
            for i in range(steps + 1):
                what = checker.first_contact(a + (i / steps) * (b - a))
                if what is not None:
                    return k, what
            return k, "a collision"  # pragma: no cover
    return None


def _outcome(
    path: NDArray[np.float64], status: str, t0: float, checker: CollisionChecker, checks0: int, name: str
) -> PathResult:
    """The result of a plan started at ``t0`` with ``checks0`` checks done: found when ``path`` has waypoints."""
    return PathResult(
        found=len(path) > 0,
        path=path,
        status=status,
        seconds=time.perf_counter() - t0,
        checks=checker.checks - checks0,
        planner=name,
    )


def _failed(
    q: NDArray[np.float64], status: str, t0: float, checker: CollisionChecker, start: int, name: str
) -> PathResult:
    return _outcome(np.zeros((0, len(q))), status, t0, checker, start, name)


def plan_path(
    checker: CollisionChecker,
    q_start: ArrayLike,
    q_goal: ArrayLike,
    options: PathOptions | None = None,
    rng: np.random.Generator | None = None,
) -> PathResult:
    """A collision-free joint path from ``q_start`` to ``q_goal`` (n,) [rad], by OMPL.

    Start or goal outside the limits or in collision, or no path within the time budget, give a
    result with ``found=False`` and the reason in ``status`` (no exception).

    Raises:
        GraspError: joint arrays of the wrong shape.
    """
    options = options or PathOptions()
    rng = rng if rng is not None else np.random.default_rng(0)
    t0 = time.perf_counter()
    checks0 = checker.checks
    start = _joints(checker, q_start, "the start")
    goal = _joints(checker, q_goal, "the goal")
    name = options.planner
    for q, what in ((start, "start"), (goal, "goal")):
        problem = _end_problem(checker, q, what)
        if problem is not None:
            return _failed(start, problem, t0, checker, checks0, name)
    resolution = options.resolution
    if checker.segment_is_free(start, goal, resolution):
        status = f"solved in {time.perf_counter() - t0:.3f} s (the straight segment is free)"
        return _outcome(np.vstack([start, goal]), status, t0, checker, checks0, name)
    _seed(int(rng.integers(1, 2**31 - 1)))  # before OMPL makes any sampler of this plan
    found = _search(checker, start, goal, options, t0)
    if isinstance(found, str):
        return _failed(start, found, t0, checker, checks0, name)
    raw, path, t_plan = found
    path[0], path[-1] = start, goal  # exactly the asked ends
    # The dense re-check is ours, independent of OMPL's motion validator.
    contact = _first_segment_contact(checker, path, resolution)
    if contact is not None and options.simplify:
        raw[0], raw[-1] = start, goal
        path, contact = raw, _first_segment_contact(checker, raw, resolution)
    if contact is not None:
        k, what = contact
        return _failed(start, f"the planned path collides on segment {k}: {what}", t0, checker, checks0, name)
    seconds = time.perf_counter() - t0
    status = f"solved in {seconds:.3f} s ({name} {t_plan:.3f} s, {len(path)} waypoints)"
    return _outcome(path, status, t0, checker, checks0, name)


def _search(
    checker: CollisionChecker,
    start: NDArray[np.float64],
    goal: NDArray[np.float64],
    options: PathOptions,
    t0: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | str:
    """OMPL's path (K, n) [rad] from ``start`` to ``goal`` as found and as shortened (the same
    array without ``options.simplify``) and the time [s] from ``t0`` to the solution, or why
    there is none."""
    n = checker.robot.n_joints
    limits = checker.robot.limits
    # Continuous joints get one turn either side of the start (a box space, not SO(2)).
    lower = np.where(np.isfinite(limits.lower), limits.lower, start - np.pi)
    upper = np.where(np.isfinite(limits.upper), limits.upper, start + np.pi)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    scratch = np.empty(n)

    def valid(state: ob.State) -> bool:
        for i in range(n):
            scratch[i] = state[i]
        return checker.is_free(scratch)

    si.setStateValidityChecker(valid)
    # OMPL steps by Euclidean distance, a fraction of the space's extent: ≤ resolution per joint.
    si.setStateValidityCheckingResolution(options.resolution / si.getMaximumExtent())
    si.setup()
    s, g = si.allocState(), si.allocState()
    for i in range(n):
        s[i] = float(start[i])
        g[i] = float(goal[i])
    problem = ob.ProblemDefinition(si)
    problem.setStartAndGoalStates(s, g)
    planner = PLANNERS[options.planner](si)
    if options.range > 0:
        planner.setRange(options.range)
    planner.setProblemDefinition(problem)
    planner.setup()
    status = planner.solve(options.time_budget)
    if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION:
        why = "" if str(status) in ("Timeout", "Approximate solution") else f" ({str(status).lower()})"
        return f"no path within {options.time_budget:g} s{why}"
    solution = problem.getSolutionPath()
    t_plan = time.perf_counter() - t0
    raw = _states(solution, n)
    if not options.simplify:
        return raw, raw, t_plan
    simplifier = og.PathSimplifier(si)
    simplifier.ropeShortcutPath(solution)
    simplifier.reduceVertices(solution)
    if options.shortcut_steps > 0:
        simplifier.partialShortcutPath(solution, options.shortcut_steps)
        simplifier.reduceVertices(solution)
    return raw, _states(solution, n), t_plan


def _seed(seed: int) -> None:
    """Seed OMPL's process-wide seed generator.

    OMPL logs an error when seeding after its first random numbers ("will not lead to
    deterministic sampling"), but it does reseed: samplers made afterwards draw from the new seed,
    which is what each plan does. The message is muted.
    """
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(seed)
    finally:
        ou.setLogLevel(level)


def _states(path: og.PathGeometric, n: int) -> NDArray[np.float64]:
    return np.array(
        [[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())], dtype=float
    )


def straight_path(
    checker: CollisionChecker, q_from: ArrayLike, q_to: ArrayLike, resolution: float = 0.02
) -> PathResult:
    """The straight joint-space segment ``q_from`` → ``q_to`` (n,) [rad] (the approach), if it is free.

    ``found`` is False with the first contact (or a joint limit) in ``status`` otherwise.
    """
    t0 = time.perf_counter()
    checks0 = checker.checks
    a = _joints(checker, q_from, "the approach start")
    b = _joints(checker, q_to, "the approach end")
    checks.number(resolution, "check resolution", GraspError, gt=0, unit="rad")
    for q, what in ((a, "approach start"), (b, "approach end")):
        problem = _end_problem(checker, q, what)
        if problem is not None:
            return _failed(a, problem, t0, checker, checks0, "straight")
    path = np.vstack([a, b])
    contact = _first_segment_contact(checker, path, resolution)
    if contact is not None:
        return _failed(a, f"the straight approach collides: {contact[1]}", t0, checker, checks0, "straight")
    return _outcome(path, "the straight approach is free", t0, checker, checks0, "straight")


def time_path(
    robot: RobotModel,
    path: ArrayLike,
    frame: str = "panda_hand_tcp",
    speed: float = GRASP_SPEED,
    *,
    step: float = 0.01,
) -> NDArray[np.float64]:
    """Times (K,) [s] from 0 at the waypoints of a joint path (K, n) [rad] moved through linearly.

    Each segment moves at constant joint velocity and lasts just long enough that ``frame``'s
    Cartesian speed stays ≤ ``speed`` [m/s] everywhere on it (checked on sub-steps of at most
    ``step`` [rad] per joint) and no joint exceeds its velocity limit.

    Raises:
        GraspError: a bad path, speed or step; RobotError: an unknown frame.
    """
    q = np.asarray(path, dtype=float)
    n = robot.n_joints
    if q.ndim != 2 or q.shape[1] != n or len(q) == 0 or not np.all(np.isfinite(q)):
        raise GraspError(f"a path must be finite joint angles of shape (K, {n}), got {q.shape}")
    checks.number(speed, "tool speed", GraspError, gt=0, unit="m/s")
    checks.number(step, "timing step", GraspError, gt=0, unit="rad")
    vmax = np.where(robot.limits.velocity > 0, robot.limits.velocity, np.inf)
    times = np.zeros(len(q))
    for k in range(len(q) - 1):
        a, b = q[k], q[k + 1]
        m = max(2, joint_steps(a, b, step))
        s = np.linspace(0.0, 1.0, m + 1)[:, None]
        p = robot.T_world_frame(a + s * (b - a), frame)[:, :3, 3]
        longest = float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        # Constant joint velocity: every sub-step takes duration/m, so the fastest one sets the pace.
        duration = max(m * longest / speed, float(np.max(np.abs(b - a) / vmax)))
        times[k + 1] = times[k] + duration
    return times
