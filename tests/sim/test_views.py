"""Views that see the handles, and the ``reveal`` motion that visits them."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.errors import SimError
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import (
    Clearance,
    HandleView,
    SimWorld,
    ViewOptions,
    handle_views,
    load_motion,
    load_scene,
    plan_reveal,
    record_session,
    write_motion_file,
)
from occlugrasp_cli.sim.geometry import truth_mesh

from .test_scene import SMALL_SCENE, write_scene

# A table, a wall in front of a can: from the start pose the can is hidden. 320×240 so that the
# default pixel threshold (400) means the same as on a 640×480 camera at a quarter of the area.
SCENE = copy.deepcopy(SMALL_SCENE)
SCENE["camera"].update({"width": 320, "height": 240, "fx": 262.5, "fy": 262.5, "cx": 159.5, "cy": 119.5})
OPTIONS = ViewOptions(min_pixels=150)


def _world(tmp_path: Path, doc: dict = SCENE, seed: int = 0) -> SimWorld:
    scene = load_scene(write_scene(tmp_path, doc))
    return SimWorld(scene.perturbed(np.random.default_rng(seed)))


def _camera_distances(world: SimWorld, q: np.ndarray) -> np.ndarray:
    """Distances [m] of the camera at joints q (K, n) to the scene's truth mesh (independent of Clearance)."""
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth_mesh(world.scene)))
    p = world.robot.T_world_camera(q)[:, :3, 3].astype(np.float32)
    return rs.compute_distance(o3d.core.Tensor(p)).numpy()


def test_view_sees_the_hidden_handle(tmp_path: Path) -> None:
    world = _world(tmp_path)
    q0 = world.scene.start_joints
    assert world.visible_handle_pixels(q0) == {"can": 0}
    (view,) = handle_views(world, world.robot, q0, np.random.default_rng(1), OPTIONS)
    assert isinstance(view, HandleView) and view.handle == "can"
    assert world.robot.limits.contains(view.q)
    np.testing.assert_allclose(view.T_world_camera, world.T_world_camera(view.q), atol=1e-12)
    # The recorded count is what the world's renderer sees there, and it is most of the can's front.
    assert view.pixels == world.visible_handle_pixels(view.q)["can"] >= OPTIONS.min_pixels
    assert 0.25 <= view.fraction <= 1.0
    # The camera looks at the can: its centre is near the optical axis.
    c = world.scene.handles()[0].centre
    T = view.T_world_camera
    along = (c - T[:3, 3]) @ T[:3, 2]
    off_axis = np.linalg.norm((c - T[:3, 3]) - along * T[:3, 2])
    assert 0.3 < along < 0.75 and off_axis < 0.01
    assert _camera_distances(world, view.q[None])[0] >= OPTIONS.clearance
    assert Clearance(world.scene, world.robot).distance(view.q[None])[0] >= OPTIONS.clearance
    # Same inputs, same view.
    (again,) = handle_views(world, world.robot, q0, np.random.default_rng(1), OPTIONS)
    np.testing.assert_array_equal(again.q, view.q)


def test_reveal_session_ends_on_the_handle_and_keeps_clear(tmp_path: Path) -> None:
    path = write_scene(tmp_path, SCENE)
    rec = record_session(load_scene(path), tmp_path / "s", seed=2, motion="reveal")
    world = SimWorld(rec.scene)
    frames = list(open_session(rec.path).frames())
    assert len(frames) == rec.frames
    assert world.visible_handle_pixels(frames[0].joints)["can"] == 0
    last = world.visible_handle_pixels(frames[-1].joints)["can"]
    assert last >= 150
    # The last frames hold still at the view (≥ 0.3 s at 10 Hz: 3 frames at the same pose).
    np.testing.assert_allclose(frames[-1].joints, frames[-3].joints, atol=1e-9)
    # The whole 100 Hz joint trajectory keeps the camera 5 cm from every mesh.
    traj = load_motion("reveal", world.robot, rec.scene.start_joints, world=world, rng=_rng_after(path, 2))
    assert _camera_distances(world, traj.q).min() >= 0.05
    assert Clearance(world.scene, world.robot).distance(traj.q).min() >= 0.05
    np.testing.assert_allclose(traj.q[-1], frames[-1].joints, atol=1e-9)
    truth = json.loads((rec.path / "truth.json").read_text())
    assert truth["motion"] == "reveal"


def _rng_after(path: Path, seed: int) -> np.random.Generator:
    """The recorder's generator after it drew the trial (the reveal motion draws next)."""
    rng = np.random.default_rng(seed)
    load_scene(path).perturbed(rng)
    return rng


def test_motion_file_round_trip(tmp_path: Path) -> None:
    world = _world(tmp_path)
    q0 = world.scene.start_joints
    plan = plan_reveal(world, q0, np.random.default_rng(0))
    assert len(plan.views) == 1 and plan.holds_s[-1] == pytest.approx(0.3)
    path = write_motion_file(plan, tmp_path / "motion.json")
    doc = json.loads(path.read_text())
    assert len(doc["waypoints"]) == len(plan.waypoints) and doc["views"][0]["handle"] == "can"
    loaded = load_motion(str(path), world.robot, q0)
    direct = plan.trajectory(world.robot, q0)
    np.testing.assert_array_equal(loaded.q, direct.q)
    np.testing.assert_array_equal(loaded.t_s, direct.t_s)
    # The hold: the arm is still at the view for 0.3 s at the end.
    still = np.all(np.abs(loaded.q - plan.waypoints[-1]) < 1e-12, axis=1)
    assert still[-31:].all()
    # An edited file: a bad hold is refused with the field named.
    doc["hold_s"] = [-1.0] * len(doc["waypoints"])
    path.write_text(json.dumps(doc))
    with pytest.raises(SimError, match="hold_s"):
        load_motion(str(path), world.robot, q0)


def _enclosed() -> dict:
    doc = copy.deepcopy(SCENE)
    x, h = 0.85, 0.2
    walls = [
        ([0.01, 0.16, h], [x - 0.08, 0, h / 2]),
        ([0.01, 0.16, h], [x + 0.08, 0, h / 2]),
        ([0.15, 0.01, h], [x, -0.08, h / 2]),
        ([0.15, 0.01, h], [x, 0.08, h / 2]),
        ([0.17, 0.17, 0.01], [x, 0, h + 0.005]),
    ]
    doc["objects"].append(
        {
            "name": "crate",
            "role": "occluder",
            "xyz": [0, 0, 0],
            "parts": [{"shape": "box", "size": s, "xyz": p} for s, p in walls],
        }
    )
    doc["perturb"] = {"xyz": 0.0, "yaw": 0.0, "start_joints": 0.0}
    return doc


def test_a_handle_that_cannot_be_seen_is_named(tmp_path: Path) -> None:
    world = _world(tmp_path, _enclosed())
    with pytest.raises(SimError, match="'can'"):
        handle_views(world, options=OPTIONS)
    # The CLI says so in one line and writes nothing.
    path = write_scene(tmp_path, _enclosed(), "enclosed.json")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        cli, ["sim", "record", "--scene", str(path), "--motion", "reveal", "--out", str(out)]
    )
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "'can'" in lines[0]
    assert not out.exists()


def test_reveal_needs_the_world_and_options_are_checked(tmp_path: Path) -> None:
    world = _world(tmp_path)
    with pytest.raises(SimError, match="reveal"):
        load_motion("reveal", world.robot, world.scene.start_joints)
    with pytest.raises(SimError, match="min_fraction"):
        ViewOptions(min_fraction=1.5)
    with pytest.raises(SimError, match="distances"):
        ViewOptions(distances=())
