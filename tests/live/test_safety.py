"""The safety check: each rule on a hand-made case, and property tests against a brute-force checker."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occlugrasp_cli.frontiers.geometry import Plane
from occlugrasp_cli.grasping.collision import CollisionChecker, Obstacles, box_obstacles
from occlugrasp_cli.grasping.poses import gripper_for
from occlugrasp_cli.live.link import (
    KINDS,
    ExecutionStatus,
    GripperResult,
    JointState,
    LinkError,
    RobotInfo,
    RobotLink,
    Trajectory,
)
from occlugrasp_cli.live.safety import (
    Guard,
    NearView,
    SafetyError,
    SafetyOptions,
    Verdict,
    check_trajectory,
)
from occlugrasp_cli.robot import ArmGeometry, builtin_robot

from ..conftest import CAMERA_FRAME, MOUNT, Q_READY, SMALL

ROBOT = builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)
GRIPPER = gripper_for("panda", ROBOT.has_frame)
GEOMETRY = ArmGeometry.from_robot(ROBOT)
TCP = GRIPPER.tcp_frame
FLOOR = Plane(np.array([0.0, 0.0, 1.0]), 0.0, 0)  # z = 0: the robot's base stands on the table
OPTIONS = SafetyOptions()
BOX = ((0.55, 0.0, 0.25), (0.2, 0.2, 0.5))  # centre, size [m]: in the way of the hand swinging about joint 1
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MANY = settings(SETTINGS, max_examples=150)  # the random cases are short: cheap to brute-force
FEW = settings(SETTINGS, max_examples=20)


def position(q: np.ndarray, frame: str) -> np.ndarray:
    return ROBOT.T_world_frame(np.atleast_2d(q), frame)[:, :3, 3]


def line(q0: np.ndarray, q1: np.ndarray, duration: float, kind: str = "transit", **kw) -> Trajectory:
    return Trajectory(np.array([0.0, duration]), np.vstack([q0, q1]), kind, **kw)


def check(traj: Trajectory, q_now: np.ndarray = Q_READY, **kw) -> Verdict:
    return check_trajectory(traj, ROBOT, GRIPPER, q_now, **kw)


def moved(**joints: float) -> np.ndarray:
    """READY with some joints moved by the given amounts [rad] (``j1=0.2`` moves panda_joint1)."""
    q = Q_READY.copy()
    for name, delta in joints.items():
        q[int(name[1:]) - 1] += delta
    return q


def radius_about_base(frame: str) -> float:
    """Distance [m] of a frame's origin from joint 1's axis (world z) at READY."""
    return float(np.hypot(*position(Q_READY, frame)[0, :2]))


# ------------------------------------------------------------------------------ the brute-force checker


def brute_force(traj: Trajectory, table: Plane | None, *, strict: bool = False) -> list[str]:
    """Violations of the motion rules found by sampling the trajectory every 1 ms (and at its waypoints).

    With a small tolerance; ``strict`` instead demands a small margin inside every limit (1 % on speeds).
    """
    t = np.union1d(np.arange(0.0, traj.duration, 1e-3), traj.t_s)
    q = traj.at(t)
    problems = []
    lim = ROBOT.limits
    slack = -1.0 if strict else 1.0
    if np.any(q < lim.lower - (0 if strict else 1e-9)) or np.any(q > lim.upper + (0 if strict else 1e-9)):
        problems.append("position limit")
    dt = np.diff(t)
    if np.any(np.abs(np.diff(q, axis=0)) / dt[:, None] > lim.velocity + slack * 1e-6):
        problems.append("joint velocity")
    frame, limit = (
        (CAMERA_FRAME, OPTIONS.camera_speed) if traj.kind == "explore" else (TCP, OPTIONS.tool_speed)
    )
    top = limit * OPTIONS.speed_margin * (0.99 if strict else 1.0) + (0 if strict else 1e-6)
    p = position(q, frame)
    if np.max(np.linalg.norm(np.diff(p, axis=0), axis=1) / dt) > top:
        problems.append("speed")
    if table is not None:
        for f in (CAMERA_FRAME, TCP):
            if np.min(table.height(position(q, f))) < OPTIONS.table_clearance - slack * (
                1e-6 if strict else 1e-9
            ):
                problems.append(f"{f} height")
    return problems


def top_speed(traj: Trajectory) -> float:
    """Highest Cartesian speed [m/s] of the kind's frame at 1 ms."""
    t = np.union1d(np.arange(0.0, traj.duration, 1e-3), traj.t_s)
    frame = CAMERA_FRAME if traj.kind == "explore" else TCP
    p = position(traj.at(t), frame)
    return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)))


