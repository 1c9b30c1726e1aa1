"""Obstacles from the map, boxes and meshes; the collision checker against direct coal queries."""

from __future__ import annotations

import itertools

import coal
import numpy as np
import open3d as o3d
import pytest

from occlugrasp_cli.frontiers.geometry import Plane
from occlugrasp_cli.grasping.collision import (
    CameraViews,
    CollisionChecker,
    Obstacles,
    box_obstacles,
    map_obstacles,
    mesh_obstacles,
    trajectory_contacts,
)
from occlugrasp_cli.grasping.poses import GraspError
from occlugrasp_cli.mapping import Bounds, TsdfMap
from occlugrasp_cli.robot import ArmGeometry, RobotModel, builtin_robot
from occlugrasp_cli.session import Intrinsics
from occlugrasp_cli.transforms import make_transform

READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])  # hand ≈ (0.48, 0, 0.41), pointing down
BOX = ((0.55, 0.0, 0.25), (0.2, 0.2, 0.5))  # centre, size [m]: in the way of the hand swinging about joint 1


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return builtin_robot("panda")


@pytest.fixture(scope="module")
def geometry(panda: RobotModel) -> ArmGeometry:
    return ArmGeometry.from_robot(panda)


def coal_hits(
    geometry: ArmGeometry, q: np.ndarray, obstacle: coal.CollisionGeometry, T: np.ndarray, margin: float
) -> bool:
    """Direct coal: any arm shape (placed by numpy FK) within ``margin`` of the obstacle."""
    request = coal.CollisionRequest()
    request.security_margin = margin
    T_ob = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
    for shape, P in zip(geometry.geometries, geometry.placements(q), strict=True):
        result = coal.CollisionResult()
        if coal.collide(
            shape, coal.Transform3s(P[:3, :3].copy(), P[:3, 3].copy()), obstacle, T_ob, request, result
        ):
            return True
    return False


def coal_distance(
    geometry: ArmGeometry, q: np.ndarray, obstacle: coal.CollisionGeometry, T: np.ndarray
) -> float:
    T_ob = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
    best = np.inf
    for shape, P in zip(geometry.geometries, geometry.placements(q), strict=True):
        result = coal.DistanceResult()
        d = coal.distance(
            shape,
            coal.Transform3s(P[:3, :3].copy(), P[:3, 3].copy()),
            obstacle,
            T_ob,
            coal.DistanceRequest(),
            result,
        )
        best = min(best, d)
    return best


def hand_made_poses() -> list[np.ndarray]:
    """Swings of joint 1 (hand sweeping through the box), elbow and wrist variations: 30 poses."""
    poses = []
    for j1, j4 in itertools.product(np.linspace(-1.2, 1.2, 10), (-2.2, -1.6, -2.6)):
        q = READY.copy()
        q[0], q[3] = j1, j4
        poses.append(q)
    return poses


@pytest.mark.parametrize("padding", [0.0, 0.01, 0.05])
def test_checker_agrees_with_coal(panda: RobotModel, geometry: ArmGeometry, padding: float) -> None:
    obstacles = box_obstacles([BOX])
    box = coal.Box(*BOX[1])
    T = make_transform(BOX[0])
    checker = CollisionChecker(panda, geometry, obstacles, padding=padding)
    outcomes = []
    for q in hand_made_poses():
        expected = coal_hits(geometry, q, box, T, padding)
        assert checker.is_free(q) == (not expected), q
        contact = checker.first_contact(q)
        assert (contact is None) == (not expected)
        if contact is not None:
            assert "hits box 0 at (" in contact and contact.split()[0] in geometry.link_names
        outcomes.append(expected)
    assert 5 <= sum(outcomes) <= len(outcomes) - 5  # both touching and clear poses
    assert checker.checks == 2 * len(outcomes)


def test_padding_and_distance(panda: RobotModel, geometry: ArmGeometry) -> None:
    box = coal.Box(*BOX[1])
    T = make_transform(BOX[0])
    tight = CollisionChecker(panda, geometry, box_obstacles([BOX]), padding=0.0)
    padded = CollisionChecker(panda, geometry, box_obstacles([BOX]), padding=0.03)
    # Find poses between 0 and 3 cm from the box: free without padding, touching with it.
    near = 0
    for j1 in np.linspace(0.3, 1.2, 60):
        q = READY.copy()
        q[0] = j1
        d = coal_distance(geometry, q, box, T)
        assert tight.distance(q) == pytest.approx(d, abs=1e-6)
        if 0.002 < d < 0.028:
            near += 1
            assert tight.is_free(q) and not padded.is_free(q)
    assert near >= 2


