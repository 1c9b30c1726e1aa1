"""Inverse kinematics (solve_ik) and the look_at camera pose."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.errors import RobotError
from occlugrasp_cli.robot import IKOptions, IKResult, RobotModel, builtin_robot, look_at, solve_ik
from occlugrasp_cli.transforms import make_transform, rpy_to_matrix

from .conftest import random_q

N_TARGETS = 8
# The panda camera mount: ~45° yaw about the flange axis and a few cm offset.
PANDA_MOUNT = make_transform([0.04, -0.03, 0.05], rpy_to_matrix([0.05, -0.1, np.pi / 4]))


def angle_between(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Rotation angle [rad] of R_aᵀ R_b, both (3, 3)."""
    cos = 0.5 * (np.trace(R_a.T @ R_b) - 1.0)
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def axis_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle [rad] between two unit vectors (3,)."""
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def assert_inside_limits(robot: RobotModel, q: np.ndarray, margin: float) -> None:
    """q (n,) inside the limits by the margin (finite joints) and continuous joints in [-π, π)."""
    assert q.shape == (robot.n_joints,)
    assert robot.limits.contains(q)
    finite = ~robot.limits.continuous
    assert np.all(q[finite] >= robot.limits.lower[finite] + margin - 1e-12)
    assert np.all(q[finite] <= robot.limits.upper[finite] - margin + 1e-12)
    assert np.all(q[~finite] >= -np.pi)
    assert np.all(q[~finite] < np.pi)


def reachable_targets(
    robot: RobotModel, frame: str, rng: np.random.Generator, n: int = N_TARGETS
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pairs (T_world_target (4, 4), q0 (n,)): targets by FK of random angles, q0 drawn apart."""
    q_targets = random_q(robot, rng, n)
    q_starts = random_q(robot, rng, n)
    return [(robot.T_world_frame(qt, frame), q0) for qt, q0 in zip(q_targets, q_starts, strict=True)]


# ---------------------------------------------------------------- full pose


def test_full_pose_reaches_random_reachable_targets(robot: RobotModel, rng: np.random.Generator) -> None:
    options = IKOptions()
    for T_target, q0 in reachable_targets(robot, robot.tip_link, rng):
        result = solve_ik(robot, robot.tip_link, T_target, q0, options=options)
        assert isinstance(result, IKResult)
        assert result.found, result.status
        assert result.status.startswith("converged")
        assert_inside_limits(robot, result.q, options.margin)
        T = robot.T_world_frame(result.q, robot.tip_link)
        position_error = float(np.linalg.norm(T[:3, 3] - T_target[:3, 3]))
        rotation_error = angle_between(T[:3, :3], T_target[:3, :3])
        assert position_error <= options.position_tolerance
        assert rotation_error <= options.rotation_tolerance
        # The reported errors are the true ones at q.
        assert result.position_error == pytest.approx(position_error, abs=1e-9)
        assert result.rotation_error == pytest.approx(rotation_error, abs=1e-6)
        assert result.iterations >= 1


def test_solution_moves_away_from_q0_and_q_is_read_only(robot: RobotModel, rng: np.random.Generator) -> None:
    (T_target, q0), *_ = reachable_targets(robot, robot.tip_link, rng, 1)
    result = solve_ik(robot, robot.tip_link, T_target, q0)
    assert result.found, result.status
    assert not np.allclose(robot.T_world_frame(q0, robot.tip_link), T_target, atol=1e-3)
    with pytest.raises(ValueError):
        result.q[0] = 0.0


def test_target_at_q0_converges_without_iterations(robot: RobotModel, rng: np.random.Generator) -> None:
    q0 = robot.clip(random_q(robot, rng))
    result = solve_ik(robot, robot.tip_link, robot.T_world_frame(q0, robot.tip_link), q0)
    assert result.found
    assert result.iterations == 0
    assert result.status == "converged after 0 iterations (start 1 of 9: q0)"
    np.testing.assert_allclose(result.q, q0, rtol=0, atol=1e-12)