def lowest(traj: Trajectory, table: Plane) -> float:
    """Lowest height [m] of camera and tool point above the table at 1 ms."""
    q = traj.at(np.union1d(np.arange(0.0, traj.duration, 1e-3), traj.t_s))
    return float(min(np.min(table.height(position(q, f))) for f in (CAMERA_FRAME, TCP)))


# ------------------------------------------------------------------------------ hand-made cases


def test_a_slow_valid_trajectory_passes_with_table_and_map() -> None:
    traj = Trajectory(
        np.array([0.0, 2.0, 5.0]), np.vstack([Q_READY, moved(j1=0.1), moved(j1=0.2, j4=0.1)]), "explore"
    )
    checker = CollisionChecker(ROBOT, GEOMETRY, box_obstacles([((0.0, 0.6, 0.2), (0.1, 0.1, 0.1))]))
    verdict = check(traj, Q_READY + 0.01, table=FLOOR, checker=checker)
    assert verdict == Verdict(True, "", verdict.checked)
    assert verdict.checked == 1 + 10 + 10  # 0.1 rad per segment in 0.01 rad steps
    assert brute_force(traj, FLOOR) == []


def test_shape_and_finiteness() -> None:
    q2 = np.vstack([Q_READY, Q_READY])
    cases = {
        "K ≥ 2": Trajectory(np.array([0.0]), Q_READY[None], "transit"),
        "start at 0": Trajectory(np.array([0.1, 1.0]), q2, "transit"),
        "strictly increase": Trajectory(np.array([0.0, 1.0, 1.0]), np.vstack([q2, Q_READY]), "transit"),
        "got shape (2, 6)": Trajectory(np.array([0.0, 1.0]), q2[:, :6], "transit"),
        "not finite at point 1": Trajectory(
            np.array([0.0, 1.0]), np.vstack([Q_READY, Q_READY * np.nan]), "transit"
        ),
        "t_s is not finite": Trajectory(np.array([0.0, np.inf]), q2, "transit"),
        "allowed sphere 0": Trajectory(np.array([0.0, 1.0]), q2, "approach", allowed=((np.zeros(2), 0.1),)),
    }
    for expected, traj in cases.items():
        verdict = check(traj)
        assert not verdict.ok and expected in verdict.reason and verdict.checked == 0, (expected, verdict)
    assert check(Trajectory(np.array([1e-10, 1.0]), q2, "transit")).ok  # within 1e-9 of 0


def test_start_tolerance() -> None:
    verdict = check(line(moved(j2=0.15), moved(j2=0.15), 1.0))
    assert verdict == Verdict(
        False, "first point is 0.15 rad from the current joints (panda_joint2; tolerance 0.02)", 0
    )
    assert check(line(moved(j2=0.019), moved(j2=0.019), 1.0)).ok


def test_joint_position_limit_between_waypoints_is_named_with_its_time() -> None:
    upper = ROBOT.limits.upper[3]
    end = Q_READY.copy()
    end[3] = upper + 0.03
    traj = line(Q_READY, end, 60.0)  # slow: only the limit is broken
    verdict = check(traj)
    assert not verdict.ok
    assert verdict.reason.startswith("panda_joint4 at ") and "is outside [-3.072, -0.070]" in verdict.reason
    crossing = 60.0 * (upper - Q_READY[3]) / (end[3] - Q_READY[3])
    t = float(verdict.reason.split("t=")[1].split(" s")[0])
    assert crossing <= t <= crossing + 0.5  # the first dense sample past the limit, not the waypoint
    end[3] = upper
    assert check(line(Q_READY, end, 60.0)).ok  # exactly on the limit is inside