def test_segment_and_trajectory_contacts(panda: RobotModel, geometry: ArmGeometry) -> None:
    checker = CollisionChecker(panda, geometry, box_obstacles([BOX]))
    left, right = READY.copy(), READY.copy()
    left[0], right[0] = -0.8, 0.8
    assert checker.is_free(left) and checker.is_free(right)
    assert not checker.segment_is_free(left, right, 0.02)  # swings through the box
    far = left.copy()
    far[0] = -1.2
    assert checker.segment_is_free(left, far, 0.02)
    contacts = trajectory_contacts(checker, np.vstack([far, left, right]), 0.02)
    assert contacts and all(c.segment == 1 for c in contacts)
    assert all(abs(c.q[0]) < 0.8 for c in contacts) and "box 0" in contacts[0].what
    assert trajectory_contacts(checker, np.vstack([far, left]), 0.02) == []


def box_mesh(
    centre: tuple[float, float, float], size: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    c, h = np.asarray(centre), 0.5 * np.asarray(size)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * h + c
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, cc, d in quads for t in ((a, b, cc), (a, cc, d))]
    return v, np.array(tris)


def test_mesh_obstacles_match_the_box(panda: RobotModel, geometry: ArmGeometry, tmp_path) -> None:
    import open3d as o3d

    v, f = box_mesh(*BOX)
    as_box = CollisionChecker(panda, geometry, box_obstacles([BOX]))
    as_mesh = CollisionChecker(panda, geometry, mesh_obstacles((v, f)))
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    path = tmp_path / "box.ply"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    from_file = CollisionChecker(panda, geometry, mesh_obstacles(path))
    # Poses that cross the box surface (none lies wholly inside it).
    for q in hand_made_poses():
        assert as_box.is_free(q) == as_mesh.is_free(q) == from_file.is_free(q), q
    assert "the mesh" in str(as_mesh.first_contact(np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])))
    with pytest.raises(GraspError, match="does not exist"):
        mesh_obstacles(tmp_path / "nothing.ply")


# ------------------------------------------------------------------------------ the map

INTR = Intrinsics(48, 36, 40.0, 40.0, 23.5, 17.5)
BOUNDS = Bounds((-0.3, -0.3, 0.0), (0.3, 0.3, 1.4))


def scene_depth(T_world_camera: np.ndarray) -> np.ndarray:
    """Depth of a wall at z = 1.2 and a box face z = 0.6 over [-0.1, 0.1]², camera looking along +z."""
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    d = (
        np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], -1)
        @ T_world_camera[:3, :3].T
    )
    p = T_world_camera[:3, 3]
    t_wall = (1.2 - p[2]) / d[..., 2]
    t_box = (0.6 - p[2]) / d[..., 2]
    on_box = np.all(np.abs(p[:2] + t_box[..., None] * d[..., :2]) <= 0.1, axis=-1)
    return np.where(on_box, t_box, t_wall).astype(np.float32)


def wall_and_box_map() -> TsdfMap:
    """The wall and the box seen from three cameras 2 cm apart."""
    m = TsdfMap(BOUNDS, 0.02)
    for x in (-0.02, 0.0, 0.02):
        T = make_transform([x, 0.0, 0.0])
        m.integrate_depth(scene_depth(T), INTR, T)
    return m


@pytest.fixture(scope="module")
def tsdf_map() -> TsdfMap:
    return wall_and_box_map()


