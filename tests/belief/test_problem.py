"""The exploration problem: the batched cost, finite-difference gradients, dynamics and constraints."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from occlugrasp_cli.belief import (
    FD_STEP,
    BeliefError,
    BeliefOptions,
    CameraModel,
    ExplorationProblem,
    central_difference,
)
from occlugrasp_cli.belief.projection import scale_to_step
from occlugrasp_cli.frontiers import Plane
from occlugrasp_cli.robot import builtin_robot

from .fixtures import Q_START, camera_pose, camera_robot, occluded_problem, occluded_scene


def _smooth(X: np.ndarray) -> np.ndarray:
    """A smooth test function of batches (B, k) and its gradient."""
    return np.sum(np.sin(X[:, :-1]) * np.exp(0.5 * X[:, 1:]), axis=1) + 0.1 * np.sum(X**4, axis=1)


def _smooth_gradient(x: np.ndarray) -> np.ndarray:
    g = 0.4 * x**3
    g[:-1] += np.cos(x[:-1]) * np.exp(0.5 * x[1:])
    g[1:] += 0.5 * np.sin(x[:-1]) * np.exp(0.5 * x[1:])
    return g


def test_central_difference_matches_the_exact_gradient_of_a_smooth_function() -> None:
    x = np.random.default_rng(0).uniform(-1.0, 1.0, 35)
    f0, g = central_difference(_smooth, x, FD_STEP)
    assert f0 == pytest.approx(_smooth(x[None])[0])
    assert np.allclose(g, _smooth_gradient(x), rtol=1e-7, atol=1e-8)
    # The O(h²) error: a 16× larger step makes it about 256× larger, still small.
    _, coarse = central_difference(_smooth, x, 16 * FD_STEP)
    assert np.max(np.abs(coarse - _smooth_gradient(x))) > 10 * np.max(np.abs(g - _smooth_gradient(x)))


def test_batched_gradient_equals_one_evaluation_per_variable() -> None:
    problem = occluded_problem(horizon=3)
    U = problem.project(np.random.default_rng(1).uniform(-0.1, 0.1, (1, *problem.shape)))[0]
    for slope in (3.0, 81.0):
        f0, g = problem.cost_and_gradient(U, slope, per_step=False)
        assert f0 == pytest.approx(float(problem.cost(U[None], slope)[0]))
        h = FD_STEP
        loop = np.empty(problem.shape)
        for t in range(problem.horizon):
            for j in range(problem.n_joints):
                up, down = U.copy(), U.copy()
                up[t, j] += h
                down[t, j] -= h
                loop[t, j] = (problem.cost(up[None], slope)[0] - problem.cost(down[None], slope)[0]) / (2 * h)
        assert np.allclose(g, loop, rtol=1e-9, atol=1e-9)
        assert np.abs(g).max() > 0


def test_the_per_step_gradient_agrees_with_plain_central_differences() -> None:
    # Differencing each pose's terms in the joints (chain rule to the controls) is the same
    # gradient to O(h²); the cost it returns is the evaluator's.
    for problem in (occluded_problem(horizon=3), occluded_problem(horizon=4, region_offset=(0.12, 0.0))):
        rng = np.random.default_rng(3)
        for _ in range(3):
            U = problem.project(rng.uniform(-0.1, 0.1, (1, *problem.shape)))[0]
            for slope in (1.0, 9.0, 81.0):
                f0, g = problem.cost_and_gradient(U, slope)
                f1, reference = problem.cost_and_gradient(U, slope, per_step=False)
                assert f0 == pytest.approx(f1, rel=1e-12)
                assert np.allclose(g, reference, rtol=1e-5, atol=1e-6 * np.abs(reference).max())


def test_the_fd_gradient_of_the_cost_agrees_with_a_richardson_reference() -> None:
    # Where the cost is smooth (a gentle slope, the region partly in view), h = 2⁻¹⁴ is accurate.
    problem = occluded_problem(horizon=2, region_offset=(0.12, 0.0))
    U = np.full(problem.shape, 0.01)
    g = problem.gradient(U, 3.0)

    def d(h: float) -> np.ndarray:
        return problem.gradient(U, 3.0, step=h)

    h = 1e-3
    reference = (4 * d(h / 2) - d(h)) / 3  # Richardson: O(h⁴)
    assert np.allclose(g, reference, rtol=1e-4, atol=1e-6 * np.abs(reference).max())


def test_camera_positions_and_jacobians_match_pinocchio() -> None:
    problem = occluded_problem()
    robot = camera_robot()
    X = Q_START + np.random.default_rng(2).normal(0.0, 0.2, (4, 7))
    J = problem.camera_positions_and_jacobians(X)[1]
    model, data = robot.pin_model, robot.pin_model.createData()
    frame = model.getFrameId("camera")
    for x, J_fd in zip(X, J, strict=True):
        q = robot.to_pin_q(x)
        J_pin = pin.computeFrameJacobian(model, data, q, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        assert np.allclose(J_fd, J_pin, atol=1e-8)


def test_camera_positions_and_jacobians_come_from_one_call_with_the_same_values() -> None:
    problem = occluded_problem()
    X = Q_START + np.random.default_rng(4).normal(0.0, 0.2, (6, 7))
    p, J = problem.camera_positions_and_jacobians(X)
    assert np.array_equal(p, camera_robot().T_world_camera(X)[:, :3, 3])
    assert np.array_equal(J[2], problem.camera_positions_and_jacobians(X[2:3])[1][0])
    assert J.shape == (6, 3, 7)


def test_the_scaled_step_positions_are_the_cameras_at_the_scaled_steps() -> None:
    # scale_to_step's positions are the forward kinematics at x + s·step, to the bit (the
    # projection uses them instead of another FK call).
    problem = occluded_problem(horizon=2)
    robot = camera_robot()
    rng = np.random.default_rng(5)
    x = Q_START + rng.normal(0.0, 0.05, (8, 7))
    step = rng.uniform(-1.0, 1.0, (8, 7)) * problem.control_bound
    p_prev = robot.T_world_camera(x)[:, :3, 3]
    length = np.linalg.norm(robot.T_world_camera(x + step)[:, :3, 3] - p_prev, axis=1)
    limit = 0.5 * float(np.max(length))
    s, p = scale_to_step(robot, x, step, p_prev, length, limit, positions=True)
    assert np.array_equal(s, scale_to_step(robot, x, step, p_prev, length, limit))
    assert np.array_equal(p, robot.T_world_camera(x + s[:, None] * step)[:, :3, 3])
    assert np.all((s > 0) & (s < 1))
    assert np.all(np.linalg.norm(p - p_prev, axis=1) <= limit + 1e-12)


def test_the_cost_is_vectorized_and_adds_up() -> None:
    problem = occluded_problem(horizon=4)
    U = problem.project(np.random.default_rng(3).uniform(-0.2, 0.2, (20, *problem.shape)))
    costs = problem.cost(U)
    assert costs.shape == (20,)
    one_by_one = np.array([problem.cost(u[None])[0] for u in U])
    assert np.allclose(costs, one_by_one, rtol=1e-12)
    ev = problem.evaluate(U)
    assert np.allclose(ev.cost, ev.control_cost + ev.trace_cost + ev.penalty)
    opts = problem.options
    assert np.allclose(ev.control_cost, opts.control_weight * np.sum(U**2, axis=(1, 2)))
    assert np.allclose(ev.trace_cost, opts.trace_weight * ev.trace[:, 1:].sum(axis=(1, 2)))
    assert np.allclose(ev.trace, np.trace(ev.covariance, axis1=-2, axis2=-1))
    assert np.allclose(ev.joints, problem.rollout(U))
    assert np.allclose(
        ev.camera_poses, camera_robot().T_world_camera(ev.joints.reshape(-1, 7)).reshape(20, 5, 4, 4)
    )
    assert np.allclose(problem.controls_from_joints(ev.joints[3]), U[3])


def test_projection_makes_any_controls_feasible_and_keeps_feasible_ones() -> None:
    problem = occluded_problem(horizon=5)
    wild = np.random.default_rng(4).uniform(-3.0, 3.0, (50, *problem.shape))
    assert not problem.feasible(wild).any()
    U = problem.project(wild)
    assert problem.feasible(U).all()
    assert np.all(np.abs(U) <= problem.control_bound + 1e-15)
    X = problem.rollout(U)[:, 1:]
    assert np.all(X - problem.joint_lower >= -1e-12) and np.all(X - problem.joint_upper <= 1e-12)
    p = problem.evaluate(U).camera_poses[..., :3, 3]
    assert np.all(np.linalg.norm(np.diff(p, axis=1), axis=-1) <= problem.step_length + 1e-12)
    assert np.allclose(problem.project(U), U, rtol=0.0, atol=1e-12)  # a fixed point
    small = problem.project(np.full((1, *problem.shape), 1e-3))
    assert np.array_equal(small, np.full((1, *problem.shape), 1e-3))


def test_projection_shortens_a_long_step_along_its_direction() -> None:
    problem = occluded_problem(horizon=2)
    U = np.zeros((1, *problem.shape))
    U[0, 0] = 0.8 * problem.control_bound * np.array([1, -1, 1, 1, -1, 1, 1])  # far more than 10 cm
    p0 = problem.start_pose[:3, 3]
    long = float(np.linalg.norm(problem.evaluate(U).camera_poses[0, 1, :3, 3] - p0))
    assert long > 2 * problem.step_length
    V = problem.project(U)
    moved = float(np.linalg.norm(problem.evaluate(V).camera_poses[0, 1, :3, 3] - p0))
    assert moved == pytest.approx(problem.step_length, rel=0.01)
    ratio = V[0, 0] / U[0, 0]
    assert np.allclose(ratio, ratio[0]) and 0 < ratio[0] < 0.6  # scaled, not redirected


def test_violations_name_each_constraint() -> None:
    problem = occluded_problem(horizon=2)
    T0 = camera_pose()
    zero = np.zeros((1, *problem.shape))
    assert problem.violation(zero)[0] == 0.0
    big = zero.copy()
    big[0, 0, 0] = problem.control_bound[0] * 1.5  # over the control box
    assert problem.violation(big)[0] > 0
    # A table just below the camera: staying put is fine, going down 8 cm is not.
    height = float(T0[2, 3])
    fs = occluded_scene(table=Plane(np.array([0.0, 0.0, 1.0]), -(height - 0.06), 0))
    low = ExplorationProblem.from_frontiers(camera_robot(), fs, Q_START, horizon=2)
    assert low.violation(zero)[0] == 0.0
    down = np.zeros((1, 2, 7))
    down[0, 0, 3] = -0.1  # the elbow lowers the camera
    moved = low.evaluate(down).camera_poses[0, 1, 2, 3] - height
    assert moved < -0.02
    assert low.violation(down)[0] == pytest.approx(low.options.table_clearance - (0.06 + moved), abs=1e-9)
    assert low.evaluate(down).penalty[0] > 0


def test_the_control_box_follows_the_velocity_limits() -> None:
    options = BeliefOptions(step_duration=1.5, velocity_fraction=0.2)
    problem = occluded_problem(options=options)
    limits = camera_robot().limits
    assert np.allclose(problem.control_bound, 0.2 * limits.velocity * 1.5)
    assert problem.step_length == pytest.approx(0.05 * 1.5)


def test_start_outside_the_limits_is_refused_naming_the_joint() -> None:
    q = Q_START.copy()
    q[3] = 0.5  # panda_joint4's upper limit is -0.0698
    with pytest.raises(BeliefError, match="panda_joint4"):
        ExplorationProblem.from_frontiers(camera_robot(), occluded_scene(), q)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": -3}, "horizon"),
        ({"regions": 0}, "regions"),
        ({"start": np.zeros(6)}, "start joints"),
        ({"start": np.full(7, np.nan)}, "start joints"),
    ],
)
def test_bad_problem_inputs_are_refused(change: dict, match: str) -> None:
    kwargs = {"horizon": 3, "regions": 2}
    start = change.pop("start", Q_START)
    kwargs.update(change)
    with pytest.raises(BeliefError, match=match):
        ExplorationProblem.from_frontiers(camera_robot(), occluded_scene(), start, **kwargs)


def test_a_robot_without_camera_and_bad_covariances_are_refused() -> None:
    with pytest.raises(BeliefError, match="camera"):
        ExplorationProblem(builtin_robot("panda"), Q_START, np.zeros((1, 3)), np.eye(3)[None], horizon=2)
    with pytest.raises(BeliefError, match="positive definite"):
        ExplorationProblem(camera_robot(), Q_START, np.zeros((1, 3)), -np.eye(3)[None], horizon=2)
    with pytest.raises(BeliefError, match="shape"):
        occluded_problem().cost(np.zeros((2, 4, 7)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"trace_weight": -1.0}, "trace_weight"),
        ({"step_duration": 0.0}, "step_duration"),
        ({"velocity_fraction": 1.5}, "velocity_fraction"),
        ({"occluders": "walls"}, "occluders must be one of boxes, frontiers"),
        ({"final_slope": float("nan")}, "final_slope"),
        ({"control_weight": True}, "control_weight must be a finite number >= 0, got True"),
    ],
)
def test_bad_belief_options_are_refused(kwargs: dict, match: str) -> None:
    with pytest.raises(BeliefError, match=match):
        BeliefOptions(**kwargs)


def test_a_problem_without_regions_costs_only_the_controls() -> None:
    problem = ExplorationProblem.from_frontiers(
        camera_robot(), occluded_scene(with_region=False), Q_START, horizon=2, camera=CameraModel()
    )
    U = np.full((1, 2, 7), 0.01)
    assert problem.n_regions == 0
    assert problem.cost(U)[0] == pytest.approx(problem.options.control_weight * 14 * 1e-4)


def test_a_gradient_at_the_same_controls_reuses_the_poses_and_gives_the_same_bits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import occlugrasp_cli.belief.gradient as gradient

    problem = occluded_problem(horizon=3)
    U = np.random.default_rng(7).normal(0.0, 0.02, problem.shape)
    calls: list[int] = []
    real = gradient.camera_poses

    def counted(robot, q):  # type: ignore[no-untyped-def]
        calls.append(len(q))
        return real(robot, q)

    monkeypatch.setattr(gradient, "camera_poses", counted)
    first = [problem.cost_and_gradient(U, slope) for slope in (1.0, 9.0, 81.0)]
    assert len(calls) == 1  # one set of poses for the three slopes
    for slope, (f, g) in zip((1.0, 9.0, 81.0), first, strict=True):
        problem._pose_cache = None  # recomputed from scratch: the same bits
        f2, g2 = problem.cost_and_gradient(U, slope)
        assert f == f2 and np.array_equal(g, g2)
    assert len(calls) == 4
    V = U.copy()
    V[0, 0] += 1e-3  # other controls, or another step, are not served from the cache
    problem.cost_and_gradient(V, 9.0)
    problem.cost_and_gradient(V, 9.0, step=2 * FD_STEP)
    assert len(calls) == 6
    assert not np.array_equal(problem.cost_and_gradient(U, 9.0)[1], problem.cost_and_gradient(V, 9.0)[1])
