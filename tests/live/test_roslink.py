"""RosbridgeLink against `sim serve`'s server: the same client a real robot is driven with, on loopback."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occlugrasp_cli.live import RunOptions, Trajectory, run
from occlugrasp_cli.live.link import ExecutionStatus, LinkError
from occlugrasp_cli.live.links import load_robot_config
from occlugrasp_cli.live.roslink import RobotConfig, RosbridgeLink
from occlugrasp_cli.live.simserve import SimServer
from occlugrasp_cli.rosbridge.server import RosbridgeServer

from ..waiting import until
from .test_run import options, tiny_pantry

CONFIG = RobotConfig(camera_rate_hz=25.0, connect_timeout_s=10.0, state_timeout_s=0.5)


def _still(sim: SimServer) -> bool:
    """Whether the served arm stays put over 0.2 s."""
    before = sim.link.position
    time.sleep(0.2)
    return bool(np.array_equal(sim.link.position, before))


@pytest.fixture()
def served() -> Iterator[tuple[SimServer, RosbridgeLink]]:
    with SimServer(tiny_pantry(), 0, speed=4.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", CONFIG)
        yield sim, link
        link.close()


def test_it_describes_the_robot_and_poses_frames(served) -> None:
    sim, link = served
    info = link.describe()
    assert info.robot.joint_names == sim.link.robot.joint_names
    assert info.camera_frame_id == sim.info.camera_frame_id
    assert info.intrinsics.width == 160 and info.reported_joints == sim.info.reported_joints
    time.sleep(1.0)
    frames = link.frames()
    assert frames and link.joint_states()
    f = frames[-1]
    # The camera pose from the joints and the mount read from /tf_static: the simulator's own.
    np.testing.assert_allclose(f.T_world_camera, sim.link.robot.T_world_camera(f.joints), atol=1e-6)


def test_a_trajectory_runs_and_a_stale_or_far_one_is_not_sent(served) -> None:
    sim, link = served
    q0 = sim.link.position
    far = Trajectory(np.array([0.0, 1.0]), np.stack([q0 + 0.1, q0 + 0.2]), "explore")
    with pytest.raises(LinkError, match=r"starts 0\.100 rad from the current joints"):
        link.execute(far)
    traj = Trajectory(np.array([0.0, 1.0]), np.stack([q0, q0 + 0.05]), "explore")
    link.execute(traj)
    status = link.wait(10.0)
    assert status.state == "succeeded", status.reason
    np.testing.assert_allclose(sim.link.position, q0 + 0.05, atol=1e-9)


def _goals_after(sim: SimServer, t: float) -> list[dict]:
    """The trajectory goals the server received after monotonic time ``t``."""
    return [m for when, m in list(sim.server.log) if when > t and m.get("op") == "send_action_goal"]


def _ops_after(sim: SimServer, t: float) -> list[str]:
    return [m["op"] for when, m in list(sim.server.log) if when > t]


def _is_hold(m: dict) -> bool:
    """Whether a message the server received is a stop's hold: one point, at rest."""
    traj = (m.get("args") or {}).get("trajectory") if m["op"] == "send_action_goal" else m.get("msg")
    points = (traj or {}).get("points") or []
    return len(points) == 1 and not any(points[0]["velocities"])


def _commands_after(sim: SimServer, t: float) -> list[dict]:
    """What the server received after ``t`` that is not a stop (a cancel or a hold)."""
    out = []
    for when, m in list(sim.server.log):
        if when > t and m["op"] != "cancel_action_goal" and not _is_hold(m):
            out.append(m)
    return out


def _long(sim: SimServer) -> Trajectory:
    q0 = sim.link.position
    return Trajectory(np.array([0.0, 30.0]), np.stack([q0, q0 + 0.3]), "explore")


def _events(link: RosbridgeLink, since: float) -> list[str]:
    return [what for when, what in link.events if when >= since]