def test_tighter_tolerances_are_met(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    options = IKOptions(position_tolerance=1e-7, rotation_tolerance=1e-7, restarts=16)
    for T_target, q0 in reachable_targets(robot, robot.tip_link, rng, 4):
        result = solve_ik(robot, robot.tip_link, T_target, q0, options=options)
        assert result.found, result.status
        T = robot.T_world_frame(result.q, robot.tip_link)
        assert np.linalg.norm(T[:3, 3] - T_target[:3, 3]) <= 1e-7
        assert angle_between(T[:3, :3], T_target[:3, :3]) <= 1e-7 + 1e-8  # arccos resolution


def test_joint_margin_is_respected(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    options = IKOptions(margin=0.05)
    for T_target, q0 in reachable_targets(robot, robot.tip_link, rng, 4):
        result = solve_ik(robot, robot.tip_link, T_target, q0, options=options)
        assert_inside_limits(robot, result.q, 0.05)


def test_continuous_joints_come_back_wrapped(rng: np.random.Generator) -> None:
    """PR2 forearm and wrist roll are continuous: q0 far outside ±π is fine, q comes back in [-π, π)."""
    robot = builtin_robot("pr2")
    continuous = robot.limits.continuous
    assert continuous.sum() == 2
    (T_target, q0), *_ = reachable_targets(robot, robot.tip_link, rng, 1)
    q0 = q0.copy()
    q0[continuous] += 4 * np.pi
    result = solve_ik(robot, robot.tip_link, T_target, q0)
    assert result.found, result.status
    assert_inside_limits(robot, result.q, IKOptions().margin)
    T = robot.T_world_frame(result.q, robot.tip_link)
    np.testing.assert_allclose(T[:3, 3], T_target[:3, 3], rtol=0, atol=1e-4)


# ---------------------------------------------------------------- position only, axis only


def test_position_only_ignores_orientation(robot: RobotModel, rng: np.random.Generator) -> None:
    """Reachable positions with arbitrary orientations: the position is met, the rotation not reported."""
    options = IKOptions(position_only=True)
    for T_target, q0 in reachable_targets(robot, robot.tip_link, rng):
        target = T_target.copy()
        target[:3, :3] = rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3))
        result = solve_ik(robot, robot.tip_link, target, q0, options=options)
        assert result.found, result.status
        assert result.rotation_error == 0.0
        assert_inside_limits(robot, result.q, options.margin)
        T = robot.T_world_frame(result.q, robot.tip_link)
        position_error = float(np.linalg.norm(T[:3, 3] - target[:3, 3]))
        assert position_error <= options.position_tolerance
        assert result.position_error == pytest.approx(position_error, abs=1e-9)


def test_axis_only_matches_position_and_z_axis(robot: RobotModel, rng: np.random.Generator) -> None:
    """Targets rolled about their own z axis by a random angle: position and z are met, roll is free."""
    options = IKOptions(axis_only=True)
    for T_target, q0 in reachable_targets(robot, robot.tip_link, rng):
        target = T_target @ make_transform([0.0, 0.0, 0.0], rpy_to_matrix([0.0, 0.0, rng.uniform(-3, 3)]))
        result = solve_ik(robot, robot.tip_link, target, q0, options=options)
        assert result.found, result.status
        assert_inside_limits(robot, result.q, options.margin)
        T = robot.T_world_frame(result.q, robot.tip_link)
        assert np.linalg.norm(T[:3, 3] - target[:3, 3]) <= options.position_tolerance
        z_angle = axis_angle(T[:3, 2], target[:3, 2])
        assert z_angle <= options.rotation_tolerance
        assert result.rotation_error == pytest.approx(z_angle, abs=1e-6)


def test_axis_only_leaves_roll_free(robot: RobotModel, rng: np.random.Generator) -> None:
    """Starting where position and z already match, a rolled target needs no motion in axis mode."""
    q0 = robot.clip(random_q(robot, rng))
    T0 = robot.T_world_frame(q0, robot.tip_link)
    rolled = T0 @ make_transform([0.0, 0.0, 0.0], rpy_to_matrix([0.0, 0.0, 1.0]))
    axis = solve_ik(robot, robot.tip_link, rolled, q0, options=IKOptions(axis_only=True))
    assert axis.found
    assert axis.iterations == 0
    np.testing.assert_allclose(axis.q, q0, rtol=0, atol=1e-12)
    assert angle_between(robot.T_world_frame(axis.q, robot.tip_link)[:3, :3], rolled[:3, :3]) == (
        pytest.approx(1.0, abs=1e-9)
    )
    # The full task sees the roll: q0 is no solution of it.
    full = solve_ik(robot, robot.tip_link, rolled, q0, options=IKOptions(max_iterations=1, restarts=0))
    assert not full.found
    assert full.iterations == 1


