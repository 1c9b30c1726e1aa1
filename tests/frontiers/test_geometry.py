"""The fast geometry helpers of Alg. 1 against plain reference computations on random data."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from occlugrasp_cli.frontiers.geometry import (
    OrientedBox,
    Plane,
    _cross,
    _min_area_rectangle,
    fit_box,
    front_face,
    project,
    table_basis,
    upright_box,
)
from occlugrasp_cli.geometry import voxel_filter


def random_box(rng: np.random.Generator) -> OrientedBox:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 2] = -q[:, 2]
    return OrientedBox(rng.uniform(-0.2, 0.2, 3), q, rng.uniform(0.05, 0.4, 3), "pca")


def test_project_is_the_matrix_product() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(500, 3))
    v, m = rng.normal(size=3), rng.normal(size=(3, 7))
    np.testing.assert_allclose(project(p, v), p @ v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(project(p, m), p @ m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(project(p, m[:, :1].T[0]), p @ m[:, 0], rtol=0, atol=1e-12)
    assert project(p, m).shape == (500, 7)


def test_voxel_filter_is_the_per_cell_mean_in_row_order() -> None:
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.3, 0.5, size=(4000, 3))
    pts[:500] = pts[500:1000] + rng.normal(scale=1e-3, size=(500, 3))  # shared cells
    keys = np.floor(pts / 0.05).astype(np.int64)
    cells, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    ref = np.array([pts[inv == k].mean(axis=0) for k in range(len(cells))])
    out = voxel_filter(pts, 0.05)
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    assert voxel_filter(np.zeros((0, 3)), 0.05).shape == (0, 3)


def test_contains_matches_the_box_frame_test() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        box = random_box(rng)
        pts = box.centre + rng.uniform(-0.3, 0.3, size=(2000, 3))
        local = (pts - box.centre) @ box.axes
        for margin in (0.0, 0.02):
            ref = np.all(np.abs(local) <= 0.5 * box.extent + margin, axis=1)
            assert 0 < ref.sum() < len(pts)
            np.testing.assert_array_equal(box.contains(pts, margin), ref)


def test_upright_box_from_a_known_hull_is_the_fitted_box() -> None:
    rng = np.random.default_rng(4)
    table = Plane(np.array([0.02, -0.01, 1.0]) / np.linalg.norm([0.02, -0.01, 1.0]), 0.01, 0)
    basis = table_basis(table)
    np.testing.assert_allclose(basis.T @ basis, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(basis[:, 2], table.normal)
    for _ in range(5):
        pts = rng.normal(scale=[0.1, 0.05, 0.0], size=(300, 3)) + np.array([0.6, 0.0, 0.0])
        pts[:, 2] = rng.uniform(0.03, 0.3, len(pts))  # above the table: the box reaches down to it
        ref = fit_box(pts, "upright", table)
        xy = np.stack([project(pts, basis[:, 0]), project(pts, basis[:, 1])], axis=1)
        hull = xy[ConvexHull(xy).vertices]
        for box in (
            upright_box(xy, table.height(pts), table),
            upright_box(xy, table.height(pts), table, hull=np.roll(hull, 3, axis=0), basis=basis),
        ):
            assert ref is not None
            np.testing.assert_allclose(box.centre, ref.centre, atol=1e-12)
            np.testing.assert_allclose(box.axes, ref.axes, atol=1e-12)
            np.testing.assert_allclose(box.extent, ref.extent, atol=1e-12)
            assert np.all(box.contains(pts, 1e-9))


def test_front_face_is_the_first_best_of_all_faces() -> None:
    rng = np.random.default_rng(9)
    for _ in range(50):
        box = random_box(rng)
        camera = box.centre + rng.normal(size=3)
        ray = box.centre - camera
        ray = ray / np.linalg.norm(ray)
        ref = max(box.faces(), key=lambda f: float(-(f[1] @ ray)))
        got = front_face(box, camera)
        for a, b in zip(got, ref, strict=True):
            np.testing.assert_array_equal(a, b)
    axis_box = OrientedBox(np.zeros(3), np.eye(3), np.ones(3), "pca")  # ties: the first in faces()' order
    camera = np.array([-1.0, -1.0, 0.0])
    np.testing.assert_array_equal(front_face(axis_box, camera)[1], [-1.0, 0.0, 0.0])


def test_min_area_rectangle_is_the_first_smallest_caliper_rectangle_to_the_bit() -> None:
    """Against one caliper angle at a time (the plain formulas): the same angle, centre and size."""
    rng = np.random.default_rng(11)
    for n in (3, 7, 40, 300):
        xy = rng.normal(size=(n, 2)) * [0.3, 0.1] + [0.5, -0.2]
        hull = xy[ConvexHull(xy).vertices]
        edges = np.roll(hull, -1, axis=0) - hull
        angles = np.sort(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2))
        best = None
        for a in angles:
            c, s = np.cos(angles), np.sin(angles)  # as the array of every angle gives them
            i = int(np.flatnonzero(angles == a)[0])
            u = c[i] * hull[:, 0] + s[i] * hull[:, 1]
            v = -s[i] * hull[:, 0] + c[i] * hull[:, 1]
            area = (u.max() - u.min()) * (v.max() - v.min())
            if best is None or area < best[0]:
                best = (area, float(a), np.array([u.min(), v.min()]), np.array([u.max(), v.max()]))
        assert best is not None
        _, t, lo, hi = best
        R = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
        centre, angle, size = _min_area_rectangle(xy)
        assert angle == t
        np.testing.assert_array_equal(size, hi - lo)
        np.testing.assert_array_equal(centre, ((lo + hi) / 2) @ R)
        # Every point inside the rectangle (rounding aside).
        local = (xy - centre) @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        assert np.all(np.abs(local) <= size / 2 + 1e-9)


def test_cross_is_numpys_to_the_bit() -> None:
    rng = np.random.default_rng(12)
    for _ in range(200):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-3, 3), rng.normal(size=3)
        np.testing.assert_array_equal(_cross(a, b), np.cross(a, b))
