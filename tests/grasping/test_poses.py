"""Grasp poses around a handle, the between-the-fingers test, and the handle score."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.grasping import (
    GRIPPERS,
    GraspError,
    between_fingers,
    grasp_candidates,
    gripper_for,
    handle_score,
)

PANDA = GRIPPERS["panda"]
CENTRE = np.array([0.6, 0.1, 0.1])
UP = np.array([0.0, 0.0, 1.0])


def everywhere_free(points: np.ndarray) -> np.ndarray:
    return np.ones(len(points), dtype=bool)


def test_candidates_close_across_the_axis_with_the_pregrasp_behind() -> None:
    cands = grasp_candidates(CENTRE, UP, 0.015, 0.12, PANDA, is_free=everywhere_free, n_approaches=8)
    side = [g for g in cands if abs(g.approach[2]) < 1e-9]
    end = [g for g in cands if g.approach[2] < -0.99]
    tilted = [g for g in cands if -0.5 < g.approach[2] < -0.3]
    # 8 approaches × 2 hand orientations, level and tilted 25° down; 4 rotations from above.
    assert len(side) == 16 and len(tilted) == 16 and len(end) == 4
    for g in tilted:
        R = g.T_world_tcp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        assert abs(R[:, 1] @ UP) < 1e-12  # still closing across the axis
        assert abs(abs(R[:, 0] @ UP) - np.cos(np.radians(25))) < 1e-9
    for g in side:
        R = g.T_world_tcp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        assert abs(abs(R[:, 0] @ UP) - 1) < 1e-12  # x along the handle axis
        assert np.allclose(g.T_world_tcp[:3, 3], CENTRE)
    for g in end:
        R = g.T_world_tcp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        assert abs(R[:, 0] @ UP) < 1e-12 and abs(R[:, 1] @ UP) < 1e-12  # closing across the axis
        assert 0.03 < g.T_world_tcp[2, 3] - CENTRE[2] < 0.06  # the pads on the upper end
    for g in cands:
        back = g.T_world_tcp[:3, 3] - g.T_world_pregrasp[:3, 3]
        assert np.allclose(back, PANDA.pregrasp_distance * g.T_world_tcp[:3, 2])
        assert between_fingers(g.T_world_tcp, CENTRE, UP, 0.015, 0.12, PANDA)
    assert max(g.score for g in end) < max(g.score for g in side)
    # Best first: from the robot's side (the base at the origin, the handle at +x).
    assert cands[0].approach @ np.array([0.6, 0.1, 0.0]) / np.linalg.norm([0.6, 0.1]) > 0.9


def test_a_blocked_corridor_drops_the_approaches_through_it() -> None:
    def free_unless_behind(points: np.ndarray) -> np.ndarray:
        return points[:, 0] < CENTRE[0]  # everything beyond the handle (x > 0.6) is occupied

    cands = grasp_candidates(CENTRE, UP, 0.015, 0.12, PANDA, is_free=free_unless_behind, n_approaches=16)
    assert cands
    assert all(g.approach[0] > 0.3 for g in cands)  # the hand comes from the free side, moving +x


def test_between_fingers_refuses_misplaced_or_too_wide_handles() -> None:
    (g, *_) = grasp_candidates(CENTRE, UP, 0.015, 0.12, PANDA, is_free=everywhere_free)
    T = g.T_world_tcp
    assert between_fingers(T, CENTRE + 0.02 * T[:3, 1], UP, 0.015, 0.12, PANDA)  # off-centre, still inside
    assert not between_fingers(T, CENTRE + 0.03 * T[:3, 1], UP, 0.015, 0.12, PANDA)  # hits a finger
    assert not between_fingers(T, CENTRE, UP, 0.045, 0.12, PANDA)  # wider than the opening
    assert not between_fingers(T, CENTRE + 0.05 * T[:3, 2], UP, 0.015, 0.12, PANDA)  # beyond the pads
    assert not between_fingers(T, CENTRE + 0.1 * UP, UP, 0.015, 0.12, PANDA)  # pads past its end
    tilted = np.cos(0.6) * T[:3, 0] + np.sin(0.6) * T[:3, 2]  # 34° off the tool's x axis
    assert not between_fingers(T, CENTRE, tilted, 0.015, 0.12, PANDA)
    slight = np.cos(0.2) * T[:3, 0] + np.sin(0.2) * T[:3, 2]  # 11°
    assert between_fingers(T, CENTRE, slight, 0.015, 0.12, PANDA)


def test_unknown_gripper_lists_the_known_ones() -> None:
    with pytest.raises(GraspError, match="known: panda, pr2"):
        gripper_for("ur5")


def cylinder_points(radius: float, length: float, half: bool, rng: np.random.Generator) -> np.ndarray:
    theta = rng.uniform(-np.pi / 2, np.pi / 2, 4000) if half else rng.uniform(-np.pi, np.pi, 4000)
    z = rng.uniform(-length / 2, length / 2, 4000)
    return CENTRE + np.stack([radius * np.cos(theta), radius * np.sin(theta), z], axis=1)


def test_score_rewards_a_fully_observed_handle_in_free_space() -> None:
    rng = np.random.default_rng(0)
    kw = {"gripper": PANDA, "reachable": True}
    full = handle_score(
        CENTRE,
        UP,
        0.015,
        0.12,
        12,
        is_free=everywhere_free,
        surface_points=cylinder_points(0.015, 0.12, False, rng),
        **kw,
    )
    half = handle_score(
        CENTRE,
        UP,
        0.015,
        0.12,
        12,
        is_free=everywhere_free,
        surface_points=cylinder_points(0.015, 0.12, True, rng),
        **kw,
    )
    assert full.observed > 0.95 and 0.4 < half.observed < 0.6
    assert full.clearance == 1.0 and full.radius_fit == 1.0 and full.support == 1.0
    assert full.total > half.total
    blocked = handle_score(
        CENTRE,
        UP,
        0.015,
        0.12,
        12,
        is_free=lambda p: np.zeros(len(p), dtype=bool),
        surface_points=np.zeros((0, 3)),
        **kw,
    )
    assert blocked.clearance == 0.0 and blocked.observed == 0.0
    wide = handle_score(
        CENTRE, UP, 0.039, 0.12, 12, is_free=everywhere_free, surface_points=np.zeros((0, 3)), **kw
    )
    assert wide.radius_fit == pytest.approx(0.1)
    unreachable = handle_score(
        CENTRE,
        UP,
        0.015,
        0.12,
        12,
        gripper=PANDA,
        reachable=False,
        is_free=everywhere_free,
        surface_points=cylinder_points(0.015, 0.12, False, rng),
    )
    assert unreachable.total == pytest.approx(full.total - 0.3)


def test_the_pr2_tool_frame_approaches_along_z_and_closes_along_y() -> None:
    # The grasp stage puts +z of the gripper's tool frame along the approach and +y across the
    # fingers (the Panda's panda_hand_tcp). The PR2's own r_gripper_tool_frame approaches along x:
    # its gripper must name a frame turned to this convention, or every PR2 grasp comes in 90° off.
    from occlugrasp_cli.robot import builtin_robot

    robot = builtin_robot("pr2")
    gripper = gripper_for("pr2", robot.has_frame)
    q = np.array([0.3, 0.2, -0.4, -1.0, 0.5, -0.8, 0.7])
    T = robot.T_world_frame(q, gripper.tcp_frame)
    tool = robot.T_world_frame(q, "r_gripper_tool_frame")
    np.testing.assert_allclose(T[:3, 3], tool[:3, 3], atol=1e-12)  # the same tool point
    fingers = ("r_gripper_l_finger_tip_link", "r_gripper_r_finger_tip_link")
    local = (np.array([robot.T_world_frame(q, f)[:3, 3] for f in fingers]) - T[:3, 3]) @ T[:3, :3]
    # The fingertips (held closed in the arm model) lie behind the tool point (−z), one on each
    # side along y, none off to the side along x.
    assert np.all(local[:, 2] < -0.01), local
    assert local[:, 1].min() < -0.005 < 0.005 < local[:, 1].max(), local
    assert np.all(np.abs(local[:, 0]) < 1e-6), local
