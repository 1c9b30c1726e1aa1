"""Cluster splitting and the shadow sampling of Alg. 1 against plain reference computations: the
fast versions (windows, CSR graphs, column-wise lattices) must give the very same answers."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from occlugrasp_cli.frontiers.geometry import OrientedBox, Plane, fit_box
from occlugrasp_cli.frontiers.grids import flat_strides, flat_view
from occlugrasp_cli.frontiers.segmentation import (
    Occluder,
    _components,
    free_fraction,
)
from occlugrasp_cli.frontiers.shadows import facing_faces, occluded_voxels, pyramid_slice, union_outside
from occlugrasp_cli.mapping import Bounds, TsdfMap

UP = np.array([0.0, 0.0, 1.0])


def small_map() -> TsdfMap:
    return TsdfMap(Bounds((0.0, -0.4, -0.05), (1.0, 0.4, 0.5)), 0.01)


def upright(centre, extent, yaw: float) -> OrientedBox:
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return OrientedBox(np.asarray(centre, float), axes, np.asarray(extent, float), "upright")


def test_free_fraction_is_the_share_of_free_lattice_points() -> None:
    m = small_map()
    rng = np.random.default_rng(5)
    free = rng.random(m.shape) < 0.3
    for box in (
        upright([0.5, 0.0, 0.15], [0.2, 0.1, 0.3], 0.4),
        upright([0.95, 0.35, 0.1], [0.3, 0.3, 0.2], 1.0),
    ):
        half = np.maximum(0.5 * box.extent - 0.01, 0.0)
        axes = [np.arange(-h, h + 1e-9, 0.02) + (h % 0.02) / 2 if h > 0.02 else np.zeros(1) for h in half]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        ijk = m.world_to_index(box.centre + grid @ box.axes.T)
        ijk = ijk[m.in_map(ijk)]  # the second box reaches out of the map
        ref = float(np.mean(free[ijk[:, 0], ijk[:, 1], ijk[:, 2]]))
        assert abs(free_fraction(m, free, box) - ref) < 1e-12
    assert free_fraction(m, free, upright([0.5, 0.0, 0.1], [0.03, 0.04, 0.05], 0.0)) == 0.0  # no inside
    assert free_fraction(m, free, upright([2.5, 0.0, 0.1], [0.3, 0.3, 0.2], 0.2)) == 0.0  # outside the map


def test_components_rank_pieces_largest_first_as_on_the_whole_graph() -> None:
    rng = np.random.default_rng(6)
    pts = rng.uniform(0, 1, size=(1500, 3)) * [1.0, 1.0, 0.05]
    pairs = cKDTree(pts).query_pairs(0.04, output_type="ndarray")
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    for share in (0.3, 0.7, 1.0):
        subset = np.flatnonzero(rng.random(len(pts)) < share)
        rank, sizes = _components(subset, pairs, len(pts))
        # Reference: components on the whole cloud's graph, pieces sorted by size (stable).
        inside = np.zeros(len(pts), bool)
        inside[subset] = True
        e = pairs[inside[pairs[:, 0]] & inside[pairs[:, 1]]]
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(pts), len(pts)))
        comp = connected_components(g, directed=False)[1][subset]
        labels = list(dict.fromkeys(comp.tolist()))  # in order of their first point
        pieces = sorted((subset[comp == c] for c in labels), key=len, reverse=True)
        assert len(sizes) == len(pieces) > 1
        np.testing.assert_array_equal(sizes, [len(p) for p in pieces])
        for r, piece in enumerate(pieces):
            np.testing.assert_array_equal(subset[rank == r], piece)
    rank, sizes = _components(np.zeros(0, dtype=np.intp), pairs, len(pts))
    assert len(rank) == len(sizes) == 0


def reference_shadow(m, unknown, step, camera, faces, table, box, min_height) -> set[tuple[int, int, int]]:
    """Every test on every sampled voxel of the pyramids' slice, no windows."""
    sx, sy, sz = pyramid_slice(m, camera, faces)
    sub = unknown[sx, sy, sz][::step, ::step, ::step]
    index = [np.arange(sl.start, sl.stop, step) for sl in (sx, sy, sz)]
    g = np.stack(np.meshgrid(*index, indexing="ij"), axis=-1).reshape(-1, 3)
    p = m.index_to_world(g)
    shadow = np.zeros(len(p), bool)
    for f in faces:
        inside = (p - f.centre) @ f.normal < 0
        c = f.corners
        for i in range(4):
            n = np.cross(c[i] - camera, c[(i + 1) % 4] - camera)
            n = -n if n @ (f.centre - camera) < 0 else n
            inside &= (p - camera) @ n >= 0
        shadow |= inside
    keep = sub.reshape(-1) & shadow & (table.height(p) >= min_height) & ~box.contains(p)
    return {tuple(x) for x in g[keep].tolist()}