def test_a_dropped_control_connection_stops_the_arm_through_the_stop_connection(served) -> None:
    sim, link = served
    sim.server.cancel_goals_of_lost_clients = False  # as some rosbridge versions: the client must stop it
    link.execute(_long(sim))
    assert link.wait(0.5).state == "running"
    t_drop = time.monotonic()
    assert sim.server.drop_connections(subscribed_to=CONFIG.joint_states) == 1  # the control connection
    status = link.wait(5.0)
    assert status.state == "fault" and "the control connection closed" in status.reason, status
    # The goal's connection is gone (no cancel possible): the hold goes on the stop connection.
    assert _events(link, t_drop)[:2] == ["lost control", "hold sent"]
    assert until(lambda: sim.stops and sim.stops[-1][0] > t_drop)  # the served arm was stopped ...
    assert sim.stops[-1][1] == "preempted"  # ... by the hold, a one-point trajectory at the arm
    (hold,) = [g for g in _goals_after(sim, t_drop)]
    (point,) = hold["args"]["trajectory"]["points"]
    np.testing.assert_allclose(point["positions"], sim.link.position, atol=0.02)
    assert until(lambda: _still(sim))


def test_a_dropped_camera_connection_cancels_the_goal_then_holds(served) -> None:
    sim, link = served
    link.execute(_long(sim))
    assert link.wait(0.5).state == "running"
    t_drop = time.monotonic()
    assert sim.server.drop_connections(subscribed_to=CONFIG.depth) == 1
    status = link.wait(5.0)
    assert status.state == "fault" and "the camera connection closed" in status.reason, status
    assert _events(link, t_drop)[:3] == ["lost camera", "cancel sent", "hold sent"]
    # The server got them in that order: the cancel (control connection), then the hold goal (stop).
    assert until(lambda: len(_ops_after(sim, t_drop)) >= 2)
    assert _ops_after(sim, t_drop)[:2] == ["cancel_action_goal", "send_action_goal"]
    assert until(lambda: _still(sim))


def test_after_a_reconnect_nothing_is_sent_until_the_state_is_fresh_and_read(served) -> None:
    sim, link = served
    old = _long(sim)
    link.execute(old)
    assert link.wait(0.5).state == "running"
    t_drop = time.monotonic()
    sim.server.drop_connections()
    assert link.wait(5.0).state == "fault"
    assert until(lambda: "reconnected" in _events(link, t_drop), 10)
    assert until(lambda: _still(sim))
    here = sim.link.position
    fresh = Trajectory(np.array([0.0, 0.5]), np.stack([here, here + 0.01]), "explore")
    # Back, with fresh joint states coming, but the loop has not read them: nothing goes.
    with pytest.raises(LinkError, match="since the link was connected again"):
        link.execute(fresh)
    assert link.gripper(close=True).reason.startswith("not sent: ")
    # The loop syncs (and would plan from there) ...
    assert until(lambda: (link.joint_states(), link.usable())[1] is None)
    with pytest.raises(LinkError, match="was sent before"):  # ... the old trajectory is never resent
        link.execute(old)
    assert _commands_after(sim, t_drop) == []  # nothing but the stop reached the server since the drop
    link.execute(fresh)  # ... a new one from where the arm is goes
    assert link.wait(10.0).state == "succeeded"
    (sent,) = _commands_after(sim, t_drop)
    np.testing.assert_allclose(sent["args"]["trajectory"]["points"][0]["positions"], here, atol=1e-9)


def test_commands_during_an_outage_are_never_replayed(served) -> None:
    sim, link = served
    link.execute(_long(sim))
    assert link.wait(0.3).state == "running"
    sim.server.refuse_connections = True
    t_drop = time.monotonic()
    sim.server.drop_connections()
    assert link.wait(5.0).state == "fault"
    assert until(lambda: sim.server.connections == 0)
    q = sim.link.position
    for k in range(5):  # the loop goes on asking while the robot is unreachable: every one refused
        with pytest.raises(LinkError, match="not sent"):
            link.execute(Trajectory(np.array([0.0, 1.0]), np.stack([q, q + 0.01 * k]), "explore"))
        assert not link.gripper(close=k % 2 == 0).ok
        link.stop()
    time.sleep(1.5)  # the link tries to connect again meanwhile (refused)
    sim.server.refuse_connections = False
    assert until(lambda: "reconnected" in _events(link, t_drop), 10)
    assert until(lambda: (link.joint_states(), link.usable())[1] is None)
    t_back = next(when for when, what in link.events if when > t_drop and what == "reconnected")
    time.sleep(0.5)  # whatever a client had queued would arrive on connecting
    # Stale commands that reached the server: none. Since the drop only the stop, as it happened.
    assert _commands_after(sim, t_drop) == []
    assert _ops_after(sim, t_back) == []
    assert link.wait(0.0).state == "fault"


