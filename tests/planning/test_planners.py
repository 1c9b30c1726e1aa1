"""Both planners through the same tests: results, constraints, determinism, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.belief import BeliefOptions
from occlugrasp_cli.frontiers import Plane
from occlugrasp_cli.planning import (
    STATUSES,
    OptimizingPlanner,
    Planner,
    PlanningError,
    SamplingOptions,
    SamplingPlanner,
    SQPOptions,
    make_planner,
    plan_exploration,
)

from ..belief.fixtures import Q_START, camera_pose, camera_robot, occluded_problem, occluded_scene

PLANNERS = {
    "optimize": lambda: OptimizingPlanner(),
    "sample": lambda: SamplingPlanner(SamplingOptions(200)),
}


@pytest.fixture(params=sorted(PLANNERS))
def planner(request: pytest.FixtureRequest) -> Planner:
    return PLANNERS[request.param]()


def _scenes() -> list:
    """Problems of different shapes: horizons, a high table, a second region, a nearby box."""
    T0 = camera_pose()
    near_table = Plane(np.array([0.0, 0.0, 1.0]), -(float(T0[2, 3]) - 0.12), 0)
    return [
        occluded_problem(horizon=3),
        occluded_problem(horizon=5, face_size=0.25),
        occluded_problem(horizon=4, table=near_table),
        occluded_problem(horizon=2, options=BeliefOptions(occluders="frontiers")),
        occluded_problem(horizon=4, face_distance=0.2, depth=0.02, region_distance=0.6),
    ]


def test_every_returned_trajectory_meets_the_constraints(planner: Planner) -> None:
    for i, problem in enumerate(_scenes()):
        result = planner.plan(problem, np.random.default_rng(i))
        assert result.found, result.reason
        assert result.status in STATUSES
        U = result.controls[None]
        assert problem.violation(U)[0] == 0.0
        assert np.all(np.abs(result.controls) <= problem.control_bound + 1e-12)
        X = result.joints
        assert np.all(X[1:] >= problem.joint_lower - 1e-12) and np.all(X[1:] <= problem.joint_upper + 1e-12)
        p = result.camera_poses[:, :3, 3]
        assert np.all(np.linalg.norm(np.diff(p, axis=0), axis=1) <= problem.step_length + 1e-12)
        if problem.table is not None:
            assert np.all(p[1:] @ problem.table.normal + problem.table.d >= problem.options.table_clearance)


def test_results_describe_the_trajectory(planner: Planner) -> None:
    problem = occluded_problem(horizon=4)
    result = planner.plan(problem, np.random.default_rng(0))
    T, n = problem.shape
    assert result.controls.shape == (T, n)
    assert result.joints.shape == (T + 1, n)
    assert result.camera_poses.shape == (T + 1, 4, 4)
    assert result.trace.shape == (T + 1,) and result.region_trace.shape == (T + 1, 1)
    assert result.visibility.shape == (T, 1)
    assert np.allclose(result.joints, problem.rollout(result.controls)[0])
    assert np.allclose(result.camera_poses, camera_robot().T_world_camera(result.joints))
    assert result.cost == pytest.approx(float(problem.cost(result.controls[None])[0]), rel=1e-12)
    assert result.slope == problem.options.final_slope
    assert result.trace[0] == pytest.approx(np.trace(problem.covariances[0]))
    assert np.all(np.diff(result.trace) <= 1e-15)  # information only accumulates
    assert result.method == planner.method
    assert result.plan_time > 0 and result.iterations >= 1 and result.evaluations >= 1
    assert np.array_equal(result.start_joints, Q_START)
    d = result.to_dict()
    assert d["method"] == planner.method and len(d["controls"]) == T and d["status"] == result.status


def test_planners_explore_better_than_standing_still(planner: Planner) -> None:
    problem = occluded_problem(horizon=5)
    result = planner.plan(problem, np.random.default_rng(1))
    still = float(problem.cost(np.zeros((1, *problem.shape)))[0])
    assert result.cost < 0.9 * still
    assert result.trace[-1] < 0.1 * result.trace[0]


def test_the_same_seed_gives_the_same_plan(planner: Planner) -> None:
    problem = occluded_problem(horizon=3)
    a = planner.plan(problem, np.random.default_rng(7))
    b = planner.plan(problem, np.random.default_rng(7))
    assert np.array_equal(a.controls, b.controls)
    assert a.cost == b.cost


def test_nothing_to_explore_is_a_result_not_an_error(planner: Planner) -> None:
    fs = occluded_scene(with_region=False)
    fs = type(fs)(
        fs.camera_position, fs.table, (), fs.frontiers, fs.boxes, reason="no occluded unknown space"
    )
    result = plan_exploration(camera_robot(), fs, Q_START, planner, np.random.default_rng(0))
    assert not result.found and result.nothing_to_explore
    assert result.status == "nothing_to_explore"
    assert "no occluded unknown space" in result.reason
    assert not result.controls.any()
    assert np.allclose(result.joints, Q_START)


def test_a_start_outside_the_limits_names_the_joint(planner: Planner) -> None:
    q = Q_START.copy()
    q[5] = -0.5  # panda_joint6's lower limit is -0.0175
    with pytest.raises(PlanningError, match="panda_joint6"):
        plan_exploration(camera_robot(), occluded_scene(), q, planner, np.random.default_rng(0))


@pytest.mark.parametrize("horizon", [0, -1])
def test_a_non_positive_horizon_is_refused(planner: Planner, horizon: int) -> None:
    with pytest.raises(PlanningError, match="horizon"):
        plan_exploration(
            camera_robot(), occluded_scene(), Q_START, planner, np.random.default_rng(0), horizon=horizon
        )


@pytest.mark.parametrize("samples", [0, -5])
def test_a_non_positive_sample_count_is_refused(samples: int) -> None:
    with pytest.raises(PlanningError, match="samples"):
        SamplingOptions(samples)
    with pytest.raises(PlanningError, match="samples"):
        make_planner("sample", samples=samples)


def test_unknown_methods_and_bad_options_are_refused() -> None:
    with pytest.raises(PlanningError, match="optimize, sample"):
        make_planner("random")
    with pytest.raises(PlanningError, match="regions"):
        plan_exploration(
            camera_robot(),
            occluded_scene(),
            Q_START,
            OptimizingPlanner(),
            np.random.default_rng(0),
            regions=0,
        )
    for kwargs in ({"stages": 0}, {"shrink": 1.5}, {"trust_box": -1.0}, {"hessian": "newton"}):
        with pytest.raises(PlanningError):
            SQPOptions(**kwargs)
    assert isinstance(make_planner("optimize"), OptimizingPlanner)
    assert make_planner("sample", samples=17).options.samples == 17  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: SQPOptions(stages=True), "SQP option stages must be an integer >= 1, got True"),
        (lambda: SQPOptions(trust_box=True), "SQP option trust_box must be a finite number > 0"),
        (
            lambda: SQPOptions(accept_ratio=1.0),
            r"SQP option accept_ratio must be a finite number in \(0, 1\)",
        ),
        (lambda: SQPOptions(arcs=1), "SQP option arcs must be true or false"),
        (
            lambda: SQPOptions(hessian="newton"),
            "SQP option hessian must be one of bfgs, bfgs-scaled, bfgs-carry",
        ),
        (lambda: SamplingOptions(True), "the number of samples must be an integer >= 1, got True"),
        (
            lambda: SamplingOptions(amplitude=float("inf")),
            r"the sampling amplitude must be a finite number > 0 \[rad\]",
        ),
    ],
)
def test_options_refuse_bools_and_out_of_range_values(make, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(PlanningError, match=match):
        make()


def test_infinite_tolerances_and_factors_keep_their_meaning() -> None:
    # An infinite stage tolerance stops after the first stage; an infinite expansion jumps to the largest box.
    options = SQPOptions(stage_tolerance=float("inf"), expand=float("inf"), slope_factor=float("inf"))
    assert options.slopes[0] == options.initial_slope


def test_when_nothing_is_feasible_the_plan_says_so(planner: Planner) -> None:
    # A table above the camera: no pose is 5 cm above it.
    T0 = camera_pose()
    high = Plane(np.array([0.0, 0.0, 1.0]), -(float(T0[2, 3]) + 0.5), 0)
    problem = occluded_problem(horizon=2, table=high)
    result = planner.plan(problem, np.random.default_rng(0))
    assert not result.found and result.status == "infeasible"
    assert not result.controls.any()