def test_axis_only_reports_the_angle_between_z_axes(rng: np.random.Generator) -> None:
    """Target: the frame at a nearby configuration, rolled 1 rad about its z axis."""
    robot = builtin_robot("panda")
    q0 = robot.clip(random_q(robot, rng))
    q1 = robot.clip(q0 + rng.uniform(-0.15, 0.15, 7))
    T0 = robot.T_world_frame(q0, robot.tip_link)
    target = robot.T_world_frame(q1, robot.tip_link) @ make_transform(
        [0.0, 0.0, 0.0], rpy_to_matrix([0.0, 0.0, 1.0])
    )
    z_angle = axis_angle(T0[:3, 2], target[:3, 2])
    full_angle = angle_between(T0[:3, :3], target[:3, :3])
    assert z_angle > 1e-3 and full_angle > z_angle + 0.3
    # Tolerances loose enough to accept q0 as it is show the errors measured there.
    loose = {"position_tolerance": 1.0, "rotation_tolerance": full_angle + 1e-6}
    axis = solve_ik(robot, robot.tip_link, target, q0, options=IKOptions(axis_only=True, **loose))
    assert axis.found and axis.iterations == 0
    assert axis.rotation_error == pytest.approx(z_angle, abs=1e-9)
    full = solve_ik(robot, robot.tip_link, target, q0, options=IKOptions(**loose))
    assert full.found and full.iterations == 0
    assert full.rotation_error == pytest.approx(full_angle, abs=1e-9)
    position = solve_ik(robot, robot.tip_link, target, q0, options=IKOptions(position_only=True, **loose))
    assert position.found and position.iterations == 0 and position.rotation_error == 0.0
    assert axis.position_error == full.position_error == position.position_error > 0.0
    # With the default tolerances the z axis is turned onto the target's.
    result = solve_ik(robot, robot.tip_link, target, q0, options=IKOptions(axis_only=True))
    assert result.found, result.status
    T = robot.T_world_frame(result.q, robot.tip_link)
    assert axis_angle(T[:3, 2], target[:3, 2]) <= 1e-3
    assert np.linalg.norm(T[:3, 3] - target[:3, 3]) <= 1e-4


# ---------------------------------------------------------------- camera frame


