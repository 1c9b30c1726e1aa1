"""MPC helpers: which controls to execute, and planning a recorded session end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occlugrasp_cli.frontiers import Plane, extract_regions
from occlugrasp_cli.mapping import fuse_session
from occlugrasp_cli.planning import (
    PlanResult,
    controls_to_execute,
    make_planner,
    make_problem,
    plan_exploration,
)
from occlugrasp_cli.planning.result import result_from_controls
from occlugrasp_cli.session import open_session

from ..belief.fixtures import Q_START, TABLE, camera_robot, occluded_scene

SAMPLE = Path(__file__).resolve().parents[2] / "sample_sessions" / "kitchen"


def _plan(horizon: int = 5) -> PlanResult:
    return plan_exploration(
        camera_robot(),
        occluded_scene(),
        Q_START,
        make_planner("optimize"),
        np.random.default_rng(0),
        horizon=horizon,
    )


def test_all_but_the_last_control_are_executed() -> None:
    result = _plan()
    run = controls_to_execute(result, camera_robot(), TABLE)
    assert run.steps == 4
    assert np.array_equal(run.controls, result.controls[:4])
    assert np.array_equal(run.joints, result.joints[:5])
    travel = np.sum(np.linalg.norm(np.diff(result.camera_poses[:5, :3, 3], axis=0), axis=1))
    assert run.camera_travel == pytest.approx(travel)
    assert "all but the last" in run.reason


def test_execution_stops_before_too_much_travel_or_the_table() -> None:
    result = _plan()
    p = result.camera_poses[:, :3, 3]
    first = float(np.linalg.norm(p[1] - p[0]))
    second = first + float(np.linalg.norm(p[2] - p[1]))
    run = controls_to_execute(result, camera_robot(), TABLE, max_travel=0.5 * (first + second))
    assert run.steps == 1 and "travel" in run.reason
    # Lower the camera step by step (the elbow folds), with a table between steps 2 and 3.
    problem = make_problem(camera_robot(), occluded_scene(), Q_START)
    U = np.zeros(problem.shape)
    U[:, 3] = -0.08
    down = result_from_controls(
        problem, U, found=True, status="sampled", reason="", method="sample", initial_cost=0.0,
        iterations=1, evaluations=1, plan_time=0.0,
    )  # fmt: skip
    z = down.camera_poses[:, 2, 3]
    assert np.all(np.diff(z) < 0)
    table = Plane(np.array([0.0, 0.0, 1.0]), -0.5 * (z[2] + z[3]), 0)
    run = controls_to_execute(down, camera_robot(), table, frames=["camera"])
    assert run.steps == 2 and "camera would go below the table" in run.reason
    assert controls_to_execute(result, camera_robot(), None, max_steps=2).steps == 2


def test_a_plan_that_found_nothing_executes_nothing() -> None:
    fs = occluded_scene(with_region=False)
    result = plan_exploration(
        camera_robot(), fs, Q_START, make_planner("sample", samples=10), np.random.default_rng(0)
    )
    run = controls_to_execute(result, camera_robot(), TABLE)
    assert run.steps == 0 and run.controls.shape == (0, 7) and run.joints.shape == (1, 7)


def test_a_recorded_session_plans_with_both_methods() -> None:
    session = open_session(SAMPLE)
    fused = fuse_session(session)
    assert fused.joints is not None
    frontiers = extract_regions(fused.map, fused.T_world_camera[-1][:3, 3])
    assert frontiers.regions
    robot = session.robot
    problem = make_problem(robot, frontiers, fused.joints[-1])
    results = {
        method: plan_exploration(
            robot, frontiers, fused.joints[-1], make_planner(method, samples=200), np.random.default_rng(0)
        )
        for method in ("optimize", "sample")
    }
    for result in results.values():
        assert result.found
        assert problem.violation(result.controls[None])[0] == 0.0
        assert result.cost < result.initial_cost  # both do better than staying put
    assert results["optimize"].cost <= results["sample"].cost