def test_joint_velocity() -> None:
    verdict = check(line(Q_READY, moved(j7=0.5), 0.1))  # 5 rad/s; the wrist joint's limit is 2.61
    assert verdict.reason == "panda_joint7 at 5.00 rad/s at t=0.00 s (limit 2.61 rad/s)"


def test_camera_speed_while_exploring() -> None:
    delta = 0.3
    too_fast = delta * radius_about_base(CAMERA_FRAME) / 0.07  # joint 1 turns every frame on a circle
    verdict = check(line(Q_READY, moved(j1=delta), too_fast, "explore"))
    assert not verdict.ok and verdict.reason.startswith("camera at 7.0 cm/s at t=")
    assert verdict.reason.endswith("(limit 5.0 cm/s)")
    within_margin = delta * radius_about_base(CAMERA_FRAME) / 0.0505
    assert check(line(Q_READY, moved(j1=delta), within_margin, "explore")).ok
    # The same motion is no problem for the tool point's 8 cm/s limit while exploring.
    assert check(line(Q_READY, moved(j1=delta), too_fast, "transit")).ok


def test_an_exploration_that_brings_the_camera_within_its_range_of_a_seen_surface_is_refused() -> None:
    q1 = moved(j2=0.2)  # the camera 11 cm forward
    slow = 0.2 * radius_about_base(CAMERA_FRAME) / 0.03
    T1 = ROBOT.T_world_camera(q1)

    def wall(at: float) -> NearView:
        """A seen surface across the view of the camera at q1, ``at`` [m] ahead of it (and what it hides)."""
        return NearView(lambda p: (p - T1[:3, 3]) @ T1[:3, 2] > at, SMALL, 0.35)

    verdict = check(line(Q_READY, q1, slow, "explore"), near=wall(0.25))
    assert not verdict.ok
    assert verdict.reason.startswith("the camera would come within its 35 cm minimum range of seen surfaces")
    assert check(line(Q_READY, q1, slow, "explore"), near=wall(0.6)).ok
    # Only exploring: a grasp comes close to its object on purpose.
    assert check(line(Q_READY, q1, slow, "transit"), near=wall(0.25)).ok


def test_a_camera_already_too_close_may_back_away_but_not_come_closer() -> None:
    T0 = ROBOT.T_world_camera(Q_READY)
    # A seen surface 0.3 m ahead of the camera where it is: a third of its near view behind it already.
    near = NearView(lambda p: (p - T0[:3, 3]) @ T0[:3, 2] > 0.3, SMALL, 0.35)
    slow = 0.2 * radius_about_base(CAMERA_FRAME) / 0.03
    assert check(line(Q_READY, moved(j2=-0.2), slow, "explore"), near=near).ok  # 10 cm back
    closer = check(line(Q_READY, moved(j2=0.2), slow, "explore"), near=near)  # 11 cm closer
    assert not closer.ok
    assert closer.reason.endswith("most 33 %)")


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "explore"])
def test_tool_speed_for_every_other_kind(kind: str) -> None:
    delta = 0.3
    duration = delta * radius_about_base(TCP) / 0.10
    verdict = check(line(Q_READY, moved(j1=delta), duration, kind))
    assert not verdict.ok and verdict.reason.startswith("panda_hand_tcp at 10.0 cm/s at t=")
    assert verdict.reason.endswith("(limit 8.0 cm/s)")


def test_table_clearance_at_the_waypoint() -> None:
    z = position(Q_READY, TCP)[0, 2]
    table = Plane(np.array([0.0, 0.0, 1.0]), -(z - 0.004), 0)  # the tool point 4 mm above
    verdict = check(line(Q_READY, moved(j1=0.1), 5.0), table=table)
    assert not verdict.ok
    assert verdict.reason == "panda_hand_tcp 0.4 cm above the table at t=0.00 s (least 1.0 cm)"
    assert check(line(Q_READY, moved(j1=0.1), 5.0)).ok  # without a table: no clearance check