def test_occluded_voxels_are_the_unknown_ones_in_the_shadow_outside_the_box() -> None:
    m = small_map()
    rng = np.random.default_rng(7)
    unknown = rng.random(m.shape) < 0.8
    table = Plane(np.array([0.0, 0.0, 1.0]), 0.0, 0)
    for camera, box in (
        (np.array([0.1, 0.05, 0.45]), upright([0.5, 0.0, 0.12], [0.1, 0.25, 0.24], 0.3)),
        (np.array([0.15, -0.3, 0.3]), upright([0.6, 0.1, 0.1], [0.2, 0.05, 0.2], -0.5)),
    ):
        faces = facing_faces(box, camera)
        got = occluded_voxels(m, unknown, 2, camera, faces, table, box, 0.01)
        ref = reference_shadow(m, unknown, 2, camera, faces, table, box, 0.01)
        assert len(ref) > 500
        # Boundary voxels may differ by rounding between the two formulas, no more.
        assert len({tuple(x) for x in got.tolist()} ^ ref) <= 2
        assert len(got) == len({tuple(x) for x in got.tolist()})
        # Behind the box as seen from the camera.
        far = np.linalg.norm(m.index_to_world(got) - camera, axis=1)
        assert np.all(far > np.linalg.norm(box.centre - camera) - 0.5 * np.linalg.norm(box.extent))


def test_union_outside_is_one_cell_per_marked_cell_outside_every_box() -> None:
    m = small_map()
    rng = np.random.default_rng(8)
    boxes = [upright([0.5, 0.0, 0.12], [0.2, 0.2, 0.24], 0.3), upright([0.7, 0.2, 0.1], [0.1, 0.1, 0.2], 0.0)]
    voxels = [np.unique(rng.integers([30, 10, 0], [90, 70, 40], size=(3000, 3)), axis=0) for _ in range(3)]
    step = 2
    got = union_outside(m, voxels, boxes, step)
    cells = np.unique(np.vstack(voxels) // step, axis=0)
    pts = m.index_to_world(cells * step + (step - 1) / 2)
    ref = pts[~(boxes[0].contains(pts) | boxes[1].contains(pts))]
    assert 0 < len(ref) < len(pts)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(union_outside(m, voxels[:1], boxes, step), m.index_to_world(voxels[0]))


def test_a_part_is_observed_only_with_its_face_centre_on_its_points() -> None:
    pts = np.random.default_rng(9).uniform([0.5, -0.1, 0.0], [0.52, 0.1, 0.2], size=(200, 3))
    box = fit_box(pts, "upright", Plane(UP, 0.0, 0))
    whole = Occluder(pts, box, 0.0, 0.3, split=False)
    part = Occluder(pts, box, 0.0, 0.6, split=True)
    assert whole.observed(0.5) and part.observed(0.5)
    assert not Occluder(pts, box, 0.0, 0.4, split=True).observed(0.5)
    assert not Occluder(pts, box, 0.9, 0.6, split=True, centred=False).observed(0.5)


def test_free_fraction_without_the_grid_reads_the_map_at_the_lattice_points() -> None:
    m = small_map()
    rng = np.random.default_rng(8)
    store = m._mirror  # the dense mirror, filled directly (a map with random observations)
    nx, ny, nz = m.shape
    store["weight"][:nx, :ny, :nz] = (rng.random(m.shape) < 0.7).astype(np.float32)
    store["tsdf"][:nx, :ny, :nz] = rng.uniform(-1, 1, m.shape).astype(np.float32)
    m._views.clear()
    free = m.free
    assert 0 < free.mean() < 1
    for box in (
        upright([0.5, 0.0, 0.15], [0.2, 0.1, 0.3], 0.4),
        upright([0.95, 0.35, 0.1], [0.3, 0.3, 0.2], 1.0),
        upright([0.5, 0.0, 0.1], [0.03, 0.04, 0.05], 0.0),
        upright([0.5, 0.0, 0.2], [0.4, 0.3, 0.3], 0.2),  # >= 1000 lattice points inside the map: flat
    ):
        assert free_fraction(m, None, box) == free_fraction(m, free, box)


def test_flat_view_holds_each_element_at_its_strides() -> None:
    block = np.random.default_rng(9).random((9, 8, 7)).astype(np.float32)
    a = block[:6, :5, :4]  # a view as the map's grids are: of a padded C-order block
    st = flat_strides(a)
    assert st == (56, 7, 1)
    flat = flat_view(a, st)
    ijk = np.argwhere(np.ones(a.shape, bool))
    np.testing.assert_array_equal(flat[ijk @ np.array(st)], a[ijk[:, 0], ijk[:, 1], ijk[:, 2]])
    assert not flat.flags.writeable
    assert flat_strides(block[::-1]) is None
