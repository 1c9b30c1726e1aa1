"""Joint paths by OMPL around a box, failures with reasons, determinism, the straight approach, timing."""

from __future__ import annotations

import itertools

import coal
import numpy as np
import pytest

from occlugrasp_cli.grasping.collision import CollisionChecker, Obstacles, box_obstacles
from occlugrasp_cli.grasping.paths import PLANNERS, PathOptions, plan_path, straight_path, time_path
from occlugrasp_cli.grasping.poses import GraspError
from occlugrasp_cli.robot import ArmGeometry, RobotModel, builtin_robot
from occlugrasp_cli.transforms import make_transform

READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
BOX = ((0.55, 0.0, 0.25), (0.2, 0.2, 0.5))


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return builtin_robot("panda")


@pytest.fixture(scope="module")
def checker(panda: RobotModel) -> CollisionChecker:
    return CollisionChecker(panda, ArmGeometry.from_robot(panda), box_obstacles([BOX]), padding=0.01)


def ends() -> tuple[np.ndarray, np.ndarray]:
    """The hand left and right of the box; swinging joint 1 between them goes through it."""
    a, b = READY.copy(), READY.copy()
    a[0], b[0] = -0.8, 0.8
    return a, b


def touches_box(geometry: ArmGeometry, path: np.ndarray, step: float = 0.005) -> bool:
    """Direct coal check of every shape against the box, densely along the path (no margin)."""
    box = coal.Box(*BOX[1])
    T = make_transform(BOX[0])
    T_box = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
    request = coal.CollisionRequest()
    for a, b in itertools.pairwise(path):
        k = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        samples = a + np.linspace(0.0, 1.0, k + 1)[:, None] * (b - a)
        for P_all in geometry.placements(samples):
            for shape, P in zip(geometry.geometries, P_all, strict=True):
                tf = coal.Transform3s(P[:3, :3].copy(), P[:3, 3].copy())
                if coal.collide(shape, tf, box, T_box, request, coal.CollisionResult()):
                    return True
    return False


def test_path_avoids_the_box(checker: CollisionChecker) -> None:
    a, b = ends()
    assert touches_box(checker.geometry, np.vstack([a, b]))  # the straight line does not do
    straight = straight_path(checker, a, b)
    assert not straight.found and "collides" in straight.status and "box 0" in straight.status
    result = plan_path(checker, a, b, PathOptions(), np.random.default_rng(1))
    assert result.found, result.status
    assert result.status.startswith("solved in")
    np.testing.assert_array_equal(result.path[0], a)
    np.testing.assert_array_equal(result.path[-1], b)
    assert len(result.path) >= 3 and result.checks > 0 and result.seconds > 0
    assert not touches_box(checker.geometry, result.path)
    assert checker.robot.limits.contains(result.path)
    assert result.length >= np.linalg.norm(b - a)


def test_same_seed_same_path(checker: CollisionChecker) -> None:
    a, b = ends()
    first = plan_path(checker, a, b, PathOptions(), np.random.default_rng(7))
    second = plan_path(checker, a, b, PathOptions(), np.random.default_rng(7))
    assert first.found and second.found
    np.testing.assert_array_equal(first.path, second.path)


def test_other_planners(checker: CollisionChecker) -> None:
    a, b = ends()
    result = plan_path(checker, a, b, PathOptions(planner="rrt", time_budget=5.0), np.random.default_rng(2))
    assert result.found, result.status
    assert not touches_box(checker.geometry, result.path)


def test_free_straight_segment_is_the_path(checker: CollisionChecker) -> None:
    a, _ = ends()
    c = a.copy()
    c[0] = -1.2
    result = plan_path(checker, a, c, PathOptions(), np.random.default_rng(0))
    assert result.found and result.path.shape == (2, 7)
    assert straight_path(checker, a, c).found


