"""Alg. 1 on synthetic maps (a table, a box, unknown space behind it) and on a simulated session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.frontiers import FrontierError, FrontierOptions, extract_regions, fit_box, fit_plane
from occlugrasp_cli.mapping import Bounds, FuseOptions, TsdfMap, fuse_session
from occlugrasp_cli.robot import look_at
from occlugrasp_cli.session import Intrinsics, open_session
from occlugrasp_cli.sim import load_scene, record_session
from occlugrasp_cli.sim.render import DepthRenderer, NoiseModel

from ..sim.test_scene import SMALL_SCENE, write_scene

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)


def box_mesh(size, centre) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(centre) - 0.5 * np.asarray(size))
    return m


def synthetic_map(cameras: list[np.ndarray], with_box: bool = True, with_table: bool = True) -> TsdfMap:
    meshes = []
    if with_table:
        meshes.append(box_mesh([1.2, 1.2, 0.04], [0.6, 0.0, -0.02]))
    if with_box:
        meshes.append(box_mesh([0.1, 0.3, 0.25], [0.6, 0.0, 0.125]))
    if not meshes:
        meshes.append(box_mesh([0.02, 1.0, 1.0], [1.0, 0.0, 0.3]))  # a wall only
    renderer = DepthRenderer(meshes, INTR, NoiseModel(kind="none", min_range=0.1, max_range=2.0))
    m = TsdfMap(Bounds((0.0, -0.6, -0.1), (1.2, 0.6, 0.7)), 0.01)
    for T in cameras:
        m.integrate_depth(renderer.render(T), INTR, T)
    return m


def camera_at(x: float, y: float, z: float, target=(0.7, 0.0, 0.1)) -> np.ndarray:
    return look_at(np.array([x, y, z]), np.array(target))


def test_one_region_behind_the_box_with_the_face_toward_the_camera() -> None:
    cams = [camera_at(0.1, dy, 0.45) for dy in (-0.02, 0.0, 0.02)]
    fs = extract_regions(synthetic_map(cams), cams[-1][:3, 3])
    assert fs.table is not None and fs.table.normal[2] > 0.99 and abs(fs.table.d) < 0.01
    assert len(fs.regions) == 1 and len(fs.frontiers) == 1, fs.dropped
    (r,) = fs.regions
    assert r.mean[0] > 0.65  # behind the box's back face (x = 0.65), away from the camera
    assert abs(r.mean[1]) < 0.05
    assert 0 < r.mean[2] < 0.25
    assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
    # The frontier faces the camera: its normal points from the box toward the camera.
    f = fs.frontiers[0]
    assert f.normal @ (cams[-1][:3, 3] - f.centre) > 0
    # The box was fitted upright on the table: its footprint is the true 0.1 × 0.3 m within a voxel or two.
    box = fs.boxes[0]
    assert sorted(box.extent[:2].round(2).tolist()) == pytest.approx([0.1, 0.3], abs=0.025)
    assert box.extent[2] == pytest.approx(0.25, abs=0.02)


def test_moving_the_camera_moves_the_shadow() -> None:
    front = camera_at(0.1, 0.0, 0.45)
    side = camera_at(0.15, 0.25, 0.45, target=(0.6, 0.0, 0.1))
    a = extract_regions(synthetic_map([front]), front[:3, 3])
    b = extract_regions(synthetic_map([side]), side[:3, 3])
    assert a.regions and b.regions
    # Seen from +y, the shadow falls toward -y; seen from straight ahead it is centred.
    assert abs(a.regions[0].mean[1]) < 0.03
    assert b.regions[0].mean[1] < a.regions[0].mean[1] - 0.05


def test_empty_results_say_why() -> None:
    cams = [camera_at(0.1, 0.0, 0.45)]
    only_table = extract_regions(synthetic_map(cams, with_box=False), cams[0][:3, 3])
    assert only_table.empty and "no clusters" in only_table.reason
    wall = extract_regions(synthetic_map(cams, with_box=False, with_table=False), cams[0][:3, 3])
    assert wall.empty and "no table" in wall.reason
    blank = TsdfMap(Bounds((0, 0, 0), (1, 1, 1)), 0.05)
    assert "no surface" in extract_regions(blank, np.array([0.5, 0.5, 0.5])).reason


def test_bad_camera_positions() -> None:
    cams = [camera_at(0.1, 0.0, 0.45)]
    m = synthetic_map(cams)
    with pytest.raises(FrontierError, match="outside the map"):
        extract_regions(m, np.array([3.0, 0.0, 0.5]))
    with pytest.raises(FrontierError, match="inside an object"):
        extract_regions(m, np.array([0.57, 0.0, 0.1]))  # just behind the box's front face
    with pytest.raises(FrontierError, match="regions"):
        FrontierOptions(regions=0)


def test_plane_and_box_fits() -> None:
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(0, 1, 800), rng.uniform(-0.5, 0.5, 800), rng.normal(0.3, 0.002, 800)]
    wall = np.c_[np.full(1200, 1.0), rng.uniform(-0.5, 0.5, 1200), rng.uniform(0, 1, 1200)]
    plane = fit_plane(np.vstack([table, wall]), 0.01, rng, up=np.array([0, 0, 1.0]))
    assert plane is not None and plane.normal[2] > 0.999 and plane.d == pytest.approx(-0.3, abs=0.002)
    # A partial view of a box standing on that table: only its front face (x = 0.5) and top (z = 0.5).
    front = np.c_[np.full(300, 0.5), rng.uniform(-0.1, 0.1, 300), rng.uniform(0.3, 0.5, 300)]
    top = np.c_[rng.uniform(0.5, 0.6, 200), rng.uniform(-0.1, 0.1, 200), np.full(200, 0.5)]
    box = fit_box(np.vstack([front, top]), "upright", plane)
    assert box is not None
    np.testing.assert_allclose(sorted(box.extent.tolist()), [0.1, 0.2, 0.2], atol=0.01)
    assert box.centre[2] == pytest.approx(0.4, abs=0.01)


def test_hidden_handle_lies_in_a_region_of_a_simulated_session(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, SMALL_SCENE))
    rec = record_session(scene, tmp_path / "s", seed=1)
    result = fuse_session(open_session(rec.path), FuseOptions(voxel_size=0.01))
    fs = extract_regions(result.map, result.T_world_camera[-1, :3, 3])
    truth = json.loads((rec.path / "truth.json").read_text())
    (handle,) = truth["handles"]
    assert min(r.mahalanobis(np.array(handle["centre"])) for r in fs.regions) <= 3.0
    # Every frontier face lies on a real occluder: its centre within 2 cm of the true surface.
    mesh = o3d.io.read_triangle_mesh(str(rec.path / "truth_mesh.ply"))
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    centres = np.array([f.centre for f in fs.frontiers], dtype=np.float32)
    assert np.all(rs.compute_distance(o3d.core.Tensor(centres)).numpy() <= 0.02)


def test_cli_frontiers_runs_fuse_and_caches(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, SMALL_SCENE))
    rec = record_session(scene, tmp_path / "s", seed=0)
    work = tmp_path / "w"
    args = ["frontiers", str(rec.path), "--workdir", str(work), "--voxel-size", "0.01", "--json"]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.stderr
    doc = json.loads(first.output)
    assert doc["schema"] == "occlugrasp/frontiers/1" and not doc["cached"]
    assert len(doc["regions"]) == 1 and doc["regions"][0]["frontier"]["corners"]
    assert (work / "frontiers" / "frontiers.png").stat().st_size > 0
    assert json.loads(CliRunner().invoke(cli, args).output)["cached"]
    bad = CliRunner().invoke(cli, [*args[:-1], "--camera-from", "99"])
    assert bad.exit_code == 2 and "fused frame index 0.." in bad.stderr


def shelf_map(cameras: list[np.ndarray]) -> TsdfMap:
    """A table, a shelf of thin boards open toward -x (two sides, a back, a board at 0.15 m) and a
    box standing on the board, set back from the shelf's open front."""
    meshes = [
        box_mesh([1.2, 1.2, 0.04], [0.6, 0.0, -0.02]),
        box_mesh([0.3, 0.02, 0.45], [0.8, -0.26, 0.225]),  # sides
        box_mesh([0.3, 0.02, 0.45], [0.8, 0.26, 0.225]),
        box_mesh([0.02, 0.54, 0.45], [0.96, 0.0, 0.225]),  # back
        box_mesh([0.3, 0.5, 0.02], [0.8, 0.0, 0.15]),  # board
        box_mesh([0.12, 0.2, 0.12], [0.78, -0.08, 0.22]),  # the box on the board
    ]
    renderer = DepthRenderer(meshes, INTR, NoiseModel(kind="none", min_range=0.1, max_range=2.0))
    m = TsdfMap(Bounds((0.2, -0.5, -0.05), (1.1, 0.5, 0.6)), 0.008)
    for T in cameras:
        m.integrate_depth(renderer.render(T), INTR, T)
    return m


