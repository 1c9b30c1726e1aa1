"""The SQP: never worse than its start, agrees with SLSQP, survives QP failures; its QP and BFGS."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from occlugrasp_cli.belief import BeliefOptions, ExplorationProblem
from occlugrasp_cli.planning import (
    OptimizingPlanner,
    QPResult,
    SQPOptions,
    TrustRegionQP,
    damped_bfgs,
    look_at_arcs,
)

from ..belief.fixtures import COVARIANCE, Q_START, TABLE, camera_pose, camera_robot, occluded_problem


@pytest.mark.parametrize("seed", range(4))
def test_the_result_is_never_costlier_than_the_initialization(seed: int) -> None:
    rng = np.random.default_rng(seed)
    problem = occluded_problem(
        horizon=int(rng.integers(2, 6)),
        face_size=float(rng.uniform(0.1, 0.3)),
        region_offset=(float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.05))),
    )
    planner = OptimizingPlanner()
    result = planner.plan(problem, np.random.default_rng(seed))
    assert result.found
    assert result.cost <= result.initial_cost
    # The initialization is the cheapest candidate at the final slope, so no candidate beats the plan.
    candidates = planner.initial_candidates(problem, np.random.default_rng(seed))
    assert result.cost <= float(problem.cost(candidates).min())
    assert [s["slope"] for s in result.stages] == list(SQPOptions().slopes[: len(result.stages)])


def test_a_worse_last_stage_does_not_replace_the_best_trajectory(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = occluded_problem(horizon=4)
    real = OptimizingPlanner._stage
    ends: list[float] = []

    def last_stage_goes_home(self: OptimizingPlanner, problem_: ExplorationProblem, qp, z0, slope, B0=None):  # type: ignore[no-untyped-def]
        stage = real(self, problem_, qp, z0, slope, B0)
        if slope == SQPOptions().slopes[-1]:
            stage.controls = np.zeros(problem_.shape)  # feasible, but sees nothing
        ends.append(float(problem_.cost(stage.controls[None])[0]))
        return stage

    monkeypatch.setattr(OptimizingPlanner, "_stage", last_stage_goes_home)
    result = OptimizingPlanner(SQPOptions(stage_tolerance=0.0)).plan(problem, np.random.default_rng(0))
    still = float(problem.cost(np.zeros((1, *problem.shape)))[0])
    assert ends[-1] == pytest.approx(still) and result.cost < 0.5 * still
    assert result.cost == pytest.approx(min([result.initial_cost, *ends]))


def _small_problem(slope: float) -> ExplorationProblem:
    """T = 2, one region beside the image centre, no occluder; weights scaled to O(1) costs."""
    T0 = camera_pose()
    R, o = T0[:3, :3], T0[:3, 3]
    mean = o + 0.9 * R[:, 2] + 0.25 * R[:, 0] + 0.1 * R[:, 1]
    options = BeliefOptions(trace_weight=1e5, control_weight=1.0, final_slope=slope)
    return ExplorationProblem(
        camera_robot(), Q_START, mean[None], COVARIANCE[None], horizon=2, table=TABLE, options=options
    )


def test_the_sqp_optimum_agrees_with_slsqp() -> None:
    slope = 3.0
    problem = _small_problem(slope)
    T, n = problem.shape
    start = np.zeros(T * n)
    sqp = OptimizingPlanner(
        SQPOptions(
            initial_slope=slope,
            stages=1,
            candidates=0,
            arcs=False,
            min_improvement=1e-12,
            relative_improvement=0.0,
            max_iterations=300,
            min_trust_box=1e-8,
        )
    )
    result = sqp.plan(problem, np.random.default_rng(0))  # starts at zero controls, the only candidate

    C = np.kron(np.tril(np.ones((T, T))), np.eye(n))
    x0 = np.tile(problem.start, T)
    bound = np.tile(problem.control_bound, T)

    def step_slack(z: np.ndarray) -> np.ndarray:
        p = camera_robot().T_world_camera(problem.rollout(z.reshape(1, T, n))[0])[:, :3, 3]
        return problem.step_length - np.linalg.norm(np.diff(p, axis=0), axis=1)

    reference = minimize(
        lambda z: float(problem.cost(z.reshape(1, T, n), slope)[0]),
        start,
        jac=lambda z: problem.gradient(z.reshape(T, n), slope).ravel(),
        method="SLSQP",
        bounds=list(zip(-bound, bound, strict=True)),
        constraints=[
            {"type": "ineq", "fun": lambda z: C @ z + x0 - np.tile(problem.joint_lower, T)},
            {"type": "ineq", "fun": lambda z: np.tile(problem.joint_upper, T) - C @ z - x0},
            {"type": "ineq", "fun": step_slack},
        ],
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert reference.success, reference.message
    start_cost = float(problem.cost(start.reshape(1, T, n))[0])
    assert reference.fun < 0.9 * start_cost  # the optimum is well away from the start
    assert result.cost == pytest.approx(reference.fun, rel=0.01)
    assert np.abs(result.controls - reference.x.reshape(T, n)).max() < 0.02


def test_a_failing_qp_keeps_the_best_trajectory(monkeypatch: pytest.MonkeyPatch) -> None:
    problem = occluded_problem(horizon=3)
    calls = {"n": 0}
    real = TrustRegionQP.solve

    def flaky(self: TrustRegionQP, *args: object, **kwargs: object) -> QPResult:
        calls["n"] += 1
        if calls["n"] >= 2:
            return QPResult(False, np.zeros(problem.horizon * problem.n_joints), "numerical error", 0.0)
        return real(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(TrustRegionQP, "solve", flaky)
    result = OptimizingPlanner().plan(problem, np.random.default_rng(0))
    assert calls["n"] >= 2
    assert result.status == "solver_failed"
    assert "QP failed" in result.reason and "numerical error" in result.reason
    assert result.found and result.cost <= result.initial_cost
    assert problem.violation(result.controls[None])[0] == 0.0


def test_a_qp_exception_becomes_a_failed_solve(monkeypatch: pytest.MonkeyPatch) -> None:
    import cvxpy as cp

    from occlugrasp_cli.planning import qp as qp_module

    qp = TrustRegionQP(2, 3, False, "cvxpy")

    def boom(*args: object, **kwargs: object) -> None:
        raise cp.error.SolverError("Clarabel gave up")

    monkeypatch.setattr(qp.problem, "solve", boom)
    k = 6
    out = qp.solve(np.ones(k), np.eye(k), (-np.ones(k), np.ones(k)), (-np.ones(k), np.ones(k)))
    assert not out.ok and "Clarabel gave up" in out.status and not out.step.any()

    def direct_boom(*args: object, **kwargs: object) -> None:
        raise ValueError("Clarabel gave up directly")

    monkeypatch.setattr(qp_module.clarabel, "DefaultSolver", direct_boom)
    out = TrustRegionQP(2, 3, False).solve(
        np.ones(k), np.eye(k), (-np.ones(k), np.ones(k)), (-np.ones(k), np.ones(k))
    )
    assert not out.ok and "gave up directly" in out.status and not out.step.any()


def test_an_unknown_qp_backend_is_refused() -> None:
    with pytest.raises(ValueError, match="clarabel, cvxpy"):
        TrustRegionQP(2, 3, False, "osqp")


def test_the_direct_and_cvxpy_qps_give_the_same_step() -> None:
    T, n = 3, 4
    k = T * n
    rng = np.random.default_rng(5)
    direct, reference = TrustRegionQP(T, n, True), TrustRegionQP(T, n, True, "cvxpy")
    for _ in range(5):
        g = rng.normal(0.0, 5.0, k)
        A = rng.normal(size=(k, k))
        Lt = np.linalg.cholesky(A @ A.T / k + np.eye(k)).T
        box = (-rng.uniform(0.05, 0.3, k), rng.uniform(0.05, 0.3, k))
        joints = (-rng.uniform(0.05, 0.3, k), rng.uniform(0.05, 0.3, k))
        step = (rng.normal(0.0, 0.3, (T, 3, k)), rng.normal(0.0, 0.03, (T, 3)), 0.1)
        a = direct.solve(g, Lt, box, joints, step)
        b = reference.solve(g, Lt, box, joints, step)
        assert a.ok and b.ok
        assert np.allclose(a.step, b.step, atol=1e-4)
        assert a.predicted == pytest.approx(b.predicted, rel=1e-4)
        moved = np.linalg.norm(np.einsum("tik,k->ti", step[0], a.step) + step[1], axis=1)
        assert np.all(moved <= 0.1 + 1e-5)


def test_the_qp_is_compiled_once_per_shape_and_solves_the_box_case_exactly() -> None:
    a = TrustRegionQP.get(3, 7, True)
    assert TrustRegionQP.get(3, 7, True) is a
    assert TrustRegionQP.get(3, 7, False) is not a
    assert TrustRegionQP.get(3, 7, True, "cvxpy").problem.is_dpp()
    qp = TrustRegionQP.get(3, 7, False)
    rng = np.random.default_rng(0)
    k = 21
    g = rng.normal(0.0, 5.0, k)
    b = 4.0
    lb, ub = -rng.uniform(0.05, 0.3, k), rng.uniform(0.05, 0.3, k)
    wide = (np.full(k, -10.0), np.full(k, 10.0))
    out = qp.solve(g, np.sqrt(b) * np.eye(k), (lb, ub), wide)
    assert out.ok
    expected = np.clip(-g / b, lb, ub)  # separable: each coordinate clipped
    assert np.allclose(out.step, expected, atol=1e-5)
    assert out.predicted == pytest.approx(-(g @ expected + 0.5 * b * expected @ expected), rel=1e-4)
    # The joint-change constraint (cumulative sums) binds when it is tight.
    tight = (np.full(k, -0.01), np.full(k, 0.01))
    out = qp.solve(g, np.sqrt(b) * np.eye(k), (lb, ub), tight)
    assert np.all(np.abs(qp.cumulative @ out.step) <= 0.01 + 1e-5)


def test_damped_bfgs_keeps_the_hessian_positive_definite() -> None:
    rng = np.random.default_rng(1)
    A = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    B = np.eye(5)
    damped = 0
    for i in range(20):
        s = rng.normal(size=5)
        # Every other step has negative curvature (sᵀy < 0): plain BFGS would lose definiteness.
        y = A @ s if i % 2 else -0.5 * s + 0.1 * rng.normal(size=5)
        damped += float(s @ y) < 0.2 * float(s @ B @ s)
        B = damped_bfgs(B, s, y)
        assert np.allclose(B, B.T)
        np.linalg.cholesky(B)  # raises unless positive definite
    assert damped >= 10
    # With enough curvature (θ = 1) it is plain BFGS: the secant equation holds.
    s = rng.normal(size=5)
    B = damped_bfgs(np.eye(5), s, A @ s)
    assert np.allclose(B @ s, A @ s)


def test_the_upward_look_at_arc_rises_and_keeps_the_region_in_view() -> None:
    problem = occluded_problem(horizon=2)
    arcs = look_at_arcs(problem)
    assert problem.feasible(arcs).all()
    poses = problem.evaluate(arcs).camera_poses
    up = poses[0]  # ARC_DIRECTIONS[0] is "up" (later steps run into the arm's reach: not tested)
    assert np.all(np.diff(up[:, 2, 3]) > 0.05)
    assert np.all(np.linalg.norm(np.diff(up[:, :3, 3], axis=0), axis=1) > 0.9 * problem.step_length)
    target = problem.means[0]
    for T in up[1:]:
        view = (target - T[:3, 3]) / np.linalg.norm(target - T[:3, 3])
        assert float(view @ T[:3, 2]) > np.cos(np.radians(2.0))


def test_the_stopping_threshold_is_absolute_for_large_costs_and_relative_for_tiny_ones() -> None:
    from occlugrasp_cli.planning.sqp import _threshold

    opts = SQPOptions()
    assert _threshold(opts, 50.0) == pytest.approx(1e-3 + 0.5)
    assert _threshold(opts, -50.0) == pytest.approx(1e-3 + 0.5)
    assert _threshold(opts, 0.01) == pytest.approx(2e-4 + 1e-4)  # not 1e-3: that is 10 % of the cost


def test_one_clarabel_solver_takes_every_solve_of_a_shape() -> None:
    # The direct backend keeps one solver per shape and updates its numbers: A's fixed pattern must
    # hold every nonzero a camera-step block can have, and an updated solve must give the step a
    # new solver gives (within the solver's tolerances), also after a failed solve.
    import scipy.sparse as sp

    rng = np.random.default_rng(6)
    T, n = 3, 4
    k = T * n
    qp = TrustRegionQP(T, n, True)
    rows, cols, ptr, shape = qp._pattern
    mask = np.zeros(shape, dtype=bool)
    mask[rows, cols] = True
    assert np.array_equal(mask[: 4 * k], qp._linear != 0)
    assert sp.csc_matrix((np.ones(len(rows)), rows, ptr), shape=shape).nnz == mask.sum()

    def problem_data() -> tuple:
        L = np.linalg.cholesky(np.eye(k) * 30.0 + 0.1 * (lambda M: M @ M.T)(rng.normal(size=(k, k))))
        G = np.tril(np.ones((T, T)))[:, None, :, None] * rng.normal(size=(T, 3, T, n))  # u_s, s ≤ t
        h = rng.normal(0.0, 0.02, (T, 3))
        trust = float(rng.uniform(0.05, 0.3))
        box = (-trust * np.ones(k), trust * np.ones(k))
        return rng.normal(size=k), L.T, box, box, (G.reshape(T, 3, k), h, 0.1)

    cases = [problem_data() for _ in range(6)]
    steps = [qp.solve(*c).step for c in cases]  # the first builds the solver, the others update it
    assert qp._solver is not None
    for case, step in zip(cases, steps, strict=True):
        fresh = TrustRegionQP(T, n, True).solve(*case)
        assert fresh.ok and np.allclose(step, fresh.step, atol=1e-4)
    g, Lt, box, joints, (G, h, length) = cases[0]
    bad = qp.solve(g * np.nan, Lt, box, joints, (G, h, length))
    assert not bad.ok and qp._solver is None  # a failed solve drops the solver
    assert np.allclose(qp.solve(*cases[1]).step, steps[1], atol=1e-4)


def test_a_plan_does_not_depend_on_the_plans_solved_before_it_in_the_process() -> None:
    # A reused solver keeps its first data's scaling: each plan (one get) must start a new one, so
    # a sweep's trial gives the same steps whatever its worker process planned earlier.
    rng = np.random.default_rng(11)
    T, n = 3, 4
    k = T * n

    def case() -> tuple:
        L = np.linalg.cholesky(np.eye(k) * 30.0 + 0.1 * (lambda M: M @ M.T)(rng.normal(size=(k, k))))
        G = np.tril(np.ones((T, T)))[:, None, :, None] * rng.normal(size=(T, 3, T, n))
        box = (-0.2 * np.ones(k), 0.2 * np.ones(k))
        return rng.normal(size=k), L.T, box, box, (G.reshape(T, 3, k), rng.normal(0.0, 0.02, (T, 3)), 0.1)

    earlier, plan = [case() for _ in range(3)], [case() for _ in range(3)]
    first = TrustRegionQP.get(T, n, True)
    alone = [first.solve(*c).step for c in plan]
    for c in earlier:  # another plan in between
        TrustRegionQP.get(T, n, True).solve(*c)
    qp = TrustRegionQP.get(T, n, True)
    assert qp is first
    again = [qp.solve(*c).step for c in plan]
    assert all(np.array_equal(a, b) for a, b in zip(alone, again, strict=True))


def test_a_rejected_step_inside_the_box_is_not_solved_for_again(monkeypatch: pytest.MonkeyPatch) -> None:
    # Every step is rejected (the projection sends it back to where it started): the trust box
    # shrinks by the same factors with or without the skip, but QPs whose box still holds the
    # last rejected step (they would return it again) are not solved.
    import occlugrasp_cli.planning.sqp as sqp

    problem = occluded_problem(horizon=3)
    monkeypatch.setattr(ExplorationProblem, "project", lambda self, U: np.zeros_like(np.asarray(U)))
    solves: list[float] = []
    real = TrustRegionQP.solve

    def counted(self: TrustRegionQP, g, Lt, bounds, joint_bounds, step_model=None):  # type: ignore[no-untyped-def]
        out = real(self, g, Lt, bounds, joint_bounds, step_model)
        solves.append(sqp._reach(self, out.step))
        return out

    monkeypatch.setattr(TrustRegionQP, "solve", counted)
    options = SQPOptions(candidates=0, arcs=False, initial_slope=27.0, stages=1, trust_box=1.0)
    skipped = OptimizingPlanner(options).plan(problem, np.random.default_rng(0))
    with_skip = list(solves)
    solves.clear()
    monkeypatch.setattr(sqp, "_reach", lambda qp, step: np.inf)  # never skip
    every = OptimizingPlanner(options).plan(problem, np.random.default_rng(0))
    assert skipped.stages[0]["ended"] == every.stages[0]["ended"] == "trust box collapsed"
    assert skipped.stages[0]["trust_box"] == every.stages[0]["trust_box"]
    assert np.array_equal(skipped.joints, every.joints)
    assert 0 < len(with_skip) < len(solves)  # the first steps lie well inside the box of 1 rad