def test_map_classes_become_cells(tsdf_map: TsdfMap) -> None:
    obstacles = map_obstacles(tsdf_map, cell=0.02)
    points = {
        "free, camera to box": ((0.0, 0.0, 0.3), False),
        "box face (surface)": ((0.0, 0.0, 0.6), True),
        "inside the box (unknown)": ((0.0, 0.0, 0.7), True),
        "in the box's shadow (unknown)": ((0.0, 0.0, 1.0), True),
        "beside the box (free)": ((0.2, 0.0, 1.0), False),
        "the wall (surface)": ((0.2, 0.0, 1.2), True),
        "outside the map": ((2.0, 0.0, 0.3), False),
    }
    got = obstacles.occupied([p for p, _ in points.values()])
    assert dict(zip(points, got.tolist(), strict=True)) == {k: v for k, (_, v) in points.items()}
    assert [p.name for p in obstacles.parts] == ["the map"]
    assert obstacles.counts["occupied"] == len(obstacles.cell_centres())


@pytest.mark.parametrize("cell", [0.02, 0.03, 0.05])
def test_coarsening_is_conservative_and_no_more(tsdf_map: TsdfMap, cell: float) -> None:
    obstacles = map_obstacles(tsdf_map, cell=cell)
    fine = tsdf_map.solid | tsdf_map.unknown
    centres = tsdf_map.index_to_world(np.argwhere(fine))
    assert np.all(obstacles.occupied(centres))  # every occupied voxel lies in an occupied cell
    # An occupied cell overlaps an occupied voxel: test its centre's neighbourhood by brute force.
    occupied = obstacles.cell_centres()
    lo_voxel = tsdf_map.index_to_world(np.argwhere(fine)) - 0.5 * tsdf_map.voxel_size
    sample = occupied[:: max(1, len(occupied) // 300)]
    for c in sample:
        overlap = np.all(
            (lo_voxel < c + 0.5 * cell - 1e-9) & (lo_voxel + tsdf_map.voxel_size > c - 0.5 * cell + 1e-9),
            axis=1,
        )
        assert overlap.any(), c
    # The octree's leaves are the cells.
    boxes = np.asarray(obstacles.parts[0].geometry.toBoxes())
    assert len(boxes) == len(occupied)
    np.testing.assert_allclose(np.sort(boxes[:, :3], axis=0), np.sort(occupied, axis=0), atol=1e-9)


def test_unknown_space_counts_only_where_hidden_behind_a_seen_surface(tsdf_map: TsdfMap) -> None:
    views = CameraViews(make_transform([0.0, 0.0, 0.0])[None], INTR, tsdf_map.mesh())
    obstacles = map_obstacles(tsdf_map, views=views)
    everything = map_obstacles(tsdf_map)
    probes = [(0.0, 0.0, 0.7), (0.0, 0.0, 1.0), (0.2, 0.0, 1.2), (0.25, 0.25, 0.1), (0.0, 0.0, 0.05)]
    # Inside the box and in its shadow (hidden), the wall (surface), out of view, too near.
    assert obstacles.occupied(probes).tolist() == [True, True, True, False, False]
    assert everything.occupied(probes).tolist() == [True, True, True, True, everything.occupied(probes)[4]]
    assert everything.counts["occupied"] > obstacles.counts["occupied"]


def test_hidden_means_behind_a_surface_some_camera_saw() -> None:
    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.2, 0.1)
    box.translate([-0.1, -0.1, 0.5])  # faces z = 0.5 … 0.6 in front of a camera looking along +z
    views = CameraViews(make_transform([0.0, 0.0, 0.0])[None], INTR, box)
    points = [(0.0, 0.0, 0.8), (0.0, 0.0, 0.3), (0.3, 0.0, 0.8), (0.0, 0.0, -0.5), (0.05, 0.0, 0.55)]
    # Behind the box; in front of it; beside it (its ray meets nothing: no return); behind the
    # camera; inside the box.
    assert views.hidden(points).tolist() == [True, False, False, False, True]
    assert not views.hidden([(0.0, 0.0, 0.52)], margin=0.05)[0]  # just behind the face, within the margin


def test_free_spheres_are_carved(tsdf_map: TsdfMap) -> None:
    centre, radius = np.array([0.0, 0.0, 0.62]), 0.05
    obstacles = map_obstacles(tsdf_map, free_spheres=[(centre, radius)])
    assert obstacles.counts["carved_spheres"] > 0
    assert not obstacles.occupied([centre, centre + np.array([0.0, 0.03, 0.02])]).any()
    assert obstacles.occupied([centre + np.array([0.0, 0.0, 0.12])]).all()  # further inside the box: kept
    assert np.all(np.linalg.norm(obstacles.cell_centres() - centre, axis=1) > radius)


def test_recorded_configurations_are_carved(panda: RobotModel, geometry: ArmGeometry) -> None:
    # Nothing observed: the whole box around the arm is unknown, so occupied.
    blind = TsdfMap(Bounds((-0.3, -0.5, 0.0), (0.8, 0.5, 0.9)), 0.02)
    recorded = np.array([READY, READY + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])])
    plain = CollisionChecker(panda, geometry, map_obstacles(blind))
    carved_obstacles = map_obstacles(blind, free_configurations=recorded, robot=geometry, clearance=0.015)
    carved = CollisionChecker(panda, geometry, carved_obstacles, padding=0.01)
    assert not plain.is_free(READY)
    assert "hits the map at (" in str(plain.first_contact(READY))
    assert carved.is_free(READY) and carved.is_free(recorded[1])
    assert carved_obstacles.counts["carved_robot"] > 0
    elsewhere = READY.copy()
    elsewhere[0] = 1.0
    assert not carved.is_free(elsewhere)  # only where the arm was