def test_a_shelf_is_split_and_every_frontier_lies_on_a_board_or_the_box() -> None:
    cams = [camera_at(0.3, dy, 0.55, target=(0.8, 0.0, 0.2)) for dy in (-0.03, 0.0, 0.03)]
    m = shelf_map(cams)
    camera = cams[-1][:3, 3]
    whole = extract_regions(m, camera, FrontierOptions(split_clusters=False))
    fs = extract_regions(m, camera)
    # Kept whole, the shelf is one box whose front face lies in the open front, in mid-air (x = 0.65,
    # centred between the boards); split, it is its boards and the box, each with its own face.
    assert len(whole.frontiers) == 1
    assert len(fs.frontiers) >= 3 and len(fs.boxes) == len(fs.frontiers)
    surfaces = [
        ([0.3, 0.02, 0.45], [0.8, -0.26, 0.225]),
        ([0.3, 0.02, 0.45], [0.8, 0.26, 0.225]),
        ([0.02, 0.54, 0.45], [0.96, 0.0, 0.225]),
        ([0.3, 0.5, 0.02], [0.8, 0.0, 0.15]),
        ([0.12, 0.2, 0.12], [0.78, -0.08, 0.22]),
    ]
    rs = o3d.t.geometry.RaycastingScene()
    for size, centre in surfaces:
        rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box_mesh(size, centre)))

    def distance(points: np.ndarray) -> np.ndarray:
        return rs.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()

    assert distance([whole.frontiers[0].centre])[0] > 0.05
    assert np.all(distance([f.centre for f in fs.frontiers]) <= 0.02)
    # The box on the board is an occluder of its own: a frontier on its front face (x = 0.72).
    on_box = [f for f in fs.frontiers if abs(f.centre[0] - 0.72) < 0.015 and -0.18 < f.centre[1] < 0.02]
    assert on_box and on_box[0].normal[0] < -0.9
    # One region for the shelf (the union of its parts' shadows), behind the boards, not inside the box.
    assert len(fs.regions) == 1, fs.dropped
    assert fs.regions[0].mean[0] > 0.72


def test_a_solid_box_is_not_split() -> None:
    cams = [camera_at(0.1, dy, 0.45) for dy in (-0.02, 0.0, 0.02)]
    m = synthetic_map(cams)
    a = extract_regions(m, cams[-1][:3, 3])
    b = extract_regions(m, cams[-1][:3, 3], FrontierOptions(split_clusters=False))
    assert len(a.boxes) == len(b.boxes) == 1
    np.testing.assert_allclose(a.boxes[0].centre, b.boxes[0].centre, atol=1e-9)
    np.testing.assert_allclose(a.regions[0].mean, b.regions[0].mean, atol=1e-9)
    with pytest.raises(FrontierError, match="max_free_fraction"):
        FrontierOptions(max_free_fraction=1.5)