def test_failures_say_why(checker: CollisionChecker) -> None:
    a, b = ends()
    inside = READY.copy()  # the hand is in the box
    rng = np.random.default_rng(0)
    start = plan_path(checker, inside, b, PathOptions(), rng)
    assert not start.found and start.path.shape == (0, 7)
    assert start.status.startswith("start in collision: ") and "hits box 0 at (" in start.status
    goal = plan_path(checker, a, inside, PathOptions(), rng)
    assert not goal.found and goal.status.startswith("goal in collision")
    outside = b.copy()
    outside[3] = 0.5  # joint 4 only goes to -0.07
    limits = plan_path(checker, a, outside, PathOptions(), rng)
    assert not limits.found and "outside the joint limits: panda_joint4" in limits.status
    approach = straight_path(checker, inside, b)
    assert not approach.found and approach.status.startswith("approach start in collision")


class JointWall(CollisionChecker):
    """No arm shape at all: joint 1 in (-0.3, 0.3) counts as a collision, for any other joints."""

    def __init__(self, robot: RobotModel) -> None:
        super().__init__(robot, ArmGeometry.from_robot(robot), Obstacles(()))

    def is_free(self, q: np.ndarray) -> bool:
        self.checks += 1
        return not abs(q[0]) < 0.3

    def first_contact(self, q: np.ndarray) -> str | None:
        return None if self.is_free(q) else "the joint wall"


def test_no_path_within_the_budget(panda: RobotModel) -> None:
    a, b = ends()  # on either side of the wall: no path exists
    result = plan_path(JointWall(panda), a, b, PathOptions(time_budget=0.2), np.random.default_rng(0))
    assert not result.found and result.path.shape == (0, 7)
    assert result.status.startswith("no path within 0.2 s") and result.checks > 100
    assert result.seconds >= 0.2


def test_options_are_checked() -> None:
    with pytest.raises(
        GraspError, match=r"path option planner must be one of rrtconnect, rrt, .*, got 'astar'"
    ):
        PathOptions(planner="astar")
    assert "rrtconnect" in PLANNERS
    with pytest.raises(GraspError, match="time_budget"):
        PathOptions(time_budget=0.0)
    with pytest.raises(GraspError, match="resolution"):
        PathOptions(resolution=1.0)
    with pytest.raises(GraspError, match="range"):
        PathOptions(range=-1.0)


def speeds(panda: RobotModel, path: np.ndarray, times: np.ndarray, frame: str) -> tuple[float, np.ndarray]:
    """Highest Cartesian speed of ``frame`` [m/s] and joint speeds (n,) [rad/s], sampled finely."""
    top, joint_top = 0.0, np.zeros(path.shape[1])
    for k in range(len(path) - 1):
        dt = times[k + 1] - times[k]
        s = np.linspace(0.0, 1.0, 401)[:, None]
        p = panda.T_world_frame(path[k] + s * (path[k + 1] - path[k]), frame)[:, :3, 3]
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / (dt / 400)
        top = max(top, float(v.max()))
        joint_top = np.maximum(joint_top, np.abs(path[k + 1] - path[k]) / dt)
    return top, joint_top


def test_time_path_keeps_to_the_speed(panda: RobotModel, checker: CollisionChecker) -> None:
    a, b = ends()
    path = plan_path(checker, a, b, PathOptions(), np.random.default_rng(1)).path
    times = time_path(panda, path, "panda_hand_tcp", 0.08)
    assert times.shape == (len(path),) and times[0] == 0.0 and np.all(np.diff(times) > 0)
    top, joint_top = speeds(panda, path, times, "panda_hand_tcp")
    assert 0.079 < top <= 0.08 * 1.002  # at the speed, not below it
    assert np.all(joint_top <= panda.limits.velocity + 1e-9)
    # Slower tool speed, longer motion; a frame further up the arm moves slower.
    assert time_path(panda, path, "panda_hand_tcp", 0.04)[-1] == pytest.approx(2 * times[-1], rel=1e-9)
    assert time_path(panda, path, "panda_link4", 0.08)[-1] < times[-1]


def test_time_path_respects_joint_limits(panda: RobotModel) -> None:
    a, b = ends()
    path = np.vstack([a, b])
    times = time_path(panda, path, "panda_hand_tcp", speed=100.0)  # tool speed no limit here
    _, joint_top = speeds(panda, path, times, "panda_hand_tcp")
    assert joint_top[0] == pytest.approx(panda.limits.velocity[0])
    assert time_path(panda, path[:1])[0] == 0.0
    with pytest.raises(GraspError, match="speed"):
        time_path(panda, path, speed=0.0)
