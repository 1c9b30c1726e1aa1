"""The batched fits and the clearance test behind handle detection (grasping.fitting, grasping.clearance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from occlugrasp_cli.geometry import perpendicular_basis
from occlugrasp_cli.grasping import clearance as clearance_module
from occlugrasp_cli.grasping import fitting
from occlugrasp_cli.grasping.handle_options import HandleOptions


def _curvatures_by_tangent_basis(coef: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The largest |principal curvature| (S, Q) of quadrics ``coef`` (S, 10) at Y (S, Q, 3), from
    the Hessian projected on an explicit tangent basis (the textbook way)."""
    a, b, c, d, e, f, g, h, i = (coef[:, k, None] for k in range(9))
    x, y, z = Y[..., 0], Y[..., 1], Y[..., 2]
    grad = np.stack(
        [2 * a * x + d * y + e * z + g, 2 * b * y + d * x + f * z + h, 2 * c * z + e * x + f * y + i], -1
    )
    H = np.array([[[2 * s[0], s[3], s[4]], [s[3], 2 * s[1], s[5]], [s[4], s[5], 2 * s[2]]] for s in coef])
    gnorm = np.linalg.norm(grad, axis=-1)
    t1, t2 = perpendicular_basis(grad / gnorm[..., None])
    p = np.einsum("sqi,sij,sqj->sq", t1, H, t1) / gnorm
    q = np.einsum("sqi,sij,sqj->sq", t1, H, t2) / gnorm
    r = np.einsum("sqi,sij,sqj->sq", t2, H, t2) / gnorm
    disc = np.sqrt(0.25 * (p - r) ** 2 + q * q)
    return np.maximum(np.abs(0.5 * (p + r) + disc), np.abs(0.5 * (p + r) - disc))


def test_curvature_from_trace_and_norm_is_the_tangent_basis_curvature() -> None:
    rng = np.random.default_rng(3)
    coef = rng.normal(size=(40, 10))
    Y = rng.normal(size=(40, 9, 3))
    valid = np.ones((40, 9), dtype=bool)
    kap, normal, axis, ok = fitting.curvature_axes(coef, Y, valid)
    expected = np.median(_curvatures_by_tangent_basis(coef, Y), axis=1)  # 9 points: the median is one of them
    assert ok.all()
    np.testing.assert_allclose(kap, expected, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0)
    np.testing.assert_allclose(np.einsum("sd,sd->s", axis, normal), 0.0, atol=1e-9)


def test_curvature_axes_of_a_cylinder() -> None:
    """x² + y² − r² = 0: |κ| = 1 / r everywhere, the axis is z, the normal radial."""
    r = 0.6
    th = np.linspace(0.2, 1.4, 7)
    Y = np.stack([r * np.cos(th), r * np.sin(th), np.linspace(-0.3, 0.3, 7)], -1)[None]
    coef = np.array([[1.0, 1.0, 0, 0, 0, 0, 0, 0, 0, -r * r]])
    kap, normal, axis, ok = fitting.curvature_axes(coef, Y, np.ones((1, 7), dtype=bool))
    assert ok[0] and kap[0] == pytest.approx(1 / r)
    assert abs(axis[0, 2]) == pytest.approx(1.0)
    assert normal[0] == pytest.approx([math.cos(th[3]), math.sin(th[3]), 0.0])


def test_curvature_median_skips_invalid_points() -> None:
    rng = np.random.default_rng(4)
    coef = rng.normal(size=(6, 10))
    Y = rng.normal(size=(6, 8, 3))
    valid = np.ones((6, 8), dtype=bool)
    valid[:3, 5:] = False  # 5 valid points in the first three sets: another median rank
    kap, *_ = fitting.curvature_axes(coef, Y, valid)
    every = _curvatures_by_tangent_basis(coef, Y)
    for s in range(6):
        values = np.sort(every[s, valid[s]])
        assert kap[s] == pytest.approx(values[(len(values) - 1) // 2], rel=1e-9)


def _neighbourhoods(rng: np.random.Generator, S: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Points on cylinders of random radii and their neighbourhood ids (S, K), some padded."""
    P = []
    for _ in range(S):
        th = rng.uniform(0, 1.5, K)
        radius = rng.uniform(0.01, 0.05)
        P.append(np.stack([radius * np.cos(th), radius * np.sin(th), rng.uniform(-0.02, 0.02, K)], -1))
    points = np.concatenate(P) + rng.normal(0, 3e-4, (S * K, 3))
    ids = np.arange(S * K).reshape(S, K)
    ids[::3, K - 5 :] = -1
    return points, ids


def test_quadric_blocks_on_threads_give_the_single_thread_fits(monkeypatch: pytest.MonkeyPatch) -> None:
    points, ids = _neighbourhoods(np.random.default_rng(5), 50, 40)
    opt = HandleOptions(curvature_points=30)
    monkeypatch.setattr(fitting, "_BLOCK", 8)  # 7 blocks: more than the workers
    monkeypatch.setattr(fitting, "_WORKERS", 1)
    one = fitting.fit_quadrics(points, ids, opt)
    monkeypatch.setattr(fitting, "_WORKERS", 3)
    many = fitting.fit_quadrics(points, ids, opt)
    assert one.passed.any()
    for a, b in zip(one, many, strict=True):
        np.testing.assert_array_equal(a, b)


def test_clearance_measures_the_arc_only_where_it_decides() -> None:
    """min_arc 0 accepts what the ring test accepts; a positive min_arc only removes shells."""
    rng = np.random.default_rng(6)
    th = rng.uniform(0, math.radians(100), 800)  # a 100° strip of a 2 cm cylinder, 8 cm tall
    points = np.stack([0.02 * np.cos(th), 0.02 * np.sin(th), rng.uniform(-0.04, 0.04, 800)], -1)
    points += rng.normal(0, 3e-4, points.shape)
    tree = cKDTree(points)
    centre = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.01], [0.05, 0.0, 0.0]])
    axis = np.tile([0.0, 0.0, 1.0], (3, 1))
    radius, extent = np.array([0.02, 0.02, 0.02]), np.full(3, 0.02)
    opt = HandleOptions()
    ring = clearance_module.clearance(points, tree, centre, axis, radius, extent, opt, 0.0)
    assert ring.tolist() == [True, True, False]
    assert clearance_module.clearance(
        points, tree, centre, axis, radius, extent, opt, math.radians(90)
    ).tolist() == [
        True,
        True,
        False,
    ]
    assert not clearance_module.clearance(
        points, tree, centre, axis, radius, extent, opt, math.radians(110)
    ).any()