def test_a_dip_below_the_table_between_free_waypoints_is_caught() -> None:
    d = np.array([0.0, 0.63, -0.13, -0.79, 0.05, -0.78, 0.0])  # this swing dips 8 cm between its ends
    q0, q1 = Q_READY - d, Q_READY + d
    traj = line(q0, q1, 40.0)
    low = lowest(traj, FLOOR)
    ends = min(float(np.min(FLOOR.height(position(np.vstack([q0, q1]), f)))) for f in (CAMERA_FRAME, TCP))
    assert ends > low + 0.05
    table = Plane(np.array([0.0, 0.0, 1.0]), -(low - 0.005), 0)  # 5 mm under the lowest point
    verdict = check(traj, q0, table=table)
    assert not verdict.ok and re.fullmatch(
        r"camera 0\.\d cm above the table at t=\d+\.\d\d s \(least 1\.0 cm\)", verdict.reason
    )
    assert 0.0 < float(verdict.reason.split("t=")[1].split(" s")[0]) < 40.0
    assert check(traj, q0, table=Plane(table.normal, table.d + 0.006, 0)).ok


def test_a_box_crossed_between_free_waypoints_is_caught() -> None:
    checker = CollisionChecker(ROBOT, GEOMETRY, box_obstacles([BOX]))
    left, right = moved(j1=-0.8), moved(j1=0.8)
    assert checker.is_free(left) and checker.is_free(right)
    traj = Trajectory(np.array([0.0, 30.0]), np.vstack([left, right]), "transit")
    verdict = check(traj, left, checker=checker)
    assert not verdict.ok and " hits box 0 at (" in verdict.reason
    t = float(verdict.reason.split("t=")[1].split(" s")[0])
    assert 0.0 < t < 30.0
    assert check(traj, left).ok  # the box is the only problem


def test_allowed_spheres_only_on_an_approach_and_its_retreat() -> None:
    sphere = ((np.array([0.5, 0.0, 0.3]), 0.05),)
    for kind in ("explore", "transit", "carry"):
        verdict = check(line(Q_READY, moved(j1=0.01), 2.0, kind, allowed=sphere))
        assert not verdict.ok and verdict.reason.startswith(
            "only an approach or its retreat may enter the target's neighbourhood"
        ), kind
    for kind in ("approach", "retreat"):
        assert check(line(Q_READY, moved(j1=0.01), 2.0, kind, allowed=sphere)).ok, kind


def block_map(centre: np.ndarray, cell: float = 0.02, cells: int = 3) -> Obstacles:
    """A map of one occupied block of ``cells``³ cells around ``centre`` [m] (an octree like the real map's)."""
    origin = np.floor(centre / cell).astype(np.int64) - cells // 2
    grid = np.ones((cells, cells, cells), dtype=bool)
    return Obstacles((), cell, grid, origin).carved(())  # carving nothing builds the map's octree


def test_an_approach_may_enter_its_carved_sphere_but_nothing_else() -> None:
    grasp = moved(j2=0.25, j4=0.1)  # the tool point 8 cm lower and 4 cm further out
    target = position(grasp, TCP)[0]
    checker = CollisionChecker(ROBOT, GEOMETRY, block_map(target))
    assert checker.is_free(Q_READY) and not checker.is_free(grasp)
    traj = line(Q_READY, grasp, 5.0, "approach")
    plain = check(traj, checker=checker)
    assert not plain.ok and "hits the map at (" in plain.reason
    carved = line(Q_READY, grasp, 5.0, "approach", allowed=((target, 0.06),))
    assert check(carved, checker=checker).ok
    assert check(carved, checker=checker).ok  # again, from the cache
    elsewhere = line(Q_READY, grasp, 5.0, "approach", allowed=((target + np.array([0.0, 0.3, 0.0]), 0.06),))
    verdict = check(elsewhere, checker=checker)
    assert not verdict.ok and "hits the map at (" in verdict.reason
    # Carving a map leaves the other obstacles: a box where the palm goes still counts.
    both = CollisionChecker(
        ROBOT,
        GEOMETRY,
        checker.obstacles + box_obstacles([(target + np.array([0.0, 0.0, 0.07]), (0.03, 0.03, 0.03))]),
    )
    verdict = check(carved, checker=both)
    assert not verdict.ok and "hits box 0" in verdict.reason


