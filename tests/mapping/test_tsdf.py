"""TsdfMap: voxel classes from synthetic views, incremental = batch, save/load, bounds and memory checks."""

from __future__ import annotations

import weakref

import numpy as np
import pytest

from occlugrasp_cli.errors import FusionError
from occlugrasp_cli.mapping import Bounds, TsdfMap
from occlugrasp_cli.session import Intrinsics
from occlugrasp_cli.transforms import make_transform

INTR = Intrinsics(96, 72, 80.0, 80.0, 47.5, 35.5)
BOUNDS = Bounds((-0.6, -0.6, 0.0), (0.6, 0.6, 1.6))


def box_scene_depth(T_world_camera: np.ndarray) -> np.ndarray:
    """Ray-cast depth of a wall at z = 1.2 and a box [-0.1, 0.1]² × [0.6, 0.8] in front of it, by hand."""
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    d_cam = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], -1)
    R, p = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = d_cam @ R.T  # world ray per unit camera z
    best = np.full(u.shape, np.inf)
    t_wall = (1.2 - p[2]) / d[..., 2]
    best = np.where(t_wall > 0, t_wall, best)
    # Box front face z = 0.6 (the camera looks along +z), with x, y inside the box.
    t_box = (0.6 - p[2]) / d[..., 2]
    hit = p[:2] + t_box[..., None] * d[..., :2]
    on_box = (t_box > 0) & np.all(np.abs(hit) <= 0.1, axis=-1)
    best = np.where(on_box & (t_box < best), t_box, best)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def views() -> list[np.ndarray]:
    return [make_transform([x, 0.0, 0.0]) for x in (-0.03, 0.0, 0.03)]


def fused(voxel: float = 0.02) -> TsdfMap:
    m = TsdfMap(BOUNDS, voxel)
    for T in views():
        m.integrate_depth(box_scene_depth(T), INTR, T)
    return m


def classes_at(m: TsdfMap, points: list[list[float]]) -> list[str]:
    ijk = m.world_to_index(points)
    out = []
    for i, j, k in ijk:
        out.append("unknown" if m.unknown[i, j, k] else "free" if m.free[i, j, k] else "surface")
    return out


def test_free_surface_unknown_split() -> None:
    m = fused()
    got = classes_at(
        m,
        [
            [0.0, 0.0, 0.3],  # between camera and box: free
            [0.0, 0.0, 0.6],  # on the box face: surface
            [0.0, 0.0, 0.7],  # inside the box, beyond the truncation band: unknown
            [0.0, 0.0, 1.0],  # behind the box, in its shadow: unknown
            [0.35, 0.0, 1.0],  # beside the box, in front of the wall: free
            [0.35, 0.0, 1.2],  # on the wall: surface
            [0.35, 0.0, 1.45],  # behind the wall: unknown
            [0.55, 0.5, 0.1],  # outside every frustum: unknown
        ],
    )
    assert got == ["free", "surface", "unknown", "unknown", "free", "surface", "unknown", "unknown"]
    counts = m.class_counts()
    assert sum(counts.values()) == np.prod(m.shape)
    assert counts["free"] > counts["surface"] > 0


def test_surface_points_lie_on_the_true_surfaces() -> None:
    m = fused()
    pts = m.surface_points()
    assert len(pts) > 500
    on_wall = np.abs(pts[:, 2] - 1.2)
    on_box = np.where(np.all(np.abs(pts[:, :2]) <= 0.1 + 1e-6, axis=1), np.abs(pts[:, 2] - 0.6), np.inf)
    err = np.minimum(on_wall, on_box)
    assert np.median(err) < 0.25 * m.voxel_size
    assert np.percentile(err, 95) < 1.0 * m.voxel_size


def test_surface_points_are_the_surface_clouds_points_in_its_order() -> None:
    m = fused()
    # surface_points skips the normals and crops in numpy: the same points, same order, as the cloud.
    np.testing.assert_array_equal(m.surface_points(), np.asarray(m.surface_cloud().points))
    tight = TsdfMap(Bounds((-0.6, -0.6, 0.0), (0.05, 0.6, 1.6)), 0.02)  # bounds that cut the box face
    for T in views():
        tight.integrate_depth(box_scene_depth(T), INTR, T)
    np.testing.assert_array_equal(tight.surface_points(), np.asarray(tight.surface_cloud().points))
    assert len(tight.surface_points()) > 0


def test_incremental_equals_batch_and_reset() -> None:
    a = fused()
    b = TsdfMap(BOUNDS, 0.02)
    for T in views():
        b.integrate_depth(box_scene_depth(T), INTR, T)
        _ = b.class_counts()  # reading between integrations must not change the result
    np.testing.assert_array_equal(a.tsdf, b.tsdf)
    np.testing.assert_array_equal(a.weight, b.weight)
    assert a.frames == b.frames == 3
    b.reset()
    assert b.frames == 0 and b.unknown.all()


