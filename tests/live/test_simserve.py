"""`sim serve`'s server: a simulated trial over the rosbridge protocol, driven with roslibpy."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import roslibpy

from occlugrasp_cli.live import Trajectory
from occlugrasp_cli.live.links import load_robot_config
from occlugrasp_cli.live.roslink import RosbridgeLink
from occlugrasp_cli.live.simserve import OUTCOME_TOPIC, SimServer
from occlugrasp_cli.rosbridge import depth_of, intrinsics_of, joints_of, transforms_of

from ..waiting import until
from .test_run import tiny_pantry

WAIT_S = 10.0  # [s] the served arm renders as it goes: slower than a bare server


@pytest.fixture()
def served() -> Iterator[tuple[SimServer, roslibpy.Ros]]:
    with SimServer(tiny_pantry(), 0, speed=5.0) as sim:
        ros = roslibpy.Ros(host="127.0.0.1", port=sim.server.port)
        ros.run(timeout=5)
        yield sim, ros
        ros.close()


def _goal(names, t_s, q) -> roslibpy.Goal:
    points = [
        {
            "positions": list(map(float, p)),
            "velocities": [],
            "time_from_start": {"sec": int(t), "nanosec": int(round((t - int(t)) * 1e9))},
        }
        for t, p in zip(t_s, q, strict=True)
    ]
    return roslibpy.Goal({"trajectory": {"joint_names": list(names), "points": points}})


def test_it_streams_the_robot_and_its_camera(served) -> None:
    sim, ros = served
    got: dict[str, list] = {"js": [], "depth": [], "info": [], "tf": [], "urdf": []}
    n = sim.names
    for key, topic, kind in (
        ("js", n.joint_states, "sensor_msgs/msg/JointState"),
        ("depth", n.depth, "sensor_msgs/msg/Image"),
        ("info", n.camera_info, "sensor_msgs/msg/CameraInfo"),
        ("tf", "/tf_static", "tf2_msgs/msg/TFMessage"),
        ("urdf", "/robot_description", "std_msgs/msg/String"),
    ):
        roslibpy.Topic(ros, topic, kind).subscribe(got[key].append)
    assert until(
        lambda: len(got["depth"]) >= 2 and len(got["js"]) >= 20 and got["tf"] and got["urdf"], WAIT_S
    )
    arm = sim.link.robot.joint_names
    first, *_ = joints_of(got["js"][0], arm)
    stamp, q, _ = joints_of(got["js"][-1], arm)
    assert stamp - first == pytest.approx((len(got["js"]) - 1) * 10_000_000)  # 100 Hz, none lost
    np.testing.assert_allclose(q, sim.link.trial.start_joints, atol=1e-9)
    depth = depth_of(got["depth"][-1])
    assert depth.shape == (120, 160) and np.count_nonzero(depth) > 1000
    assert intrinsics_of(got["info"][-1]).fx == pytest.approx(131.25)
    ((parent, child, T),) = transforms_of(got["tf"][0])
    assert parent == "panda_link8" and child == sim.info.camera_frame_id
    np.testing.assert_allclose(T, sim.link.trial.mount.T_parent_camera, atol=1e-9)
    assert "<robot" in got["urdf"][0]["data"]


def test_a_trajectory_goal_moves_the_arm_and_succeeds(served) -> None:
    sim, ros = served
    arm = sim.link.robot.joint_names
    q0 = np.asarray(sim.link.trial.start_joints, dtype=float)
    q1 = q0 + np.array([0.1, 0, 0, 0, 0, 0, 0])
    client = roslibpy.ActionClient(
        ros, sim.names.trajectory_action, "control_msgs/action/FollowJointTrajectory"
    )
    results, feedback, errors = [], [], []
    # Names in another order than the arm's: the server maps them.
    order = list(reversed(range(len(arm))))
    goal = _goal([arm[i] for i in order], [0.0, 1.0], [q0[order], q1[order]])
    client.send_goal(goal, results.append, feedback.append, errors.append)
    assert until(lambda: results or errors, WAIT_S)
    assert not errors and results[0]["status"] == roslibpy.GoalStatus.SUCCEEDED
    assert results[0]["values"]["error_code"] == 0 and feedback
    np.testing.assert_allclose(sim.link.position, q1, atol=1e-9)


@pytest.mark.parametrize(
    "change, why",
    [
        (lambda names, t, q: (names[:-1], t, q[:, :-1]), "joint names"),
        (lambda names, t, q: (names, t[::-1], q), "do not increase"),
        (lambda names, t, q: (names, t, q + np.array([0, 0, 0, 0, 0, 0, 10.0])), "joint limits"),
        (lambda names, t, q: (names, t, q + 0.2), "first point is not the current state"),
        (lambda names, t, q: (names, t[:0], q[:0]), "Empty trajectory received"),  # not a stop: refused
        (lambda names, t, q: (names, t, q, [0.0] * 6 + [0.1]), "last trajectory point is not zero"),
    ],
)
def test_the_controller_refuses_bad_goals(served, change, why) -> None:
    sim, ros = served
    arm = sim.link.robot.joint_names
    q0 = np.asarray(sim.link.trial.start_joints, dtype=float)
    names, t, q, *v_end = change(list(arm), np.array([0.0, 1.0]), np.stack([q0, q0 + 0.05]))
    client = roslibpy.ActionClient(
        ros, sim.names.trajectory_action, "control_msgs/action/FollowJointTrajectory"
    )
    errors: list = []
    goal = _goal(names, t, q)
    if v_end:  # the last point moving
        goal["trajectory"]["points"][-1]["velocities"] = v_end[0]
    client.send_goal(goal, errors.append, lambda f: None, errors.append)
    assert until(lambda: errors, WAIT_S)
    assert errors[0]["status"] == roslibpy.GoalStatus.UNKNOWN and why in str(errors[0]["values"])
    np.testing.assert_allclose(sim.link.position, q0, atol=1e-12)  # nothing moved


def test_a_cancel_stops_the_arm(served) -> None:
    sim, ros = served
    arm = sim.link.robot.joint_names
    q0 = np.asarray(sim.link.trial.start_joints, dtype=float)
    client = roslibpy.ActionClient(
        ros, sim.names.trajectory_action, "control_msgs/action/FollowJointTrajectory"
    )
    results: list = []
    goal_id = client.send_goal(
        _goal(arm, [0.0, 20.0], [q0, q0 + 0.3]), results.append, lambda f: None, results.append
    )
    assert until(lambda: np.max(np.abs(sim.link.position - q0)) > 1e-4, WAIT_S)
    client.cancel_goal(goal_id)
    assert until(lambda: results, WAIT_S)
    assert results[0]["status"] == roslibpy.GoalStatus.CANCELED
    stopped = sim.link.position
    time.sleep(0.3)
    np.testing.assert_allclose(sim.link.position, stopped)  # it stays where it stopped


def test_closing_on_nothing_is_a_judged_miss(served) -> None:
    sim, ros = served
    outcomes: list = []
    roslibpy.Topic(ros, OUTCOME_TOPIC, "std_msgs/msg/String").subscribe(outcomes.append)
    client = roslibpy.ActionClient(ros, sim.names.grasp_action, "franka_msgs/action/Grasp")
    results: list = []
    goal = roslibpy.Goal(
        {"width": 0.0, "speed": 0.1, "force": 20.0, "epsilon": {"inner": 0.005, "outer": 0.005}}
    )
    client.send_goal(goal, results.append, lambda f: None, results.append)
    assert until(lambda: results and outcomes, WAIT_S)
    assert results[0]["values"]["success"] is False
    assert json.loads(outcomes[0]["data"])["outcome"] == "missed"


def test_it_serves_under_a_robot_files_names_for_the_link() -> None:
    fr3 = Path(__file__).parents[2] / "examples" / "robots" / "franka-fr3.toml"
    config = replace(load_robot_config(fr3), camera_rate_hz=25.0, state_timeout_s=0.5)
    with SimServer(tiny_pantry(), 0, speed=4.0, names=config) as sim:
        link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", config)
        try:
            q0 = sim.link.position
            link.execute(Trajectory(np.array([0.0, 1.0]), np.stack([q0, q0 + 0.02]), "explore"))
            assert link.wait(10.0).state == "succeeded"
            assert link.gripper(close=False).ok
        finally:
            link.close()
    goals = [m["action"] for _, m in sim.server.log if m["op"] == "send_action_goal"]
    assert goals == ["/fr3_arm_controller/follow_joint_trajectory", "/franka_gripper/move"]