def test_a_stalled_goal_is_stopped_when_its_time_is_up() -> None:
    config = RobotConfig(camera_rate_hz=25.0, state_timeout_s=0.5, goal_margin_s=1.0)
    with SimServer(tiny_pantry(), 0, speed=1.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", config)
        try:
            sim.faults.stall = True
            q0 = sim.link.position
            link.execute(Trajectory(np.array([0.0, 0.5]), np.stack([q0, q0 + 0.01]), "explore"))
            status = link.wait(10.0)
            assert status.state == "fault" and "ran 1 s past its 0.5 s: stalled" in status.reason
            assert until(lambda: sim.server.received.get("cancel_action_goal", 0) == 1)
            # The goal, then the stop (an empty goal, on a connection of its own: it may arrive after the cancel).
            assert until(lambda: sim.server.received.get("send_action_goal", 0) == 2)
        finally:
            link.close()


def test_stale_joint_states_stop_the_arm_and_nothing_is_sent(served) -> None:
    sim, link = served
    q0 = sim.link.position
    link.execute(Trajectory(np.array([0.0, 30.0]), np.stack([q0, q0 + 0.3]), "explore"))
    assert link.wait(0.3).state == "running"
    sim.faults.mute_joints = True
    status = link.wait(5.0)
    assert status.state == "fault" and "joint states stopped arriving" in status.reason
    assert until(lambda: _still(sim))  # the stop reached the arm
    stopped = sim.link.position
    with pytest.raises(LinkError, match="the joint state is stale"):
        link.execute(Trajectory(np.array([0.0, 1.0]), np.stack([stopped, stopped]), "explore"))


def test_malformed_messages_from_the_robot_are_survived(served) -> None:
    sim, link = served
    sim.faults.garbage = True
    link.joint_states(), link.frames()
    time.sleep(1.0)
    states, frames = link.joint_states(), link.frames()
    assert len(states) > 50 and frames  # the good ones still come through
    assert link.dropped_frames > 0  # the bad ones are counted, not fatal
    assert link.unexpected > 50  # and logged: the bad joint states too
    q0 = sim.link.position
    link.execute(Trajectory(np.array([0.0, 0.5]), np.stack([q0, q0 + 0.02]), "explore"))
    assert link.wait(10.0).state == "succeeded"


def test_a_slow_network_delays_everything_but_breaks_nothing(served) -> None:
    sim, link = served
    sim.faults.delay_s = 0.2  # [s] each way from the robot: states, frames and results come late
    time.sleep(0.5)
    link.joint_states(), link.frames()
    time.sleep(1.0)
    states = link.joint_states()
    assert len(states) > 50 and link.frames()  # still at their rates ...
    stamps = [s.stamp_ns for s in states]
    assert stamps == sorted(stamps) and np.all(np.diff(stamps) == 10_000_000)  # ... in order, none lost
    assert link.usable() is None  # late is not stale: they keep coming
    q0 = sim.link.position
    link.execute(Trajectory(np.array([0.0, 2.0]), np.stack([q0, q0 + 0.02]), "explore"))
    assert link.wait(10.0).state == "succeeded"
    np.testing.assert_allclose(sim.link.position, q0 + 0.02, atol=1e-9)


def test_the_loop_grasps_over_rosbridge(tmp_path: Path) -> None:
    with SimServer(tiny_pantry(), 0, speed=4.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", CONFIG)
        try:
            # Robot time runs in real time here (×4), computing included: a loaded machine needs more of it.
            result = run(link, options(budget=120.0), tmp_path / "out")
        finally:
            link.close()
    assert result.doc["grasped"] == 1, result.doc["attempts"]
    assert [o["outcome"] for o in sim.outcomes] == ["grasped"]
    assert (tmp_path / "out" / "session" / "metadata.yaml").exists()


def test_the_robot_model_comes_from_robot_description(served) -> None:
    sim, link = served
    assert CONFIG.robot is None  # the robot file names no robot: the URDF the robot publishes
    robot = link.describe().robot
    assert robot.name == "panda" and robot.joint_names == sim.link.robot.joint_names
    assert robot.tip_link == sim.link.robot.tip_link  # a built-in robot's name brings its arm chain
    q = sim.link.position
    np.testing.assert_allclose(robot.T_world_camera(q), sim.link.robot.T_world_camera(q), atol=1e-9)


def test_no_robot_description_is_a_one_line_error() -> None:
    with RosbridgeServer() as server:  # a robot that publishes no /robot_description
        uri = f"rosbridge://127.0.0.1:{server.port}"
        with pytest.raises(LinkError, match=r"no robot description on /robot_description within 0\.5 s"):
            RosbridgeLink(uri, RobotConfig(connect_timeout_s=0.5))


TOPIC = replace(CONFIG, trajectory_mode="topic", gripper="gripper_command")


@pytest.fixture()
def topic_mode() -> Iterator[tuple[SimServer, RosbridgeLink]]:
    with SimServer(tiny_pantry(), 0, speed=4.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", TOPIC)
        yield sim, link
        link.close()


def test_what_the_controller_gets_starts_and_ends_at_rest_and_has_no_repeated_points(served) -> None:
    sim, link = served
    q0 = sim.link.position
    t_s = np.array([0.0, 0.5, 0.5, 1.0, 1.5])  # a repeat (the same time and place) in the middle
    q = np.stack([q0, q0 + 0.01, q0 + 0.01, q0 + 0.03, q0 + 0.04])
    t_sent = time.monotonic()
    link.execute(Trajectory(t_s, q, "explore"))
    assert link.wait(10.0).state == "succeeded"
    (goal,) = _goals_after(sim, t_sent)
    points = goal["args"]["trajectory"]["points"]
    assert len(points) == 4
    assert not any(points[0]["velocities"]) and not any(points[-1]["velocities"])
    assert any(points[2]["velocities"])  # between the ends it moves (a repeat's own is not finite: 0)
    # A trajectory whose times go back is not sent: the controller would refuse it.
    here = sim.link.position
    link.execute(Trajectory(np.array([0.0, 1.0, 0.5]), np.stack([here, here + 0.01, here + 0.02]), "explore"))
    status = link.wait(1.0)
    assert status.state == "fault" and "times do not increase at point 2" in status.reason
    assert _goals_after(sim, t_sent) == [goal]


def test_topic_mode_runs_a_trajectory_followed_by_the_joint_states(topic_mode) -> None:
    sim, link = topic_mode
    q0 = sim.link.position
    link.execute(Trajectory(np.array([0.0, 4.0]), np.stack([q0, q0 + 0.05]), "explore"))
    assert link.wait(0.3).state == "running"  # 1.2 s of the served arm's 4 s
    status = link.wait(10.0)
    assert status.state == "succeeded", status.reason
    # Succeeded: its time is up and the joints are within the tolerance of its end (and get there).
    np.testing.assert_allclose(status.q, q0 + 0.05, atol=TOPIC.start_tolerance)
    assert until(lambda: np.allclose(sim.link.position, q0 + 0.05, atol=1e-9))
    assert sim.server.received.get("send_action_goal", 0) == 0  # messages on the topic, no goals
    (msg,) = [m for _, m in sim.server.log if m["op"] == "publish" and m["topic"] == TOPIC.trajectory_topic]
    assert len(msg["msg"]["points"]) == 2


def test_topic_mode_stops_with_a_hold_on_the_topic(topic_mode) -> None:
    sim, link = topic_mode
    sim.server.cancel_goals_of_lost_clients = False
    link.execute(_long(sim))
    assert link.wait(0.5).state == "running"
    t_drop = time.monotonic()
    sim.server.drop_connections(subscribed_to=TOPIC.joint_states)
    assert link.wait(5.0).state == "fault"
    assert _events(link, t_drop)[:2] == ["lost control", "hold sent"]
    assert until(lambda: sim.stops and sim.stops[-1][0] > t_drop)
    assert sim.stops[-1][1] == "preempted" and until(lambda: _still(sim))


def test_topic_mode_refused_trajectory_is_a_stalled_fault() -> None:
    config = replace(TOPIC, goal_margin_s=0.5)
    with SimServer(tiny_pantry(), 0, speed=4.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", config)
        try:
            q0 = sim.link.position
            # The controller ignores a message it can't follow (here: beyond the joint limits) and can't say so.
            beyond = q0 + np.array([0, 0, 0, 0, 0, 0, 10.0])
            link.execute(Trajectory(np.array([0.0, 0.5]), np.stack([q0, beyond]), "explore"))
            status = link.wait(10.0)
            assert status.state == "fault" and "stalled" in status.reason
            np.testing.assert_allclose(
                sim.link.position, q0, atol=0.02
            )  # only the hold moved it, if anything
        finally:
            link.close()


def test_the_loop_grasps_over_rosbridge_with_topic_trajectories_and_gripper_command(tmp_path: Path) -> None:
    with SimServer(tiny_pantry(), 0, speed=4.0) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", TOPIC)
        try:
            # Robot time runs in real time here (×4), computing included: a loaded machine needs more of it.
            result = run(link, options(budget=120.0), tmp_path / "out")
        finally:
            link.close()
    assert result.doc["grasped"] == 1, result.doc["attempts"]
    assert [o["outcome"] for o in sim.outcomes] == ["grasped"]
    assert sim.server.received.get("send_action_goal", 0) == sum(
        1 for _, m in sim.server.log if m.get("action") == TOPIC.gripper_action
    )  # every goal was the gripper's: the trajectories went on the topic


def test_no_server_is_a_one_line_error() -> None:
    with pytest.raises(LinkError, match=r"no rosbridge server answers at rosbridge://127\.0\.0\.1:1"):
        RosbridgeLink("rosbridge://127.0.0.1:1", RobotConfig(connect_timeout_s=1.0))


def test_robot_settings_are_checked() -> None:
    with pytest.raises(LinkError, match="state_timeout_s must be a finite number > 0"):
        RobotConfig(state_timeout_s=0)
    with pytest.raises(LinkError, match="depth must be a non-empty name"):
        RobotConfig(depth="")
    for bad in ("no spaces allowed", "/a//b", "/joint_states/", "/1st", "/a-b"):
        with pytest.raises(LinkError, match="must be a ROS 2 name"):
            RobotConfig(joint_states=bad)
    for good in ("/joint_states", "joint_states", "~/depth", "/fr3_arm_controller/follow_joint_trajectory"):
        assert RobotConfig(trajectory_action=good).trajectory_action == good
    assert isinstance(RunOptions(), RunOptions)


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[2] / "examples" / "robots").glob("*")))
def test_the_shipped_robot_files_load(path: Path) -> None:
    assert isinstance(load_robot_config(path), RobotConfig)


@pytest.mark.parametrize(
    ("text", "suffix", "needle"),
    [
        ("robot = 'panda'\nspeed = 3\n", ".toml", "unknown settings speed"),
        ("robot = \n", ".toml", "not valid TOML"),
        ("{", ".json", "not valid JSON"),
        ("[1]", ".json", "must hold a table"),
        ("state_timeout_s = -1\n", ".toml", "state_timeout_s must be a finite number > 0"),
        ("trajectory_mode = 'ros1'\n", ".toml", "trajectory_mode = 'ros1' is unknown; valid: action, topic"),
        ('{"gripper": "robotiq"}', ".json", "gripper = 'robotiq' is unknown; valid: franka, gripper_command"),
        (
            '{"camera_compression": "png"}',
            ".json",
            "camera_compression = 'png' is unknown; valid: none, cbor",
        ),
        ("reconnect = 1\n", ".toml", "reconnect must be true or false"),
        ("robot = ''\n", ".toml", "robot must be a non-empty name"),
    ],
)
def test_bad_robot_files(tmp_path: Path, text: str, suffix: str, needle: str) -> None:
    path = tmp_path / f"robot{suffix}"
    path.write_text(text)
    with pytest.raises(LinkError, match=needle):
        load_robot_config(path)


def test_a_toml_robot_file_before_python_3_11_is_a_one_line_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("robot = 'panda'\n")
    monkeypatch.setattr(sys, "version_info", (3, 10, 14))
    with pytest.raises(LinkError, match=r"is TOML, which needs Python 3\.11 or later.*as JSON"):
        load_robot_config(path)
    json_path = tmp_path / "robot.json"
    json_path.write_text('{"robot": "panda"}')
    assert load_robot_config(json_path).robot == "panda"


def _finished(link: RosbridgeLink, timeout_s: float) -> ExecutionStatus:
    """The execution's status once it has ended (or ``timeout_s`` [s] passed)."""
    end = time.monotonic() + timeout_s
    status = link.wait(0.0)
    while not status.done and time.monotonic() < end:
        status = link.wait(0.05)
    return status


FAULTS = ("none", "garbage", "stall", "mute", "delay", "drop", "drop control", "drop camera")


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    offsets=st.lists(st.floats(-2.5, 2.5), min_size=7, max_size=7),
    fault=st.sampled_from(FAULTS),
    after_s=st.floats(0.0, 0.3),
)
def test_under_random_link_faults_no_command_outside_the_limits_is_accepted(
    shared, offsets, fault, after_s
) -> None:
    """Random goals (some beyond the limits, some not starting at the arm) under a random fault,
    injected ``after_s`` into the trajectory: every trajectory the served controller accepts lies
    within the joint limits, the arm stays within them, and a goal beyond them moves nothing."""
    sim, link = shared
    # From rest: the last example's stop may still be settling (after muted joint states, its
    # hold is the newest state the link has, which the arm had moved on from).
    assert until(lambda: _still(sim), 15)
    # As the loop does: read the state; commands go only once the link takes them again.
    assert until(lambda: (link.joint_states(), link.usable())[1] is None, 15), link.usable()
    robot = sim.link.robot
    lo, hi = robot.limits.lower, robot.limits.upper
    accepted = len(sim.accepted)
    sim.faults.garbage, sim.faults.stall = fault == "garbage", fault == "stall"
    sim.faults.delay_s = 0.1 if fault == "delay" else 0.0
    q0 = sim.link.position
    q1 = q0 + np.asarray(offsets)
    try:
        try:
            link.execute(Trajectory(np.array([0.0, 0.3]), np.stack([q0, q1]), "explore"))
        except LinkError as err:  # refused by the link (a connection went down again meanwhile)
            assert "not sent" in str(err)
            return
        time.sleep(after_s)
        sim.faults.mute_joints = fault == "mute"
        if fault.startswith("drop"):
            topic = {"drop": None, "drop control": CONFIG.joint_states, "drop camera": CONFIG.depth}[fault]
            sim.server.drop_connections(subscribed_to=topic)
        status = _finished(link, 5.0)
    finally:
        sim.faults.garbage = sim.faults.stall = sim.faults.mute_joints = False
        sim.faults.delay_s = 0.0
    for traj in sim.accepted[accepted:]:
        assert np.all(traj.q >= lo - 1e-9) and np.all(traj.q <= hi + 1e-9)
    q = sim.link.position
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    if not bool(np.all(q1 >= lo) and np.all(q1 <= hi)):  # refused (or stopped): it never moved
        assert status.state == "fault", status
        np.testing.assert_allclose(q, q0, atol=1e-6)
    if status.state == "running":
        link.stop()


@pytest.fixture(scope="module")
def shared() -> Iterator[tuple[SimServer, RosbridgeLink]]:
    with SimServer(tiny_pantry(), 0, speed=8.0) as sim:
        link = RosbridgeLink(
            f"rosbridge://127.0.0.1:{sim.server.port}",
            replace(CONFIG, goal_margin_s=0.5, frame_timeout_s=5.0),
        )
        yield sim, link
        link.close()


def test_an_aborted_gripper_command_with_the_fingers_apart_holds_nothing() -> None:
    from occlugrasp_cli.live.rosgoals import gripper_result

    apart = {"position": 0.04, "effort": 0.0, "stalled": False, "reached_goal": False}
    succeeded = {"op": "action_result", "result": True, "status": 4, "values": apart}
    assert gripper_result("gripper_command", succeeded, True, 0.08).holding  # stopped on something
    aborted = {**succeeded, "status": 6}  # e.g. refused while the arm still moved: the fingers never closed
    assert not gripper_result("gripper_command", aborted, True, 0.08).holding
    stalled = {**aborted, "values": {**apart, "stalled": True}}  # a controller that aborts on a stall
    assert gripper_result("gripper_command", stalled, True, 0.08).holding