def test_save_load_round_trip_and_continue(tmp_path) -> None:
    m = TsdfMap(BOUNDS, 0.02)
    T0, T1, T2 = views()
    m.integrate_depth(box_scene_depth(T0), INTR, T0)
    m.save(tmp_path / "map.npz")
    loaded = TsdfMap.load(tmp_path / "map.npz")
    np.testing.assert_array_equal(loaded.tsdf, m.tsdf)
    np.testing.assert_array_equal(loaded.weight, m.weight)
    assert (loaded.voxel_size, loaded.truncation, loaded.bounds, loaded.frames) == (
        m.voxel_size,
        m.truncation,
        m.bounds,
        1,
    )
    for x in (m, loaded):
        x.integrate_depth(box_scene_depth(T1), INTR, T1)
        x.integrate_depth(box_scene_depth(T2), INTR, T2)
    np.testing.assert_allclose(loaded.tsdf, m.tsdf, atol=1e-6)
    np.testing.assert_allclose(loaded.weight, m.weight, atol=1e-6)
    with pytest.raises(FusionError, match="not a saved TSDF map"):
        (tmp_path / "junk.npz").write_bytes(b"junk")
        TsdfMap.load(tmp_path / "junk.npz")


def test_voxel_world_conversion() -> None:
    m = TsdfMap(BOUNDS, 0.05)
    ijk = np.array([[0, 0, 0], [3, 4, 5], [23, 23, 31]])
    centres = m.index_to_world(ijk)
    np.testing.assert_allclose(centres[0], [-0.575, -0.575, 0.025])
    np.testing.assert_array_equal(m.world_to_index(centres), ijk)
    assert m.in_map(ijk).all() and not m.in_map([[24, 0, 0]]).any()
    assert m.shape == (24, 24, 32)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("0,0,0,1,1", "6 numbers"),
        ("0,0,0,1,1,x", "6 numbers"),
        ("0,0,0,1,-1,1", "inverted along y"),
        ("0,0,0,0,1,1", "empty or inverted along x"),
    ],
)
def test_bad_bounds(text: str, needle: str) -> None:
    with pytest.raises(FusionError, match=needle):
        Bounds.parse(text)


def test_bounds_are_six_numbers_not_bools_or_text() -> None:
    for lo in ((True, 0.0, 0.0), ("0", 0.0, 0.0), (0.0, 0.0), ((0.0,), (0.0,), (0.0,))):
        with pytest.raises(FusionError, match="bounds need 6 finite numbers"):
            Bounds(lo, (1.0, 1.0, 1.0))  # type: ignore[arg-type]
    assert Bounds(np.zeros(3), [1, 1, 1]).to_list() == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]  # type: ignore[arg-type]


def test_bad_voxel_and_memory() -> None:
    for bad in (0.0, -0.01, float("nan"), True):
        with pytest.raises(FusionError, match="voxel size"):
            TsdfMap(BOUNDS, bad)
    with pytest.raises(
        FusionError, match=r"would need 33\.53 GiB \(1000×1000×1000 voxels.*limit is 1\.00 GiB"
    ):
        TsdfMap(Bounds((0, 0, 0), (2, 2, 2)), 0.002)


def test_check_map_refuses_what_the_map_refuses_without_allocating(monkeypatch) -> None:
    from occlugrasp_cli.mapping import check_map

    def no_volume(self: TsdfMap) -> None:
        raise AssertionError("check_map allocated a volume")

    monkeypatch.setattr(TsdfMap, "_new_volume", no_volume)
    assert check_map(BOUNDS, 0.02) == pytest.approx(0.08)  # 4 voxels by default
    assert check_map(BOUNDS, 0.02, 0.05) == 0.05
    for args, needle in (
        ((Bounds((0, 0, 0), (2, 2, 2)), 0.002), r"would need 33\.53 GiB"),
        ((BOUNDS, 0.0), "voxel size"),
        ((BOUNDS, 0.02, 0.01), "shorter than a voxel"),
        ((BOUNDS, 0.02, float("inf")), "truncation must be a finite number > 0"),
    ):
        with pytest.raises(FusionError, match=needle):
            check_map(*args)
    with pytest.raises(FusionError, match=r"limit is 0\.00 GiB"):
        check_map(BOUNDS, 0.02, max_bytes=1000)