def test_table_slab(panda: RobotModel, geometry: ArmGeometry, tsdf_map: TsdfMap) -> None:
    plane = Plane(np.array([0.0, 0.0, 1.0]), -0.45, 0)  # z = 0.45
    obstacles = map_obstacles(tsdf_map, table=plane, table_thickness=0.05)
    table = next(p for p in obstacles.parts if p.name == "the table")
    T, half = table.T_world_obstacle, np.asarray(table.geometry.halfSide)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    assert T[2, 3] + half[2] == pytest.approx(0.45) and 2 * half[2] == pytest.approx(0.05)
    assert 2 * half[0] >= np.linalg.norm(BOUNDS.extent)  # covers the map's footprint
    only_table = Obstacles((table,))
    checker = CollisionChecker(panda, geometry, only_table)
    assert checker.first_contact(READY) is not None and "the table" in str(checker.first_contact(READY))
    lower_table = map_obstacles(tsdf_map, table=Plane(np.array([0.0, 0.0, 1.0]), -0.1, 0)).parts[-1]
    assert CollisionChecker(panda, geometry, Obstacles((lower_table,))).is_free(READY)


@pytest.mark.parametrize("height", [0.45, 0.6])
def test_the_table_slab_stops_short_of_where_the_arm_was(
    panda: RobotModel, geometry: ArmGeometry, tsdf_map: TsdfMap, height: float
) -> None:
    # A robot beside its table (a PR2's shoulder hangs below the top's height behind the edge):
    # the slab under the whole footprint would hold the arm where it really was.
    plane = Plane(np.array([0.0, 0.0, 1.0]), -height, 0)
    full = map_obstacles(tsdf_map, table=plane).parts[-1]
    assert not CollisionChecker(panda, geometry, Obstacles((full,))).is_free(READY)
    cut = map_obstacles(tsdf_map, table=plane, free_configurations=READY[None], robot=panda)
    slabs = [p for p in cut.parts if p.name == "the table"]
    assert CollisionChecker(panda, geometry, Obstacles(tuple(slabs))).is_free(READY)
    if slabs:  # only under the table's seen top: the box face at z = 0.6 over [-0.1, 0.1]²
        half = np.asarray(slabs[0].geometry.halfSide)
        assert height == 0.6 and np.all(2 * half[:2] <= 0.2 + 0.1 + 0.02)
    # A slab the arm was never in stays as it was.
    low = Plane(np.array([0.0, 0.0, 1.0]), 0.1, 0)  # z = -0.1
    kept = map_obstacles(tsdf_map, table=low, free_configurations=READY[None], robot=panda).parts[-1]
    np.testing.assert_allclose(
        np.asarray(kept.geometry.halfSide),
        np.asarray(map_obstacles(tsdf_map, table=low).parts[-1].geometry.halfSide),
    )


