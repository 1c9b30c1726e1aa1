"""plan_grasp on a synthetic map: a table and a standing handle seen by three cameras."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest

from occlugrasp_cli.grasping import (
    GRIPPERS,
    CameraViews,
    GraspError,
    GraspOptions,
    Handle,
    HandleDetection,
    between_fingers,
    plan_grasp,
)
from occlugrasp_cli.mapping import Bounds, TsdfMap
from occlugrasp_cli.robot import IKOptions, builtin_robot, look_at
from occlugrasp_cli.session import Intrinsics
from occlugrasp_cli.sim import load_scene
from occlugrasp_cli.sim.render import DepthRenderer, NoiseModel

INTR = Intrinsics(160, 120, 130.0, 130.0, 79.5, 59.5)
CENTRE = np.array([0.55, 0.0, 0.07])
UP = np.array([0.0, 0.0, 1.0])
RADIUS, LENGTH = 0.015, 0.14
PANDA = GRIPPERS["panda"]


def _box(size, centre) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(centre) - 0.5 * np.asarray(size))
    return m


@pytest.fixture(scope="module")
def scene():
    cyl = o3d.geometry.TriangleMesh.create_cylinder(RADIUS, LENGTH, 48)
    cyl.translate(CENTRE)
    renderer = DepthRenderer(
        [_box([1.2, 1.2, 0.04], [0.6, 0.0, -0.02]), cyl],
        INTR,
        NoiseModel(kind="none", min_range=0.1, max_range=2.0),
    )
    m = TsdfMap(Bounds((0.2, -0.4, -0.06), (0.9, 0.4, 0.5)), 0.006)
    cams = np.array([look_at(np.array([0.25, y, 0.4]), CENTRE) for y in (-0.15, 0.0, 0.15)])
    for T in cams:
        m.integrate_depth(renderer.render(T), INTR, T)
    robot = builtin_robot("panda")
    q0 = np.asarray(load_scene("kitchen").start_joints, dtype=float)
    return m, np.asarray(m.surface_cloud().points), cams, robot, q0


def detection(*handles: Handle) -> HandleDetection:
    return HandleDetection(bool(handles), handles, (), "" if handles else "no shells")


def handle(hid: str = "h0", centre=CENTRE, radius: float = RADIUS) -> Handle:
    return Handle(hid, np.asarray(centre, dtype=float), UP, radius, LENGTH, ())


def plan(scene, det: HandleDetection, **kw):
    m, pts, cams, robot, q0 = scene
    return plan_grasp(
        robot,
        m,
        det,
        q0,
        surface_points=pts,
        recorded_joints=q0[None],
        viewpoint=cams[1][:3, 3],
        views=CameraViews(cams, INTR, m.mesh()),
        **kw,
    )


def test_plans_a_collision_free_grasp_with_the_handle_between_the_fingers(scene) -> None:
    robot, q0 = scene[3], scene[4]
    p = plan(scene, detection(handle()))
    assert p.found, p.status
    assert p.handle == "h0" and p.scores["h0"].reachable
    assert np.allclose(p.path[0], q0)
    assert np.allclose(p.path[-1], p.approach[0])
    T_grasp = robot.T_world_frame(p.approach[-1], PANDA.tcp_frame)
    assert np.linalg.norm(T_grasp[:3, 3] - CENTRE) < 3e-3
    assert between_fingers(T_grasp, CENTRE, UP, RADIUS, LENGTH, PANDA)
    T_pre = robot.T_world_frame(p.approach[0], PANDA.tcp_frame)
    assert abs(np.linalg.norm(T_pre[:3, 3] - CENTRE) - PANDA.pregrasp_distance) < 3e-3
    # The approach is straight: every IK point lies on the pre-grasp → grasp line.
    tcp = robot.T_world_frame(p.approach, PANDA.tcp_frame)[:, :3, 3]
    line = (T_grasp[:3, 3] - T_pre[:3, 3]) / np.linalg.norm(T_grasp[:3, 3] - T_pre[:3, 3])
    off = (tcp - T_pre[:3, 3]) - np.outer((tcp - T_pre[:3, 3]) @ line, line)
    assert np.max(np.linalg.norm(off, axis=1)) < 3e-3
    assert (
        p.checks["map_collision_free"]
        and p.checks["within_joint_limits"]
        and p.checks["handle_between_fingers"]
    )
    # Timed at 8 cm/s at most: time never runs backwards and the tool point keeps the speed.
    assert np.all(np.diff(p.t_s) >= 0) and p.t_s[0] == 0
    moved = np.linalg.norm(
        np.diff(robot.T_world_frame(p.trajectory, PANDA.tcp_frame)[:, :3, 3], axis=0), axis=1
    )
    assert np.sum(moved) / p.t_s[-1] <= PANDA.speed + 1e-9
    doc = p.to_dict()
    assert doc["found"] and len(doc["trajectory"]["q"]) == len(doc["trajectory"]["t_s"])
    # The time per step: every step that ran, the map's build split, the total last.
    steps = ["score", "obstacles", "obstacles.cells", "obstacles.carve", "ik", "path", "plan", "verify"]
    assert set(steps) <= set(p.seconds) and list(p.seconds)[-1] == "total"
    assert all(t >= 0 for t in p.seconds.values()) and p.seconds["plan"] <= p.seconds["total"]


def test_unknown_handle_id_names_the_valid_ones(scene) -> None:
    with pytest.raises(GraspError, match="valid ids: h0, h1"):
        plan(scene, detection(handle("h0"), handle("h1")), options=GraspOptions(handle="h7"))


def test_no_handle_is_a_result_that_says_why(scene) -> None:
    p = plan(scene, detection())
    assert not p.found and p.status == "no handle: no shells" and p.handle is None


def test_handles_that_cannot_be_grasped_say_why(scene) -> None:
    wide = plan(scene, detection(handle(radius=0.045)))
    assert not wide.found and "wider than the gripper opens" in wide.status
    far = plan(scene, detection(handle(centre=[1.6, 0.0, 0.07])))
    assert not far.found and not far.scores["h0"].reachable
    assert "no IK" in far.status or "no approach" in far.status


def test_falls_back_to_the_next_handle_and_honours_a_chosen_one(scene) -> None:
    far, near = handle("h0", centre=[1.6, 0.0, 0.07]), handle("h1")
    p = plan(scene, detection(far, near))
    assert p.found and p.handle == "h1"
    assert p.scores["h1"].total > p.scores["h0"].total
    chosen = plan(scene, detection(far, near), options=replace(GraspOptions(), handle="h0"))
    assert not chosen.found and chosen.handle == "h0"


@pytest.mark.parametrize(
    "bad", [{"approaches": 2}, {"min_free": 1.5}, {"cell": 0.0}, {"time_budget": -1.0}, {"ik_candidates": 0}]
)
def test_grasp_options_refuse_impossible_values(bad) -> None:
    with pytest.raises(GraspError):
        GraspOptions(**bad)


def test_the_ik_settings_are_in_the_cache_key() -> None:
    # The grasp stage caches on GraspOptions.params(): IK settings change the grasp, so a change of
    # either must change the key (they were module constants outside it).
    base = GraspOptions()
    assert base.pregrasp_ik == IKOptions(
        position_tolerance=2e-3, rotation_tolerance=1e-2, restarts=4, max_iterations=150
    )
    assert base.step_ik == IKOptions(
        position_tolerance=1e-3, rotation_tolerance=5e-3, restarts=0, max_iterations=60
    )
    key = json.dumps(base.params(), sort_keys=True)
    for name in ("pregrasp_ik", "step_ik"):
        changed = replace(base, **{name: replace(getattr(base, name), max_iterations=7)})
        assert json.dumps(changed.params(), sort_keys=True) != key
        assert changed.params()[name]["max_iterations"] == 7
    with pytest.raises(GraspError, match="grasp option step_ik must be IKOptions"):
        GraspOptions(step_ik={"restarts": 0})  # type: ignore[arg-type]


def test_the_palm_is_checked_against_the_map_the_fingers_against_the_carved_one() -> None:
    # An end grasp of an upright handle: the carve around the handle reaches past its upper end,
    # where a cap the camera never saw may sit; the palm coming down must not land on it.
    from occlugrasp_cli.grasping.collision import Obstacles
    from occlugrasp_cli.grasping.poses import GraspPose
    from occlugrasp_cli.grasping.reach import hand_clear, handle_neighbourhood

    h = Handle("h0", np.array([0.5, 0.0, 0.1]), UP, 0.03, 0.12, ())
    tip = h.centre + (0.5 * h.length - PANDA.pad_half_depth - 0.005) * UP
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), -UP, tip
    P = T.copy()
    P[:3, 3] = tip + PANDA.pregrasp_distance * UP
    pose = GraspPose(T, P, -UP, 1.0, 1.0)
    cell = 0.01
    origin = np.floor(np.array([0.4, -0.1, 0.0]) / cell).astype(np.int64)

    def grid_with(*points: np.ndarray) -> Obstacles:
        grid = np.zeros((20, 20, 40), dtype=bool)
        for p in points:
            i, j, k = np.floor(p / cell + 1e-9).astype(np.int64) - origin
            grid[i, j, k] = True
        return Obstacles((), cell, grid, origin)

    cap = tip + 0.07 * UP  # under the palm, inside the carve's end sphere
    beside = tip + np.array([0.0, 0.05, 0.02])  # where a finger comes down
    spheres = handle_neighbourhood(h, 0.045)
    for point, clear in ((cap, False), (beside, True)):
        whole = grid_with(point + 0.005)
        near = whole.carved(spheres)
        assert near.counts["occupied"] == 0  # the carve frees both
        assert hand_clear(whole, near, PANDA, pose) is clear
        assert not hand_clear(whole, whole, PANDA, pose)  # the hand does pass there
    assert hand_clear(grid_with(), grid_with(), PANDA, pose)