def test_forget_makes_a_box_unknown_and_leaves_the_rest() -> None:
    m = fused()
    before_w = m.weight.copy()
    lo, hi = np.array([-0.1, -0.1, 0.4]), np.array([0.1, 0.1, 0.8])
    centres = m.index_to_world(np.argwhere(np.ones(m.shape, dtype=bool))).reshape(*m.shape, 3)
    inside = np.all((centres >= lo) & (centres <= hi), axis=-1)
    assert np.count_nonzero(before_w[inside]) > 0  # something observed there to forget
    n = m.forget(lo, hi)
    assert n == np.count_nonzero(before_w[inside])
    assert np.all(m.weight[inside] == 0) and np.all(m.unknown[inside])
    np.testing.assert_array_equal(m.weight[~inside], before_w[~inside])
    assert m.forget(np.full(3, 5.0), np.full(3, 6.0)) == 0  # a box outside the map: nothing


def test_frames_update_every_block_they_see(monkeypatch) -> None:
    # The frustum test picks the blocks a frame may change; fusing into every block must agree.
    m = fused()
    monkeypatch.setattr(TsdfMap, "_in_view", lambda self, *a: np.ones(len(self._keys), dtype=bool))
    every = fused()
    np.testing.assert_array_equal(m.weight, every.weight)
    np.testing.assert_array_equal(m.tsdf, every.tsdf)


def test_forgotten_space_is_fused_anew() -> None:
    m = fused()
    lo, hi = np.array([-0.6, -0.6, 0.0]), np.array([0.6, 0.6, 1.6])
    m.forget(lo, hi)
    T = views()[1]
    m.integrate_depth(box_scene_depth(T), INTR, T)
    fresh = TsdfMap(BOUNDS, 0.02)
    fresh.integrate_depth(box_scene_depth(T), INTR, T)
    np.testing.assert_array_equal(m.weight, fresh.weight)  # nothing of the earlier frames is left
    np.testing.assert_allclose(m.tsdf, fresh.tsdf, atol=1e-6)


def test_surface_normals_face_the_camera() -> None:
    cloud = fused(0.01).surface_cloud()
    pts, normals = np.asarray(cloud.points), np.asarray(cloud.normals)
    front = np.all(np.abs(pts[:, :2]) < 0.08, axis=1) & (np.abs(pts[:, 2] - 0.6) < 0.01)
    assert np.count_nonzero(front) > 50
    assert np.median(normals[front, 2]) < -0.95  # toward the camera at z = 0 (free space)


def test_grids_a_reader_holds_never_change() -> None:
    m = TsdfMap(BOUNDS, 0.02)
    T0, T1, T2 = views()
    m.integrate_depth(box_scene_depth(T0), INTR, T0)
    held, part = m.weight, m.tsdf[2:5]
    w0, t0 = held.copy(), part.copy()
    m.integrate_depth(box_scene_depth(T1), INTR, T1)
    assert not np.array_equal(m.weight, w0)  # the map went on
    np.testing.assert_array_equal(held, w0)
    np.testing.assert_array_equal(part, t0)
    with pytest.raises(ValueError):
        m.weight[0, 0, 0] = 1.0  # read-only: the map's own state
    # Nothing held any more: the next change reuses the memory (no copy of the whole grid per
    # frame), and the result is the same.
    del held, part
    owner = weakref.ref(m.weight.base)  # (a reference would hold it: weak)
    m.integrate_depth(box_scene_depth(T2), INTR, T2)
    np.testing.assert_array_equal(m.weight, fused().weight)
    assert m.weight.base is owner()


def test_codes_follow_the_grids_through_changes(tmp_path) -> None:
    from occlugrasp_cli.mapping.tsdf import CODE_SCALE, CODE_UNSEEN

    def expected(m: TsdfMap) -> np.ndarray:
        return np.where(m.weight > 0, np.rint(m.tsdf * CODE_SCALE), CODE_UNSEEN).astype(np.int8)

    m = TsdfMap(BOUNDS, 0.02)
    T0, T1, _ = views()
    m.integrate_depth(box_scene_depth(T0), INTR, T0)
    first = m.codes()
    np.testing.assert_array_equal(first, expected(m))
    m.integrate_depth(box_scene_depth(T1), INTR, T1)
    np.testing.assert_array_equal(m.codes(), expected(m))
    assert not np.array_equal(first, m.codes())  # a kept copy stays as it was
    m.forget([-0.1, -0.1, 0.4], [0.1, 0.1, 0.8])
    np.testing.assert_array_equal(m.codes(), expected(m))
    m.save(tmp_path / "m.npz")
    np.testing.assert_array_equal(TsdfMap.load(tmp_path / "m.npz").codes(), expected(m))


def test_a_voxel_too_small_to_count_is_a_fusion_error() -> None:
    import pytest

    from occlugrasp_cli.errors import FusionError
    from occlugrasp_cli.mapping import Bounds, TsdfMap

    with pytest.raises(FusionError, match="too small for these bounds"):
        TsdfMap.bytes_needed(Bounds((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), 5e-324)