@pytest.mark.parametrize(
    "name", ["camera_speed", "tool_speed", "start_tolerance", "table_clearance", "resolution", "speed_margin"]
)
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), "fast", True])
def test_options_refuse_impossible_values(name: str, value: object) -> None:
    with pytest.raises(SafetyError, match=f"safety option {name} must be a finite number > 0"):
        SafetyOptions(**{name: value})
    assert isinstance(SafetyError("x"), LinkError)


def test_misuse_raises() -> None:
    traj = line(Q_READY, Q_READY, 1.0)
    with pytest.raises(SafetyError, match="camera frame"):
        check_trajectory(traj, builtin_robot("panda"), GRIPPER, Q_READY)
    with pytest.raises(SafetyError, match="current joints must be 7 finite angles"):
        check(traj, Q_READY[:6])
    with pytest.raises(SafetyError, match="current joints must be 7 finite angles"):
        check(traj, Q_READY * np.nan)


# ------------------------------------------------------------------------------ properties


@st.composite
def random_trajectories(draw: st.DrawFn) -> tuple[Trajectory, np.ndarray, Plane | None]:
    """Waypoints near READY with random durations (many too fast), a current pose near the first
    point, and maybe a table at a random height."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    k = draw(st.integers(2, 5))
    scale = draw(st.sampled_from([0.01, 0.05, 0.2, 0.6]))
    q = Q_READY + scale * rng.uniform(-1, 1, (k, 7))
    q[0] = Q_READY
    steps = [draw(st.floats(0.02, 3.0)) for _ in range(k - 1)]
    t = np.concatenate([[0.0], np.cumsum(steps)])
    kind = draw(st.sampled_from(KINDS))
    q_now = Q_READY + draw(st.sampled_from([0.0, 0.005, 0.03])) * rng.uniform(-1, 1, 7)
    table = None
    if draw(st.booleans()):
        table = Plane(np.array([0.0, 0.0, 1.0]), -draw(st.floats(0.15, 0.45)), 0)  # around the hand's height
    return Trajectory(t, q, kind), q_now, table


@st.composite
def adversarial_trajectories(draw: st.DrawFn) -> tuple[Trajectory, np.ndarray, Plane | None]:
    """Far apart and quick; a waypoint just beyond (or within) a joint limit; timing or a table
    right at the limit of what is allowed."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(KINDS))
    case = draw(st.sampled_from(["far", "limit", "timing", "table"]))
    if case == "far":
        end = np.clip(Q_READY + rng.uniform(-2, 2, 7), ROBOT.limits.lower, ROBOT.limits.upper)
        return line(Q_READY, end, draw(st.floats(0.05, 1.0)), kind), Q_READY, None
    if case == "limit":
        j = draw(st.integers(0, 6))
        upper = draw(st.booleans())
        bound = ROBOT.limits.upper[j] if upper else ROBOT.limits.lower[j]
        inward = -1.0 if upper else 1.0
        start = Q_READY.copy()
        start[j] = bound + inward * 0.05
        end = start.copy()
        end[j] = bound - inward * draw(st.floats(-1e-3, 1e-3))
        return line(start, end, 2.0, kind), start, None
    q = Q_READY + 0.1 * rng.uniform(-1, 1, (draw(st.integers(2, 4)), 7))
    q[0] = Q_READY
    traj = Trajectory(np.arange(len(q), dtype=float), q, kind)
    if case == "timing":  # scale time so the top speed is right around the limit with its margin
        limit = OPTIONS.camera_speed if kind == "explore" else OPTIONS.tool_speed
        factor = draw(st.floats(0.98, 1.02))
        stretch = top_speed(traj) / (limit * OPTIONS.speed_margin * factor)
        return Trajectory(traj.t_s * stretch, q, kind), Q_READY, None
    slow = Trajectory(traj.t_s * 8.0, q, kind)
    low = lowest(slow, FLOOR)
    offset = draw(st.floats(-1e-4, 1e-4))
    return slow, Q_READY, Plane(np.array([0.0, 0.0, 1.0]), -(low - OPTIONS.table_clearance + offset), 0)