def test_bad_input(panda: RobotModel, tsdf_map: TsdfMap) -> None:
    with pytest.raises(GraspError, match="padding"):
        CollisionChecker(panda, None, box_obstacles([BOX]), padding=-0.1)
    with pytest.raises(GraspError, match="at least the map's voxel size"):
        map_obstacles(tsdf_map, cell=0.01)
    with pytest.raises(GraspError, match="need the robot"):
        map_obstacles(tsdf_map, free_configurations=np.zeros((1, 7)))
    with pytest.raises(GraspError, match=r"shape \(K, 7\)"):
        map_obstacles(tsdf_map, free_configurations=np.zeros((1, 6)), robot=panda)
    with pytest.raises(GraspError, match="size must be 3 positive"):
        box_obstacles([((0, 0, 0), (0.1, 0.0, 0.1))])
    with pytest.raises(GraspError, match=r"shape \(7,\)"):
        CollisionChecker(panda, None, box_obstacles([BOX])).is_free(np.zeros(6))


@pytest.mark.parametrize("with_views", [False, True])
def test_a_region_keeps_the_cells_inside_it_and_nothing_else(tsdf_map: TsdfMap, with_views: bool) -> None:
    views = CameraViews(make_transform([0.0, 0.0, 0.0])[None], INTR, tsdf_map.mesh()) if with_views else None
    whole = map_obstacles(tsdf_map, cell=0.02, views=views)
    lo, hi = np.array([-0.1, -0.1, 0.5]), np.array([0.1, 0.1, 0.9])  # the box, its face and inside
    part = map_obstacles(tsdf_map, cell=0.02, views=views, region=(lo, hi))
    every = whole.cell_centres()
    inside = np.all((every >= lo + 0.01) & (every <= hi - 0.01), axis=1)
    assert inside.any() and (~inside).any()  # the case tells something
    np.testing.assert_array_equal(part.occupied(every[inside]), True)
    centres = part.cell_centres()
    assert np.all((centres >= lo - 0.02) & (centres <= hi + 0.02))
    outside = map_obstacles(tsdf_map, cell=0.02, region=(np.full(3, 5.0), np.full(3, 6.0)))
    assert outside.grid is None and not outside.parts


def test_the_tables_own_voxels_are_the_slabs_and_leave_the_space_above_it_free() -> None:
    # A table top at z = 0.5 mm with a 6 cm box on it, seen from 40 cm above. Coarsened to 1 cm cells,
    # the table's top voxels (centres just under the plane, across a cell's bottom) made the cell occupied:
    # a wrist passing 1 cm over the table met "the map". With the slab, only the box stands above.
    intr = Intrinsics(40, 40, 60.0, 60.0, 19.5, 19.5)
    m = TsdfMap(Bounds((-0.1, -0.1, -0.0785), (0.1, 0.1, 0.1215)), 0.005)
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    for x in (-0.01, 0.0, 0.01):
        T = make_transform([x, 0.0, 0.4], np.diag([1.0, -1.0, -1.0]))  # looking down
        rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1)
        hit = T[:3, 3] + (0.4 - 0.06) * rays @ T[:3, :3].T
        on_box = np.all(np.abs(hit[..., :2]) <= 0.03, axis=-1)
        m.integrate_depth(np.where(on_box, 0.4 - 0.06, 0.4 - 0.0005).astype(np.float32), intr, T)
    plane = Plane(np.array([0.0, 0.0, 1.0]), -0.0005, 0)

    def cells(table: Plane | None) -> tuple[np.ndarray, np.ndarray]:
        ob = map_obstacles(m, cell=0.01, table=table, table_thickness=0.05)
        assert ob.grid is not None
        c = (np.argwhere(ob.grid) + ob.grid_origin + 0.5) * ob.cell
        on_box = np.all(np.abs(c[:, :2]) <= 0.035, axis=1)
        return c[~on_box, 2] + 0.5 * ob.cell, c[on_box, 2] + 0.5 * ob.cell  # the cells' tops [m]

    def near_top(tops: np.ndarray) -> np.ndarray:
        return tops[np.abs(tops - 0.0005) < 0.03]  # (the map's unseen top and bottom stay occupied)

    beside, _ = cells(None)
    assert near_top(beside).max() > 0.0005 + 0.005  # the table's voxels, coarsened, reached above it
    beside, box = cells(plane)
    assert not len(near_top(beside))  # nothing from just under the slab's top to 3 cm above it
    assert box.max() >= 0.06 - 0.01 and np.any((box > 0.01) & (box < 0.06))  # the box still stands