def test_ik_to_a_mounted_camera_frame(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda").with_camera("panda_link8", PANDA_MOUNT)
    options = IKOptions()
    for T_target, q0 in reachable_targets(robot, "camera", rng):
        result = solve_ik(robot, "camera", T_target, q0, options=options)
        assert result.found, result.status
        assert_inside_limits(robot, result.q, options.margin)
        T_camera = robot.T_world_camera(result.q)
        assert np.linalg.norm(T_camera[:3, 3] - T_target[:3, 3]) <= options.position_tolerance
        assert angle_between(T_camera[:3, :3], T_target[:3, :3]) <= options.rotation_tolerance
        # It is the mount, not the flange, that sits at the target.
        T_flange = robot.T_world_frame(result.q, "panda_link8")
        np.testing.assert_allclose(T_flange @ PANDA_MOUNT, T_target, rtol=0, atol=1.5e-3)
        assert np.linalg.norm(T_flange[:3, 3] - T_target[:3, 3]) > 0.05


def test_camera_looking_at_a_point_with_axis_only(rng: np.random.Generator) -> None:
    """A look_at pose for a reachable camera position: axis_only puts the optical axis through the point."""
    robot = builtin_robot("panda").with_camera("panda_link8", PANDA_MOUNT)
    q_view = robot.clip(random_q(robot, rng))
    T_view = robot.T_world_camera(q_view)
    point = T_view[:3, 3] + 0.4 * T_view[:3, 2]  # 40 cm in front of a camera pose the arm can take
    target = look_at(T_view[:3, 3], point)
    result = solve_ik(robot, "camera", target, random_q(robot, rng), options=IKOptions(axis_only=True))
    assert result.found, result.status
    T = robot.T_world_camera(result.q)
    ray = point - T[:3, 3]
    assert axis_angle(T[:3, 2], ray / np.linalg.norm(ray)) <= 1e-3


# ---------------------------------------------------------------- failures


def test_unreachable_target_is_reported_not_raised(robot: RobotModel) -> None:
    q0 = robot.clip(np.zeros(robot.n_joints))
    base = robot.T_world_frame(q0, robot.joint_names[0])[:3, 3]
    target = make_transform(base + np.array([0.0, -2.0, 0.0]))  # 2 m to the side
    options = IKOptions(restarts=3)
    result = solve_ik(robot, robot.tip_link, target, q0, options=options)
    assert not result.found
    assert_inside_limits(robot, result.q, options.margin)
    assert result.position_error > 0.5
    assert result.status.startswith("no solution within 4 starts (best: ")
    assert "beyond the arm's reach of at most" in result.status
    assert robot.joint_names[0] in result.status
    T = robot.T_world_frame(result.q, robot.tip_link)
    assert result.position_error == pytest.approx(np.linalg.norm(T[:3, 3] - target[:3, 3]), abs=1e-9)
    # The best attempt is stretched toward the target: much closer than the start.
    start = robot.T_world_frame(q0, robot.tip_link)
    assert result.position_error < np.linalg.norm(start[:3, 3] - target[:3, 3]) - 0.1


def test_a_failure_returns_the_best_attempt() -> None:
    """More restarts (same seed, so the same attempts plus new ones) never give a worse answer."""
    robot = builtin_robot("panda")
    shoulder = robot.T_world_frame(np.zeros(7), "panda_joint1")[:3, 3]
    target = make_transform(shoulder + np.array([0.0, 0.0, 0.93]), rpy_to_matrix([np.pi, 0.0, 0.0]))
    q0 = robot.clip(np.zeros(7))
    scores = []
    for restarts in range(7):
        options = IKOptions(restarts=restarts)
        result = solve_ik(robot, robot.tip_link, target, q0, options=options, rng=np.random.default_rng(3))
        assert not result.found
        scores.append(result.position_error + 0.1 * result.rotation_error)  # tolerance ratio 0.1 m/rad
    assert np.all(np.diff(scores) <= 0.0)
    assert scores[-1] < scores[0]


def test_failure_inside_the_reach_bound_has_no_reach_note() -> None:
    """93 cm above the panda's shoulder with the flange facing down: within the bound of the link
    lengths (~99 cm) but not reachable (the wrist must fold back)."""
    robot = builtin_robot("panda")
    shoulder = robot.T_world_frame(np.zeros(7), "panda_joint1")[:3, 3]
    target = make_transform(shoulder + np.array([0.0, 0.0, 0.93]), rpy_to_matrix([np.pi, 0.0, 0.0]))
    result = solve_ik(robot, robot.tip_link, target, robot.clip(np.zeros(7)), options=IKOptions(restarts=2))
    assert not result.found
    assert result.position_error > 0.1
    assert result.status.startswith("no solution within 3 starts (best: ")
    assert "reach" not in result.status


def test_max_iterations_is_the_reason_when_the_budget_runs_out(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    (T_target, q0), *_ = reachable_targets(robot, robot.tip_link, rng, 1)
    result = solve_ik(robot, robot.tip_link, T_target, q0, options=IKOptions(max_iterations=1, restarts=0))
    assert not result.found
    assert result.iterations == 1
    assert result.status.startswith("no solution within 1 start (best: ")
    assert result.status.endswith("max iterations)")


# ---------------------------------------------------------------- determinism


def test_same_seed_same_answer(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    q0 = robot.clip(np.zeros(7))
    far = make_transform([1.8, 0.3, 0.9])  # unreachable: every restart runs and draws from rng
    options = IKOptions(restarts=4)
    a = solve_ik(robot, robot.tip_link, far, q0, options=options, rng=np.random.default_rng(5))
    b = solve_ik(robot, robot.tip_link, far, q0, options=options, rng=np.random.default_rng(5))
    c = solve_ik(robot, robot.tip_link, far, q0, options=options, rng=np.random.default_rng(6))
    np.testing.assert_array_equal(a.q, b.q)
    assert (a.status, a.iterations, a.position_error) == (b.status, b.iterations, b.position_error)
    assert a.iterations != c.iterations or not np.array_equal(a.q, c.q)
    # Without an rng the answer is fixed too.
    d = solve_ik(robot, robot.tip_link, far, q0, options=options)
    e = solve_ik(robot, robot.tip_link, far, q0, options=options)
    np.testing.assert_array_equal(d.q, e.q)
    for T_target, start in reachable_targets(robot, robot.tip_link, rng, 3):
        first = solve_ik(robot, robot.tip_link, T_target, start)
        second = solve_ik(robot, robot.tip_link, T_target, start)
        np.testing.assert_array_equal(first.q, second.q)
        assert first.status == second.status


# ---------------------------------------------------------------- misuse


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"position_tolerance": 0.0}, "position_tolerance"),
        ({"rotation_tolerance": -1e-3}, "rotation_tolerance"),
        ({"rotation_tolerance": float("nan")}, "rotation_tolerance"),
        ({"damping": 0.0}, "damping"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"restarts": -1}, "restarts"),
        ({"seed_candidates": 0}, "seed_candidates"),
        ({"margin": -0.1}, "margin"),
        ({"position_only": True, "axis_only": True}, "exclude each other"),
    ],
)
def test_options_are_validated(kwargs: dict[str, object], word: str) -> None:
    with pytest.raises(RobotError, match=word) as info:
        IKOptions(**kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


def test_defaults_and_valid_options() -> None:
    options = IKOptions()
    assert (options.position_tolerance, options.rotation_tolerance) == (1e-4, 1e-3)
    assert (options.max_iterations, options.damping, options.restarts, options.margin) == (200, 1e-3, 8, 1e-4)
    assert not options.position_only and not options.axis_only
    assert IKOptions(restarts=0, margin=0.0).restarts == 0
    with pytest.raises(AttributeError):
        options.restarts = 3  # type: ignore[misc]


def test_bad_inputs_raise_robot_errors() -> None:
    robot = builtin_robot("panda")
    q0 = robot.clip(np.zeros(7))
    T = robot.T_world_frame(q0, "panda_link8")
    with pytest.raises(RobotError, match=r"unknown frame 'panda_lnk8'.*panda_link8"):
        solve_ik(robot, "panda_lnk8", T, q0)
    with pytest.raises(RobotError, match="7 finite joint angles"):
        solve_ik(robot, "panda_link8", T, np.zeros(6))
    with pytest.raises(RobotError, match="7 finite joint angles"):
        solve_ik(robot, "panda_link8", T, np.full(7, np.nan))
    with pytest.raises(RobotError, match="4x4"):
        solve_ik(robot, "panda_link8", T[:3], q0)
    skewed = T.copy()
    skewed[:3, :3] *= 1.5
    with pytest.raises(RobotError, match="rigid"):
        solve_ik(robot, "panda_link8", skewed, q0)
    with pytest.raises(RobotError, match="does not move with the arm"):
        solve_ik(robot, "panda_link0", robot.T_world_frame(q0, "panda_link0"), q0)


# ---------------------------------------------------------------- look_at


def test_look_at_along_x_with_z_up() -> None:
    T = look_at([0.0, 0.0, 1.0], [2.0, 0.0, 1.0])
    np.testing.assert_allclose(T[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)  # forward
    np.testing.assert_allclose(T[:3, 0], [0.0, -1.0, 0.0], atol=1e-12)  # image right = world -y
    np.testing.assert_allclose(T[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)  # image down = world down
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 1.0], atol=0)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_look_at_random_views(rng: np.random.Generator) -> None:
    for _ in range(50):
        position, target = rng.uniform(-2, 2, (2, 3))
        T = look_at(position, target)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)  # right-handed
        view = (target - position) / np.linalg.norm(target - position)
        np.testing.assert_allclose(R[:, 2], view, atol=1e-12)
        assert abs(R[2, 0]) < 1e-12  # x horizontal
        assert R[2, 1] < 0.0  # y points down, the image's up follows world up
        np.testing.assert_allclose(T[:3, 3], position, atol=0)
        # The target projects onto the image centre: straight ahead in the camera frame.
        p_camera = R.T @ (target - position)
        np.testing.assert_allclose(p_camera[:2], 0.0, atol=1e-12)
        assert p_camera[2] > 0


def test_look_at_other_up_and_straight_down() -> None:
    T = look_at([0.0, 0.0, 0.0], [0.0, 0.0, 3.0], up_world=[1.0, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], [-1, 0, 0], atol=1e-12)  # image up (−y) along world +x
    down = look_at([0.5, 0.0, 1.0], [0.5, 0.0, 0.0])  # along -up: roll falls back to world x
    R = down[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert -R[:, 1] @ [1.0, 0.0, 0.0] == pytest.approx(1.0)


def test_look_at_misuse() -> None:
    with pytest.raises(RobotError, match="coincide"):
        look_at([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(RobotError, match="up_world"):
        look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], up_world=[0.0, 0.0, 0.0])
    with pytest.raises(RobotError, match="target_world"):
        look_at([0.0, 0.0, 0.0], [1.0, 0.0])
