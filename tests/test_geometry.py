"""The shared vector geometry: unit vectors, the three basis conventions, the voxel-mean filter."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.geometry import (
    METRES_PER_RADIAN,
    cell_sums,
    horizontal_basis,
    perpendicular_basis,
    rotation_with_z,
    unit,
    voxel_filter,
    voxel_keys,
)


def directions(n: int = 500) -> np.ndarray:
    """Random unit vectors and the awkward ones: the axes, their negatives, near the switch at 0.9."""
    rng = np.random.default_rng(0)
    v = unit(rng.normal(size=(n, 3)))
    edge = unit(
        np.array([[0.9, np.sqrt(1 - 0.81), 0.0], [0.0, 0.3, 0.9], [-0.95, 0.1, 0.2], [0.1, 0.2, -0.97]])
    )
    return np.vstack([v, np.eye(3), -np.eye(3), edge])


def test_unit_scales_rows_and_keeps_zero_vectors() -> None:
    v = np.array([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0], [1e-100, 0.0, 0.0]])
    out = unit(v)
    np.testing.assert_allclose(out, [[0.6, 0.0, 0.8], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert unit(np.array([0.0, 2.0, 0.0])).tolist() == [0.0, 1.0, 0.0]


def test_perpendicular_basis_is_right_handed_orthonormal_with_its_helper() -> None:
    a = directions()
    u, v = perpendicular_basis(a)
    R = np.stack([u, v, a], axis=-1)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # u ⟂ the helper: +x unless a is near ±x, then +y.
    near_x = np.abs(a[:, 0]) >= 0.9
    np.testing.assert_allclose(u[~near_x, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(u[near_x, 1], 0.0, atol=1e-12)
    # One vector gives the rows of the batch.
    u0, v0 = perpendicular_basis(a[7])
    assert u0.tobytes() == u[7].tobytes() and v0.tobytes() == v[7].tobytes()


def test_horizontal_basis_keeps_its_first_vector_level() -> None:
    for a in directions():
        u, v = horizontal_basis(a)
        R = np.column_stack([u, v, a])
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        if abs(a[2]) < 0.9:
            assert abs(u[2]) < 1e-12  # u = a × z: horizontal
        else:
            assert abs(u[0]) < 1e-12  # u = a × x


def test_rotation_with_z_has_the_axis_as_third_column() -> None:
    np.testing.assert_array_equal(rotation_with_z(np.array([0.0, 0.0, 2.0])), np.eye(3))
    for a in directions():
        R = rotation_with_z(3.0 * a)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R[:, 2], a, atol=1e-15)
        if not np.allclose(a, [0.0, 0.0, 1.0]):
            # The negatives of perpendicular_basis' pair (x = helper × a).
            u, v = perpendicular_basis(a)
            np.testing.assert_allclose(R[:, :2], -np.column_stack([u, v]), atol=1e-12)


def test_voxel_filter_means_each_cube_in_lexicographic_order() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 0.3, size=(3000, 3))
    cell = 0.05
    cubes = np.floor(pts / cell).astype(np.int64)
    ref_cubes, inv = np.unique(cubes, axis=0, return_inverse=True)  # rows sorted lexicographically
    inv = inv.reshape(-1)
    ref = np.array([pts[inv == k].mean(axis=0) for k in range(len(ref_cubes))])
    out = voxel_filter(pts, cell)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    # Keys sort like the cubes, and one key per cube.
    keys = voxel_keys(pts, cell)
    assert len(np.unique(keys)) == len(ref_cubes)
    order = np.argsort(keys, kind="stable")
    sorted_cubes = cubes[order]
    lex = np.lexsort(sorted_cubes.T[::-1])
    np.testing.assert_array_equal(lex, np.arange(len(lex)))
    assert voxel_filter(np.zeros((0, 3)), cell).shape == (0, 3)
    one = np.array([[0.01, 0.02, 0.03], [0.03, 0.04, 0.01]])
    np.testing.assert_allclose(voxel_filter(one, 1.0), [[0.02, 0.03, 0.02]])


def test_cell_sums_add_each_cells_rows() -> None:
    values = np.arange(15, dtype=float).reshape(5, 3)
    inverse = np.array([1, 0, 1, 2, 0])
    np.testing.assert_array_equal(
        cell_sums(inverse, values, 4),
        [[3 + 12, 4 + 13, 5 + 14], [0 + 6, 1 + 7, 2 + 8], [9, 10, 11], [0, 0, 0]],
    )


def test_the_orientation_weight_is_02_metres_per_radian() -> None:
    assert METRES_PER_RADIAN == 0.2
