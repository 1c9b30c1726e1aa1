"""The gated EKF: information form against the paper's covariance form, gating, positive definiteness."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlugrasp_cli.belief import ekf_update, information_increment, trace_of_inverse
from occlugrasp_cli.planning import OptimizingPlanner

from .fixtures import occluded_problem


def _random_spd(rng: np.random.Generator, n: int, scale: float = 0.01) -> np.ndarray:
    A = rng.normal(size=(n, 3, 3))
    return scale * (A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3))


def test_information_form_equals_the_covariance_form() -> None:
    rng = np.random.default_rng(0)
    n = 50
    S = _random_spd(rng, n)
    R = Rotation.random(n, random_state=1).as_matrix()
    noise = rng.uniform(1e-6, 1e-2, (n, 3))
    for delta in (np.zeros(n), np.full(n, 0.3), np.ones(n), rng.uniform(0, 1, n)):
        by_ekf = ekf_update(S, R, noise, delta)
        by_information = np.linalg.inv(np.linalg.inv(S) + information_increment(R, noise, delta))
        assert np.allclose(by_ekf, by_information, rtol=1e-6, atol=1e-12)


def test_the_trace_shrinks_only_when_the_region_is_visible() -> None:
    rng = np.random.default_rng(1)
    S = _random_spd(rng, 20)
    R = Rotation.random(20, random_state=2).as_matrix()
    noise = rng.uniform(1e-6, 1e-3, (20, 3))
    trace = np.trace(S, axis1=1, axis2=2)
    unchanged = ekf_update(S, R, noise, np.zeros(20))
    assert np.allclose(unchanged, S)
    previous = trace
    for delta in (0.01, 0.1, 0.5, 1.0):  # more visible: more information
        after = np.trace(ekf_update(S, R, noise, np.full(20, delta)), axis1=1, axis2=2)
        assert np.all(after < previous)
        previous = after


def test_covariances_stay_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(2)
    S = _random_spd(rng, 10, scale=0.05)
    information = np.linalg.inv(S)
    for step in range(30):
        R = Rotation.random(10, random_state=10 + step).as_matrix()
        noise = rng.uniform(1e-8, 1e-2, (10, 3))  # down to the depth noise at close range
        delta = rng.choice([0.0, 1e-6, 0.2, 1.0], size=10)
        S = ekf_update(S, R, noise, delta)
        information = information + information_increment(R, noise, delta)
        assert np.allclose(S, np.swapaxes(S, 1, 2))
        assert np.all(np.linalg.eigvalsh(S) > 0)
        assert np.all(np.linalg.eigvalsh(information) > 0)
    assert np.allclose(trace_of_inverse(information), np.trace(S, axis1=1, axis2=2), rtol=1e-5)


def test_trace_of_inverse_matches_a_batched_inverse() -> None:
    rng = np.random.default_rng(3)
    L = np.linalg.inv(_random_spd(rng, 200, scale=1e-4))  # information from 1/(1 cm)² … 1/(1 mm)²
    L = L + information_increment(
        Rotation.random(200, random_state=4).as_matrix(), np.full((200, 3), 1e-6), 1.0
    )
    assert np.allclose(trace_of_inverse(L), np.trace(np.linalg.inv(L), axis1=1, axis2=2), rtol=1e-9)


def test_the_rollout_trace_drops_exactly_at_the_visible_steps() -> None:
    problem = occluded_problem(horizon=5)
    # Stay put for two steps (the region is behind the occluder), then follow a plan that sees it.
    plan = OptimizingPlanner().plan(problem, np.random.default_rng(0))
    seen = plan.controls.copy()
    U = np.zeros((1, *problem.shape))
    U[0, 2:] = seen[:3]
    ev = problem.evaluate(U, slope=np.inf)
    delta = ev.visibility[0, :, 0]
    trace = ev.trace[0, :, 0]
    assert delta[:2].tolist() == [0.0, 0.0] and delta.max() == 1.0
    for t in range(problem.horizon):
        if delta[t] == 0.0:
            assert trace[t + 1] == pytest.approx(trace[t], rel=1e-12)
        else:
            assert trace[t + 1] < (1.0 - 1e-3) * trace[t]
    first = int(np.argmax(delta > 0))
    assert trace[first + 1] < 0.01 * trace[first]  # one view with depth noise resolves a region
    cov = ev.covariance[0]
    assert np.allclose(cov, np.swapaxes(cov, -1, -2))
    assert np.all(np.linalg.eigvalsh(cov) > 0)
