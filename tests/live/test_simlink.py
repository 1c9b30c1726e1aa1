"""SimLink: the simulated arm behind the RobotLink protocol, in simulated time, on a small scene."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.live import LinkError, RobotLink, SimLink, Trajectory
from occlugrasp_cli.live.simlink import TICK_NS, parse_sim_uri
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import record_session
from occlugrasp_cli.sim.recorder import EPOCH_NS
from occlugrasp_cli.sim.scene import Scene

from ..sim.test_judge import CRATE_CENTRE, JUDGE_SCENE, ik, judge_scene, moved_to, side_grasp

PERTURB = {"xyz": 0.01, "yaw": 0.2, "start_joints": 0.01}
FRAME_NS = 100_000_000  # 10 Hz camera


@pytest.fixture(scope="module")
def scene() -> Scene:
    return judge_scene(perturb=PERTURB)


@pytest.fixture
def link(scene: Scene) -> SimLink:
    link = SimLink(scene, 0)
    link.joint_states(), link.frames()  # what came before the test's first action
    return link


def line(q0: np.ndarray, q1: np.ndarray, duration: float, kind: str = "transit", **kw) -> Trajectory:
    return Trajectory(np.array([0.0, duration]), np.vstack([q0, q1]), kind, **kw)


def nearby(link: SimLink) -> np.ndarray:
    """Free joints a little away from the start (the tool 15 cm up from where the start pose has it)."""
    q0 = link.trial.start_joints
    T = link.robot.T_world_frame(q0, link.gripper_model.tcp_frame)
    return moved_to(T, T[:3, 3] + np.array([0.0, 0.0, 0.15]), q0)


def test_the_link_describes_its_trial(link: SimLink, scene: Scene) -> None:
    assert isinstance(link, RobotLink)
    info = link.describe()
    assert info.uri == "sim:judge?seed=0"
    assert info.robot is link.robot and info.robot.camera_frame == scene.mount.frame
    assert info.reported_joints == (*link.robot.joint_names, "panda_finger_joint1", "panda_finger_joint2")
    assert info.objects == 1 and info.intrinsics == scene.camera.intrinsics and info.camera_rate_hz == 10
    np.testing.assert_array_equal(info.drop_joints, link.trial.start_joints)
    truth = json.loads(info.truth_files["truth.json"])
    assert truth["seed"] == 0 and truth["schema"] == "occlugrasp/truth/1"
    assert truth["handles"][0]["object"] == "bottle"
    np.testing.assert_allclose(truth["handles"][0]["centre"], link.trial.handles()[0].centre)
    assert info.truth_files["truth_mesh.ply"].startswith(b"ply")


def test_joints_at_100_hz_and_posed_frames_at_the_camera_rate(link: SimLink) -> None:
    q0 = link.trial.start_joints
    q1 = nearby(link)
    t_start = link.now_ns()
    traj = line(q0, q1, 1.0)
    link.execute(traj)
    status = link.wait(3.0)  # returns when the trajectory ends
    assert status.state == "succeeded" and status.t_s == pytest.approx(1.0)
    assert link.now_ns() - t_start == 100 * TICK_NS
    joints, frames = link.joint_states(), link.frames()
    assert link.joint_states() == [] and link.frames() == []  # each comes once
    stamps = np.array([j.stamp_ns for j in joints])
    assert len(joints) == 100 and np.all(np.diff(stamps) == TICK_NS) and stamps[-1] == link.now_ns()
    # Each joint state is the trajectory at its time; the velocity is the line's.
    for j in joints:
        np.testing.assert_allclose(j.position, traj.at((j.stamp_ns - t_start) / 1e9), atol=1e-12)
    np.testing.assert_allclose(joints[50].velocity, q1 - q0, atol=1e-9)
    np.testing.assert_allclose(joints[-1].position, q1, atol=1e-12)
    # Frames at 10 Hz on the simulated clock (frame 0 came at t = 0, before the test).
    f_stamps = np.array([f.stamp_ns for f in frames])
    assert len(frames) == 10
    np.testing.assert_array_equal(f_stamps - EPOCH_NS, FRAME_NS * np.arange(1, 11))
    by_stamp = {j.stamp_ns: j.position for j in joints}
    for f in frames:
        assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32 and (f.depth > 0).any()
        np.testing.assert_array_equal(f.joints, by_stamp[f.stamp_ns])
        np.testing.assert_allclose(f.T_world_camera, link.robot.T_world_camera(f.joints), atol=1e-12)
    assert not np.allclose(frames[0].T_world_camera, frames[-1].T_world_camera, atol=1e-3)


def test_a_trajectory_ends_at_its_last_point(link: SimLink) -> None:
    q0 = link.trial.start_joints
    q1 = nearby(link)
    mid = 0.5 * (q0 + q1) + np.array([0.1, 0, 0, 0, 0, 0, 0])
    traj = Trajectory(np.array([0.0, 0.4, 1.2]), np.vstack([q0, mid, q1]), "transit")
    link.execute(traj)
    status = link.wait(0.5)
    assert status.state == "running" and not status.done
    np.testing.assert_allclose(status.q, traj.at(0.5), atol=1e-12)
    status = link.wait(5.0)
    assert status.state == "succeeded" and status.done and status.reason == ""
    np.testing.assert_array_equal(status.q, q1)
    assert link.joint_states()[-1].position.tolist() == q1.tolist()
    assert link.collisions == []


def test_a_trajectory_into_the_occluder_stops_before_it_with_a_fault(link: SimLink) -> None:
    q0 = link.trial.start_joints
    g = side_grasp(link.trial)
    q_in = moved_to(g.T_world_tcp, CRATE_CENTRE, ik(g.T_world_tcp, q0))
    assert link.judge.contact(q_in) is not None and link.judge.contact(q_in).kind == "collision"
    traj = line(q0, q_in, 3.0)
    link.execute(traj)
    status = link.wait(5.0)
    assert status.state == "fault" and status.done
    assert status.reason.startswith("collision") and "crate" in status.reason
    assert link.collisions == [status.reason.removeprefix("collision: ")]
    # The arm stopped short of the crate, part way along the line.
    assert 0.0 < status.t_s < traj.duration
    assert np.max(np.abs(status.q - q_in)) > 0.05
    assert link.judge.contact(status.q) is None
    np.testing.assert_array_equal(link.joint_states()[-1].position, status.q)
    # It stays there; the trial is over.
    assert link.wait(1.0).state == "fault"
    np.testing.assert_array_equal(link.joint_states()[-1].position, status.q)
    with pytest.raises(LinkError, match="collision"):
        link.execute(line(status.q, q0, 3.0))


def test_execute_while_running_is_refused_and_stop_ends_it(link: SimLink) -> None:
    q0 = link.trial.start_joints
    q1 = nearby(link)
    link.execute(line(q0, q1, 2.0))
    assert link.wait(0.3).state == "running"
    with pytest.raises(LinkError, match="executing"):
        link.execute(line(q0, q1, 2.0))
    link.stop()
    status = link.wait(0.1)
    assert status.state == "stopped" and status.reason
    q_stop = status.q
    assert 0.0 < np.max(np.abs(q_stop - q0)) < np.max(np.abs(q1 - q0))
    link.wait(0.5)
    np.testing.assert_array_equal(link.joint_states()[-1].position, q_stop)  # it stays stopped
    # A stopped arm takes the next trajectory.
    link.execute(line(q_stop, q0, 1.0))
    assert link.wait(2.0).state == "succeeded"


def test_a_grasp_through_the_link(link: SimLink) -> None:
    q0 = link.trial.start_joints
    (handle,) = link.trial.handles()
    g = side_grasp(link.trial)
    q_grasp = ik(g.T_world_tcp, q0)
    q_pre = ik(g.T_world_pregrasp, q_grasp)
    link.execute(line(q0, q_pre, 2.0))
    assert link.wait(3.0).state == "succeeded"
    # The gripper refuses to act while the arm moves.
    link.execute(line(q_pre, q_grasp, 2.0, "approach", target=handle.centre + 0.01))
    moving = link.gripper(close=True)
    assert not moving.ok and not moving.holding
    assert link.wait(3.0).state == "succeeded"
    t = link.now_ns()
    result = link.gripper(close=True)
    assert link.now_ns() - t == 100 * TICK_NS  # the gripper takes 1 s of simulated time
    assert result.ok and result.holding
    assert result.truth == {
        "object": "bottle",
        "outcome": "grasped",
        "why": "the true handle is between the fingers",
    }
    assert result.opening == pytest.approx(2 * handle.radius)
    assert link.judge.present() == ["table", "crate"]
    released = link.gripper(close=False)
    assert released.ok and not released.holding and released.reason == "released bottle"
    assert released.opening == pytest.approx(link.gripper_model.max_opening)


def test_moving_off_the_object_a_miss_touches_is_no_collision(link: SimLink) -> None:
    q0 = link.trial.start_joints
    (handle,) = link.trial.handles()
    g = side_grasp(link.trial)
    q_grasp = ik(g.T_world_tcp, q0)
    q_pre = ik(g.T_world_pregrasp, q_grasp)
    # A finger comes down on the handle (allowed while approaching): the close misses.
    q_on = moved_to(g.T_world_tcp, handle.centre + 0.025 * g.T_world_tcp[:3, 1], q_grasp)
    assert link.judge.contact(q_on, None) is not None  # outside an attempt, a collision
    link.execute(line(q0, q_pre, 2.0))
    assert link.wait(3.0).state == "succeeded"
    link.execute(line(q_pre, q_on, 2.0, "approach", target=handle.centre))
    assert link.wait(3.0).state == "succeeded"
    result = link.gripper(close=True)
    assert result.truth is not None and result.truth["outcome"] == "missed"
    # Backing off the bottle the hand rests on is no new collision ...
    link.execute(line(q_on, q_pre, 2.0, "retreat"))
    assert link.wait(3.0).state == "succeeded" and link.collisions == []
    # ... but once clear of it, the bottle is an obstacle again.
    link.execute(line(q_pre, q_on, 2.0))
    assert link.wait(3.0).state == "fault" and "bottle" in link.collisions[-1]


def test_closing_on_nothing_is_a_miss(link: SimLink) -> None:
    result = link.gripper(close=True)
    assert result.ok and not result.holding and result.opening == 0.0
    assert result.truth is not None and result.truth["outcome"] == "missed" and result.truth["object"] is None


@pytest.mark.parametrize(
    ("uri", "needle"),
    [
        ("sim:", "not a sim URI"),
        ("pantry", "not a sim URI"),
        ("sim:pantry?seed=-1", "seed must be an integer >= 0"),
        ("sim:pantry?seed=x", "seed must be an integer >= 0"),
        ("sim:pantry?foo=1", "unknown URI parameter foo"),
        ("sim:pantry?seed=1&seed=2", "seed is given 2 times"),
        ("sim:nope", "neither a built-in scene"),
    ],
)
def test_bad_sim_uris(uri: str, needle: str) -> None:
    with pytest.raises(OcclugraspError) as err:
        parse_sim_uri(uri)
    message = str(err.value)
    assert needle in message and "\n" not in message
    with pytest.raises(type(err.value)):
        SimLink.from_uri(uri)


def test_good_sim_uris(tmp_path: Path) -> None:
    scene, seed = parse_sim_uri("sim:pantry?seed=3")
    assert scene.name == "pantry" and seed == 3
    assert parse_sim_uri("sim:pantry")[1] == 0
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(JUDGE_SCENE))
    scene, seed = parse_sim_uri(f"sim:{path}?seed=12")
    assert scene.name == "judge" and seed == 12
    link = SimLink.from_uri(f"sim:{path}?seed=12")
    assert link.seed == 12 and link.describe().uri == f"sim:{path}?seed=12"


def test_the_seed_gives_the_trial_sim_record_gives(tmp_path: Path) -> None:
    camera = {**JUDGE_SCENE["camera"], "noise": "kinect"}
    scene = judge_scene(perturb=PERTURB, camera=camera)
    expected = scene.perturbed(np.random.default_rng(3))
    trial = SimLink(scene, 3).trial
    assert [o.xyz for o in trial.objects] == [o.xyz for o in expected.objects]
    assert [o.rpy for o in trial.objects] == [o.rpy for o in expected.objects]
    np.testing.assert_array_equal(trial.start_joints, expected.start_joints)
    other = SimLink(scene, 4).trial
    assert [o.xyz for o in other.objects] != [o.xyz for o in trial.objects]
    # The same trial and the same noisy frames as `sim record --seed 3 --motion hold`.
    rec = record_session(scene, tmp_path / "rec", seed=3, motion="hold")
    assert [o.xyz for o in rec.scene.objects] == [o.xyz for o in trial.objects]
    link = SimLink(scene, 3)
    q0 = link.trial.start_joints
    link.execute(line(q0, q0, 1.0))
    assert link.wait(2.0).state == "succeeded"
    ours = link.frames()
    theirs = list(open_session(rec.path).frames())
    assert len(ours) == len(theirs) == 11
    for a, b in zip(ours, theirs, strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_allclose(a.depth, b.depth, atol=0.5e-3 + 1e-6)  # b is 16UC1 [mm]
    assert not np.array_equal(ours[0].depth, ours[1].depth)  # the noise differs frame to frame


def test_an_idle_wait_lets_the_time_pass(link: SimLink) -> None:
    t = link.now_ns()
    status = link.wait(1.0)
    assert status.state == "idle"
    assert link.now_ns() - t == 100 * TICK_NS
    assert len(link.joint_states()) == 100 and len(link.frames()) == 10


@pytest.mark.parametrize(
    "query", ["seed=-1", "seed=²", "seed=1e3", "seed=9007199254740992", "seed=" + "9" * 400]
)
def test_a_bad_or_too_large_seed_in_the_uri_is_one_line(query: str) -> None:
    with pytest.raises(OcclugraspError, match="seed must be") as caught:
        parse_sim_uri(f"sim:pantry?{query}")
    assert "\n" not in str(caught.value) and len(str(caught.value)) < 200
    assert caught.value.exit_code == 2


def test_the_largest_seed_is_accepted() -> None:
    _, seed = parse_sim_uri("sim:pantry?seed=9007199254740991")
    assert seed == 2**53 - 1
