"""GraspJudge: each rule of its docstring on hand-made arm poses around a small parsed scene."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from occlugrasp_cli.grasping.poses import GRIPPERS, GraspPose, between_fingers, grasp_candidates
from occlugrasp_cli.robot import builtin_robot, solve_ik
from occlugrasp_cli.sim.judge import TARGET_RADIUS, GraspJudge
from occlugrasp_cli.sim.scene import Scene, parse_scene

ROBOT = builtin_robot("panda")
GRIPPER = GRIPPERS["panda"]
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])

# A table, a crate (occluder) to the robot's left, and a bottle: a cylinder handle (r 2 cm) with a
# box cap (not a handle) on top of it, 2.5 cm above the handle's end.
JUDGE_SCENE = {
    "schema": "occlugrasp/scene/1",
    "name": "judge",
    "robot": "panda",
    "start_joints": Q0.tolist(),
    "camera": {
        "width": 160,
        "height": 120,
        "fx": 131.25,
        "fy": 131.25,
        "cx": 79.5,
        "cy": 59.5,
        "noise": "none",
        "rate_hz": 10,
    },
    "mount": {
        "parent": "panda_link8",
        "xyz": [0.0227, -0.0479, 0.0572],
        "quat_xyzw": [-0.0073, -0.0029, 0.3852, 0.9228],
    },
    "objects": [
        {
            "name": "table",
            "role": "support",
            "shape": "box",
            "size": [1.2, 1.2, 0.04],
            "xyz": [0.5, 0, -0.02],
        },
        {
            "name": "crate",
            "role": "occluder",
            "shape": "box",
            "size": [0.2, 0.1, 0.3],
            "xyz": [0.45, 0.35, 0.15],
        },
        {
            "name": "bottle",
            "role": "graspable",
            "xyz": [0.55, -0.15, 0.0],
            "parts": [
                {"shape": "cylinder", "radius": 0.02, "height": 0.14, "xyz": [0, 0, 0.07], "handle": True},
                {"shape": "box", "size": [0.07, 0.07, 0.05], "xyz": [0, 0, 0.165]},
            ],
        },
    ],
}
CRATE_CENTRE = np.array([0.45, 0.35, 0.15])
CAP_CENTRE = np.array([0.55, -0.15, 0.165])


def judge_scene(**changes: object) -> Scene:
    doc = copy.deepcopy(JUDGE_SCENE)
    doc.update(changes)
    return parse_scene(doc, source="judge test")


def side_grasp(scene: Scene) -> GraspPose:
    """The best level side grasp of the scene's (only) handle, from the robot's side."""
    (h,) = scene.handles()
    cands = grasp_candidates(
        h.centre, h.axis, h.radius, h.length, GRIPPER, is_free=lambda p: np.ones(len(p), dtype=bool)
    )
    return next(g for g in cands if abs(g.approach[2]) < 1e-9)


def ik(T: np.ndarray, q_seed: np.ndarray = Q0) -> np.ndarray:
    result = solve_ik(ROBOT, GRIPPER.tcp_frame, T, q_seed)
    assert result.found, result.status
    return np.asarray(result.q)


def moved_to(T: np.ndarray, position: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
    """Joints with the tool at ``position``, orientation as ``T``."""
    T = T.copy()
    T[:3, 3] = position
    return ik(T, q_seed)


@pytest.fixture(scope="module")
def poses() -> dict[str, np.ndarray]:
    scene = judge_scene()
    g = side_grasp(scene)
    q_grasp = ik(g.T_world_tcp)
    (h,) = scene.handles()
    return {
        "grasp": q_grasp,
        # 2.5 cm along the closing direction: one finger overlaps the handle (r 2 cm, fingers ±4 cm).
        "finger_on_handle": moved_to(g.T_world_tcp, h.centre + 0.025 * g.T_world_tcp[:3, 1], q_grasp),
        "in_cap": moved_to(g.T_world_tcp, CAP_CENTRE, q_grasp),
        "in_crate": moved_to(g.T_world_tcp, CRATE_CENTRE, q_grasp),
        "free_above": moved_to(g.T_world_tcp, np.array([0.45, 0.0, 0.35]), q_grasp),
        "in_table": moved_to(g.T_world_tcp, np.array([0.45, 0.0, -0.01]), q_grasp),
    }


@pytest.fixture
def judge() -> GraspJudge:
    return GraspJudge(judge_scene(), ROBOT, GRIPPER)


def test_hand_around_the_handle_holds_it_without_contact(judge: GraspJudge, poses) -> None:
    q = poses["grasp"]
    (h,) = judge.handles()
    T = ROBOT.T_world_frame(q, GRIPPER.tcp_frame)
    assert between_fingers(T, h.centre, h.axis, h.radius, h.length, GRIPPER)
    assert judge.holds(q, "bottle")
    assert judge.contact(q, "bottle", approach=True) is None
    # The fingers straddle the 4 cm handle in the 8 cm opening: no contact at all, in or out of an attempt.
    assert judge.contact(q, "bottle", approach=False) is None
    assert judge.contact(q, None) is None
    # Holding names an object: another name, or none, holds nothing.
    assert not judge.holds(q, "crate")
    assert not judge.holds(q, None)


def test_touching_the_handle_is_allowed_only_while_approaching(judge: GraspJudge, poses) -> None:
    q = poses["finger_on_handle"]
    assert judge.contact(q, "bottle", approach=True) is None
    touch = judge.contact(q, "bottle", approach=False)
    assert touch is not None and touch.kind == "target"
    assert "finger" in touch.what and "hits bottle" in touch.what
    # Outside an attempt the same bottle is just another object: a collision.
    other = judge.contact(q, None)
    assert other is not None and other.kind == "collision" and "hits bottle" in other.what
    # A finger on the handle: the handle no longer fits between the fingers.
    assert not judge.holds(q, "bottle")


def test_the_targets_body_is_a_target_contact_even_while_approaching(judge: GraspJudge, poses) -> None:
    q = poses["in_cap"]
    for approach in (True, False):
        hit = judge.contact(q, "bottle", approach=approach)
        assert hit is not None and hit.kind == "target" and "hits bottle" in hit.what, approach
    assert not judge.holds(q, "bottle")


def test_the_arm_in_the_occluder_is_a_collision_naming_it(judge: GraspJudge, poses) -> None:
    q = poses["in_crate"]
    for target, approach in ((None, False), ("bottle", True), ("bottle", False)):
        hit = judge.contact(q, target, approach=approach)
        assert hit is not None and hit.kind == "collision", (target, approach)
        assert "hits crate" in hit.what and hit.what.startswith("panda_")
    # Collisions outrank a target contact and the table counts as well.
    hit = judge.contact(poses["in_table"], "bottle", approach=True)
    assert hit is not None and hit.kind == "collision" and "hits table" in hit.what


def test_a_hand_far_from_any_handle_holds_nothing(judge: GraspJudge, poses) -> None:
    q = poses["free_above"]
    assert judge.contact(q, "bottle", approach=False) is None
    assert judge.contact(q, None) is None
    assert not judge.holds(q, "bottle")


def test_target_of_takes_the_nearest_true_handle_within_the_radius(judge: GraspJudge) -> None:
    (h,) = judge.handles()
    assert judge.target_of(h.centre) == "bottle"
    side = np.cross(h.axis, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    assert judge.target_of(h.centre + 0.05 * side) == "bottle"  # a detection a few cm off
    # Beyond the handle's end along its axis, the distance is to the end point of the segment.
    end = h.centre + 0.5 * h.length * h.axis
    assert judge.target_of(end + 0.09 * h.axis) == "bottle"
    assert judge.target_of(end + 0.11 * h.axis) is None
    assert judge.target_of(h.centre + 0.20 * side) is None
    assert judge.target_of(h.centre + (TARGET_RADIUS + 0.005) * side) is None
    assert judge.target_of(None) is None


def test_a_removed_object_is_gone(judge: GraspJudge, poses) -> None:
    assert judge.contact(poses["finger_on_handle"], None) is not None
    judge.remove("bottle")
    assert judge.present() == ["table", "crate"]
    assert judge.handles() == []
    assert not judge.holds(poses["grasp"], "bottle")
    assert judge.target_of(judge.scene.handles()[0].centre) is None
    for key in ("finger_on_handle", "in_cap"):
        assert judge.contact(poses[key], None) is None
        assert judge.contact(poses[key], "bottle", approach=False) is None
    # The rest of the scene is still there.
    hit = judge.contact(poses["in_crate"], None)
    assert hit is not None and "hits crate" in hit.what


def test_the_handle_radius_is_the_true_one(judge: GraspJudge) -> None:
    assert judge.handle_radius("bottle") == pytest.approx(0.02)