def assert_sound(traj: Trajectory, q_now: np.ndarray, table: Plane | None) -> Verdict:
    """A pass is safe at every millisecond; and a trajectory a margin inside every limit passes."""
    verdict = check(traj, q_now, table=table)
    started = np.max(np.abs(traj.q[0] - q_now)) <= OPTIONS.start_tolerance
    if verdict.ok:
        assert brute_force(traj, table) == [], verdict
        assert started
    else:
        assert verdict.reason and "\n" not in verdict.reason and verdict.checked >= 0
        assert not (started and brute_force(traj, table, strict=True) == []), verdict
    return verdict


@MANY
@given(random_trajectories())
def test_random_trajectories_that_pass_are_safe_at_every_millisecond(case) -> None:
    assert_sound(*case)


@SETTINGS
@given(adversarial_trajectories())
def test_adversarial_trajectories_that_pass_are_safe_at_every_millisecond(case) -> None:
    traj, q_now, table = case
    verdict = assert_sound(traj, q_now, table)
    lim = ROBOT.limits
    if np.any(traj.q > lim.upper) or np.any(traj.q < lim.lower):
        assert not verdict.ok and "is outside" in verdict.reason


@dataclass
class RecordingLink:
    """A link that only records what it is sent."""

    sent: list[Trajectory] = field(default_factory=list)

    def describe(self) -> RobotInfo:
        return RobotInfo("test:", ROBOT, GRIPPER, SMALL, 30.0, CAMERA_FRAME, ROBOT.joint_names)

    def now_ns(self) -> int:
        return 0

    def joint_states(self) -> list[JointState]:
        return []

    def frames(self) -> list:
        return []

    def execute(self, trajectory: Trajectory) -> None:
        self.sent.append(trajectory)

    def wait(self, timeout_s: float) -> ExecutionStatus:
        return ExecutionStatus("idle", 0.0, Q_READY)

    def gripper(self, close: bool) -> GripperResult:
        return GripperResult(True, 0.08, False)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


@FEW
@given(st.lists(st.one_of(random_trajectories(), adversarial_trajectories()), min_size=1, max_size=4))
def test_the_guard_never_sends_a_refused_trajectory(cases) -> None:
    link = RecordingLink()
    assert isinstance(link, RobotLink)
    guard = Guard(link, ROBOT, GRIPPER)
    expected_sent, expected_refused = [], []
    for traj, q_now, table in cases:
        guard.set_world(table, None)
        verdict = guard.execute(traj, q_now)
        assert verdict == guard.check(traj, q_now)
        (expected_sent if verdict.ok else expected_refused).append(traj)
    assert [id(t) for t in link.sent] == [id(t) for t in expected_sent]
    assert [id(t) for t, _ in guard.refused] == [id(t) for t in expected_refused]
    assert all(not v.ok and v.reason for _, v in guard.refused)


def test_the_guard_checks_against_its_world() -> None:
    link = RecordingLink()
    guard = Guard(link, ROBOT, GRIPPER)
    traj = Trajectory(np.array([0.0, 30.0]), np.vstack([moved(j1=-0.8), moved(j1=0.8)]), "transit")
    assert guard.execute(traj, traj.q[0]).ok and link.sent == [traj]
    guard.set_world(FLOOR, CollisionChecker(ROBOT, GEOMETRY, box_obstacles([BOX])))
    verdict = guard.execute(traj, traj.q[0])
    assert not verdict.ok and "hits box 0" in verdict.reason
    assert link.sent == [traj] and guard.refused == [(traj, verdict)]
    with pytest.raises(SafetyError, match="camera frame"):
        Guard(link, builtin_robot("panda"), GRIPPER)
