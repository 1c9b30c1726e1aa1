"""The fast paths of the map obstacles give what the plain ones give: the views' hidden test,
sparse coarsening and counting, one large octree split in two."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from occlugrasp_cli.grasping import cells, checker
from occlugrasp_cli.grasping.collision import CameraViews, CollisionChecker, box_obstacles, map_obstacles
from occlugrasp_cli.mapping import TsdfMap
from occlugrasp_cli.robot import ArmGeometry, builtin_robot
from occlugrasp_cli.transforms import make_transform

from .test_collision import INTR, wall_and_box_map


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) camera pose at ``eye``, optical axis (+z) toward ``target``, +y roughly down."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def hidden_every_point_every_camera(views: CameraViews, points: np.ndarray, margin: float) -> np.ndarray:
    """The plain test: every point projected into every camera, a ray cast where it is in view."""
    p = np.asarray(points, dtype=np.float32)
    hidden = np.zeros(len(p), dtype=bool)
    intr = views.intrinsics
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(views.surface))
    for T in np.asarray(views.T_world_camera, dtype=np.float32):
        d = p - T[:3, 3]
        c = d[:, :1] * T[0, :3] + d[:, 1:2] * T[1, :3] + d[:, 2:3] * T[2, :3]
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = c[:, 0] / z * intr.fx + intr.cx
            v = c[:, 1] / z * intr.fy + intr.cy
        ok = (z > views.near) & (u >= -0.5) & (u <= intr.width - 0.5) & (v >= -0.5) & (v <= intr.height - 0.5)
        idx = np.flatnonzero(ok)
        if not len(idx):
            continue
        dist = np.linalg.norm(d[idx], axis=1)
        rays = np.hstack([np.broadcast_to(T[:3, 3], (len(idx), 3)), d[idx] / dist[:, None]])
        t_hit = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32)))[
            "t_hit"
        ].numpy()
        hidden[idx[t_hit < dist - margin]] = True
    return hidden


def test_hidden_is_the_plain_test_of_every_point_against_every_camera() -> None:
    rng = np.random.default_rng(3)
    boxes = o3d.geometry.TriangleMesh()
    for x, y in ((-0.15, 0.0), (0.1, 0.12), (0.05, -0.2)):
        b = o3d.geometry.TriangleMesh.create_box(0.1, 0.08, 0.15)
        b.translate([x, y, 0.0])
        boxes += b
    eyes = [(0.6, 0.1, 0.5), (-0.5, 0.4, 0.6), (0.0, -0.7, 0.4), (0.6, 0.1, 0.5)]  # one pose twice
    T = np.stack([look_at(np.array(e), np.zeros(3)) for e in eyes])
    views = CameraViews(T, INTR, boxes)
    # Random points and a grid of cell centres, many near the frustums' sides.
    grid = np.stack(np.meshgrid(*[np.arange(-0.4, 0.4, 0.013)] * 2, np.arange(0.0, 0.3, 0.013)), -1)
    points = np.vstack([rng.uniform([-0.5, -0.5, -0.1], [0.5, 0.5, 0.5], (4000, 3)), grid.reshape(-1, 3)])
    for margin in (0.0, 0.01):
        expected = hidden_every_point_every_camera(views, points, margin)
        assert expected.any() and not expected.all()
        assert np.array_equal(views.hidden(points, margin=margin), expected)
    assert views.hidden(np.zeros((0, 3))).shape == (0,)


@pytest.mark.parametrize("share", [0.01, 0.2, 0.5, 0.8, 0.99])
def test_sparse_and_dense_coarsening_agree(share: float, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(int(share * 100))
    for _ in range(5):
        shape = tuple(int(n) for n in rng.integers(3, 25, 3))
        voxel = float(rng.uniform(0.004, 0.02))
        cell = voxel * float(rng.choice([1.0, 1.6, 2.0, 3.3]))
        origin = rng.uniform(-1, 1, 3)
        fine = rng.random(shape) < share
        grid, k_lo = cells.coarsen(fine, origin, voxel, cell)
        shares = cells._shares(fine, origin, voxel, cell, grid.shape)
        monkeypatch.setattr(cells, "_SPARSE", 0.0)  # the range sums only
        dense, k_dense = cells.coarsen(fine, origin, voxel, cell)
        assert np.array_equal(grid, dense) and np.array_equal(k_lo, k_dense)
        assert np.array_equal(shares, cells._shares(fine, origin, voxel, cell, grid.shape))
        monkeypatch.undo()


@pytest.fixture(scope="module")
def tsdf_map() -> TsdfMap:
    return wall_and_box_map()


def test_a_split_map_is_the_whole_map_and_the_carved_one(tsdf_map: TsdfMap) -> None:
    panda = builtin_robot("panda")
    geometry = ArmGeometry.from_robot(panda)
    views = CameraViews(make_transform([0.0, 0.0, 0.0])[None], INTR, tsdf_map.mesh())
    spheres = [(np.array([0.0, 0.0, 0.62]), 0.06)]
    bare = map_obstacles(tsdf_map, views=views, octree=False)
    assert [p.name for p in bare.parts] == []
    whole, near = bare.split(spheres)
    built = map_obstacles(tsdf_map, views=views)
    assert np.array_equal(whole.grid, built.grid)
    assert np.array_equal(near.grid, built.carved(spheres).grid)
    assert [p.name for p in whole.parts] == ["the map", "the map"]
    # The arm meets the split map where it meets the map built whole.
    split_checker = CollisionChecker(panda, geometry, whole, padding=0.0)
    whole_checker = CollisionChecker(panda, geometry, built, padding=0.0)
    rng = np.random.default_rng(0)
    qs = [panda.limits.sample(rng) for _ in range(200)]
    free = [whole_checker.is_free(q) for q in qs]
    assert any(free) and not all(free)
    assert [split_checker.is_free(q) for q in qs] == free
    boxes = box_obstacles([((0.5, 0.0, 0.3), (0.1, 0.1, 0.1))])
    assert boxes.split(spheres) == (boxes, boxes)  # no map: nothing to split


def test_pairs_left_out_never_change_an_answer() -> None:
    panda = builtin_robot("panda")
    geometry = ArmGeometry.from_robot(panda)
    # A box beside the base (link 1 can't reach it, the hand can) and one far out of reach.
    obstacles = box_obstacles([((0.0, 0.45, 0.2), (0.1, 0.1, 0.4)), ((3.0, 0.0, 0.3), (0.2, 0.2, 0.2))])
    pruned = CollisionChecker(panda, geometry, obstacles, padding=0.01)
    assert pruned.skipped >= len(geometry) + 1  # every shape vs the far box, link 1 vs the near one
    full = CollisionChecker(panda, geometry, obstacles, padding=0.01)
    full._gmodel, full._all_pairs = checker._geometry_model(geometry, obstacles)  # every pair
    full._gdata = full._gmodel.createData()
    for request in full._gdata.collisionRequests:
        request.security_margin = full.padding
        request.num_max_contacts = 1
    full._pairs = list(full._all_pairs)
    rng = np.random.default_rng(7)
    qs = np.array([panda.limits.sample(rng) for _ in range(400)])
    free = [pruned.is_free(q) for q in qs]
    assert 0 < sum(free) < len(qs)  # the near box is hit at some joints
    assert free == [full.is_free(q) for q in qs]
    assert [pruned.first_contact(q) for q in qs[:80]] == [full.first_contact(q) for q in qs[:80]]
    assert [pruned.distance(q) for q in qs[:20]] == [full.distance(q) for q in qs[:20]]


def test_a_configuration_asked_again_is_answered_as_before_without_coal(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    panda = builtin_robot("panda")
    geometry = ArmGeometry.from_robot(panda)
    obstacles = box_obstacles([((0.5, 0.0, 0.3), (0.2, 0.2, 0.6))])
    rng = np.random.default_rng(11)
    qs = np.array([panda.limits.sample(rng) for _ in range(200)])
    fresh = CollisionChecker(panda, geometry, obstacles, padding=0.01)
    expected = [fresh.is_free(q) for q in qs]
    contacts = [fresh.first_contact(q) for q in qs]
    assert 0 < sum(expected) < len(qs)
    reused = CollisionChecker(panda, geometry, obstacles, padding=0.01)
    assert [reused.is_free(q) for q in qs] == expected
    calls = []
    real = checker.pin.computeCollisions
    monkeypatch.setattr(checker.pin, "computeCollisions", lambda *a: calls.append(1) or real(*a))
    assert [reused.is_free(q.copy()) for q in qs] == expected  # equal angles, other arrays
    assert not calls
    assert [reused.first_contact(q) for q in qs] == contacts
    assert len(calls) == len(qs) - sum(expected)  # only the colliding ones are asked what they hit
    assert reused.checks == 3 * len(qs)  # every call counts, remembered or not
