"""RobotModel: joints and limits read from the URDF, camera mount, joint-state mapping, limits."""

from __future__ import annotations

import pickle
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from occlugrasp_cli.errors import RobotError
from occlugrasp_cli.robot import JointLimits, RobotModel, builtin_robot
from occlugrasp_cli.transforms import make_transform, rpy_to_matrix

from .conftest import random_q

PR2_ARM = (
    "r_shoulder_pan_joint",
    "r_shoulder_lift_joint",
    "r_upper_arm_roll_joint",
    "r_elbow_flex_joint",
    "r_forearm_roll_joint",
    "r_wrist_flex_joint",
    "r_wrist_roll_joint",
)
MOUNT = make_transform([0.05, 0.0, 0.04], rpy_to_matrix([0.0, -np.pi / 2, np.pi / 2]))


def urdf_joints(urdf: str) -> dict[str, ET.Element]:
    return {j.get("name"): j for j in ET.fromstring(urdf).findall("joint")}


def test_panda_joints_and_limits_come_from_the_urdf() -> None:
    robot = builtin_robot("panda")
    assert robot.name == "panda"
    assert robot.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert robot.n_joints == 7
    assert robot.base_frame == "panda_link0"
    assert robot.tip_link == "panda_link8"
    joints = urdf_joints(robot.urdf)
    for i, name in enumerate(robot.joint_names):
        limit = joints[name].find("limit")
        assert robot.limits.lower[i] == float(limit.get("lower"))
        assert robot.limits.upper[i] == float(limit.get("upper"))
        assert robot.limits.velocity[i] == float(limit.get("velocity"))
    assert robot.limits.upper[3] == pytest.approx(-0.0698)
    assert robot.limits.names == robot.joint_names
    assert set(robot.locked) == {"panda_finger_joint1", "panda_finger_joint2"}


def test_pr2_right_arm_with_continuous_joints() -> None:
    robot = builtin_robot("pr2")
    assert robot.joint_names == PR2_ARM
    assert robot.base_frame == "base_footprint"
    assert robot.tip_link == "r_gripper_palm_link"
    joints = urdf_joints(robot.urdf)
    for i, name in enumerate(PR2_ARM):
        limit = joints[name].find("limit")
        assert robot.limits.velocity[i] == float(limit.get("velocity"))
        if joints[name].get("type") == "continuous":
            assert robot.limits.lower[i] == -np.inf and robot.limits.upper[i] == np.inf
        else:
            assert robot.limits.lower[i] == float(limit.get("lower"))
            assert robot.limits.upper[i] == float(limit.get("upper"))
    np.testing.assert_array_equal(robot.limits.continuous, [False, False, False, False, True, False, True])
    assert robot.pin_model.nq == 9 and robot.pin_model.nv == 7
    assert robot.limits.contains(np.array([0.0, 0.0, 0.0, -1.0, 100.0, -1.0, -100.0]))


def test_links_include_everything_after_the_tip(robot: RobotModel) -> None:
    document_links = {link.get("name") for link in ET.fromstring(robot.urdf).findall("link")}
    assert set(robot.link_names) == document_links
    assert len(robot.link_names) == len(document_links)
    hand = "panda_hand" if robot.name == "panda" else "r_gripper_l_finger_tip_link"
    assert robot.has_link(hand) and robot.has_link(robot.base_frame)
    assert not robot.has_link("camera") and not robot.has_link(robot.joint_names[0])


def test_with_camera_places_the_camera_and_leaves_the_original(
    robot: RobotModel, rng: np.random.Generator
) -> None:
    frames_before = robot.pin_model.nframes
    mounted = robot.with_camera(robot.tip_link, MOUNT, name="wrist_camera")
    assert mounted is not robot
    assert mounted.camera_frame == "wrist_camera"
    assert mounted.camera_parent == robot.tip_link
    np.testing.assert_array_equal(mounted.T_parent_camera, MOUNT)
    assert mounted.joint_names == robot.joint_names and mounted.urdf == robot.urdf
    q = random_q(robot, rng, 20)
    np.testing.assert_allclose(
        mounted.T_world_camera(q), robot.T_world_frame(q, robot.tip_link) @ MOUNT, rtol=0, atol=1e-12
    )
    # the original is untouched
    assert robot.camera_frame is None and robot.T_parent_camera is None and robot.camera_parent is None
    assert robot.pin_model.nframes == frames_before
    assert mounted.pin_model.nframes == frames_before + 1
    assert not robot.has_frame("wrist_camera")
    with pytest.raises(RobotError, match="no camera frame"):
        robot.T_world_camera(q)


def test_with_camera_again_replaces_the_camera(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    first = robot.with_camera("panda_hand", MOUNT)
    second = first.with_camera("panda_link8", np.eye(4), name="camera")
    assert second.camera_parent == "panda_link8"
    assert second.pin_model.nframes == robot.pin_model.nframes + 1
    q = random_q(robot, rng, 3)
    np.testing.assert_allclose(second.T_world_camera(q), robot.T_world_frame(q, "panda_link8"), atol=1e-12)
    np.testing.assert_allclose(
        first.T_world_camera(q), robot.T_world_frame(q, "panda_hand") @ MOUNT, atol=1e-12
    )


def test_with_camera_rejects_bad_input() -> None:
    robot = builtin_robot("panda")
    with pytest.raises(RobotError, match=r"unknown camera parent link 'panda_hnd'.*panda_hand"):
        robot.with_camera("panda_hnd", MOUNT)
    with pytest.raises(RobotError, match="already a frame"):
        robot.with_camera("panda_hand", MOUNT, name="panda_link3")
    with pytest.raises(RobotError, match="4x4"):
        robot.with_camera("panda_hand", np.eye(3))
    sheared = np.eye(4)
    sheared[0, 1] = 0.5
    with pytest.raises(RobotError, match="rigid"):
        robot.with_camera("panda_hand", sheared)


def test_unknown_frame_names_valid_links() -> None:
    robot = builtin_robot("panda")
    with pytest.raises(
        RobotError, match=r"unknown frame 'panda_lnk8'; did you mean panda_link8.*panda_link0"
    ):
        robot.T_world_frame(np.zeros(7), "panda_lnk8")


def test_joint_index_maps_a_shuffled_joint_state(robot: RobotModel, rng: np.random.Generator) -> None:
    extra = ["finger_a", "finger_b", "head_pan"]
    names = [*robot.joint_names, *extra]
    order = rng.permutation(len(names))
    shuffled = [names[i] for i in order]
    index = robot.joint_index(shuffled)
    assert index.shape == (robot.n_joints,)
    assert [shuffled[i] for i in index] == list(robot.joint_names)
    q = random_q(robot, rng)
    positions = np.empty(len(names))
    positions[[shuffled.index(n) for n in robot.joint_names]] = q
    np.testing.assert_array_equal(positions[index], q)
    assert (robot.joint_index(np.array(shuffled)) == index).all()


def test_joint_index_names_missing_joints() -> None:
    robot = builtin_robot("panda")
    names = ["panda_joint1", "panda_joint3", "panda_finger_joint1"]
    with pytest.raises(RobotError) as info:
        robot.joint_index(names)
    message = str(info.value)
    assert message.startswith(
        "joint state lacks the robot's joints: panda_joint2, panda_joint4, panda_joint5, "
    )
    assert "panda_joint7 (it has: panda_joint1, panda_joint3, panda_finger_joint1)" in message
    assert "\n" not in message
    with pytest.raises(RobotError, match="it has: no joints"):
        robot.joint_index([])


def test_to_pin_q_and_back(robot: RobotModel, rng: np.random.Generator) -> None:
    q = random_q(robot, rng)
    q_pin = robot.to_pin_q(q)
    assert q_pin.shape == (robot.pin_model.nq,)
    k = 0
    for i in range(robot.n_joints):
        if robot.limits.continuous[i]:
            np.testing.assert_allclose(q_pin[k : k + 2], [np.cos(q[i]), np.sin(q[i])])
            k += 2
        else:
            assert q_pin[k] == q[i]
            k += 1
    np.testing.assert_allclose(robot.from_pin_q(q_pin), q, atol=1e-12)
    batch = random_q(robot, rng, 4)
    np.testing.assert_array_equal(robot.to_pin_q(batch)[2], robot.to_pin_q(batch[2]))


def test_wrong_joint_count_is_a_robot_error(robot: RobotModel) -> None:
    for bad in (np.zeros(robot.n_joints + 1), np.zeros((3, 2)), 0.0):
        with pytest.raises(RobotError, match=r"expected joint angles of shape"):
            robot.T_world_frame(bad, robot.tip_link)
    with pytest.raises(RobotError):
        robot.limits.contains(np.zeros(3))


def test_limits_contains_violations_and_clip() -> None:
    robot = builtin_robot("panda")
    limits = robot.limits
    inside = 0.5 * (limits.lower + limits.upper)
    assert limits.contains(inside) and limits.violations(inside) == []
    assert limits.contains(np.stack([inside, limits.lower, limits.upper]))
    q = inside.copy()
    q[3] = 0.1
    q[5] = -1.0
    assert not limits.contains(q)
    assert not limits.contains(np.stack([inside, q]))
    assert limits.violations(q) == [
        "panda_joint4 = 0.100 rad is above its upper limit -0.070",
        "panda_joint6 = -1.000 rad is below its lower limit -0.018",
    ]
    q[0] = np.nan
    assert not limits.contains(q)
    assert limits.violations(q)[0] == "panda_joint1 is not a number"

    clipped = robot.clip(np.stack([limits.lower - 1.0, limits.upper + 1.0, inside]))
    np.testing.assert_allclose(clipped[0], limits.lower + 1e-4)
    np.testing.assert_allclose(clipped[1], limits.upper - 1e-4)
    np.testing.assert_array_equal(clipped[2], inside)
    np.testing.assert_allclose(robot.clip(limits.upper + 1.0, margin=0.01), limits.upper - 0.01)


def test_clip_leaves_continuous_joints_alone() -> None:
    robot = builtin_robot("pr2")
    q = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 5.0, -50.0])
    clipped = robot.clip(q)
    assert clipped[4] == 5.0 and clipped[6] == -50.0
    assert clipped[0] == pytest.approx(robot.limits.upper[0] - 1e-4)


def test_joint_limits_value_type() -> None:
    limits = JointLimits(np.array([-1.0, -np.inf]), np.array([1.0, np.inf]), np.array([2.0, 3.0]))
    assert limits.n_joints == 2
    assert limits.violations(np.array([2.0, 0.0])) == ["joint 0 = 2.000 rad is above its upper limit 1.000"]
    with pytest.raises(ValueError, match="read-only"):
        limits.lower[0] = 0.0
    with pytest.raises(RobotError):
        JointLimits(np.array([1.0]), np.array([-1.0]), np.array([1.0]))
    with pytest.raises(RobotError):
        JointLimits(np.array([0.0]), np.array([1.0, 2.0]), np.array([1.0]))


def test_locked_values_are_clamped_and_extra_names_ignored() -> None:
    urdf = builtin_robot("pr2").urdf
    robot = RobotModel.from_urdf(
        urdf,
        name="pr2-high",
        tip_link="r_gripper_palm_link",
        locked={"torso_lift_joint": 5.0, "r_shoulder_pan_joint": 1.0, "not_a_joint": 3.0},
    )
    assert robot.name == "pr2-high"
    assert robot.locked["torso_lift_joint"] == pytest.approx(0.31)
    assert "r_shoulder_pan_joint" not in robot.locked
    low = RobotModel.from_urdf(urdf, tip_link="r_gripper_palm_link")
    dz = (
        robot.T_world_frame(np.zeros(7), "r_gripper_palm_link")[2, 3]
        - low.T_world_frame(np.zeros(7), "r_gripper_palm_link")[2, 3]
    )
    assert dz == pytest.approx(0.31)


def test_left_arm_of_pr2_by_tip_link() -> None:
    robot = RobotModel.from_urdf(builtin_robot("pr2").urdf, tip_link="l_gripper_palm_link")
    assert robot.joint_names == tuple(name.replace("r_", "l_", 1) for name in PR2_ARM)


def test_default_tip_link_has_the_longest_revolute_chain() -> None:
    panda = RobotModel.from_urdf(builtin_robot("panda").urdf)
    assert panda.tip_link == "panda_link7"  # fingers are prismatic; link7 comes first in the file
    assert panda.joint_names == builtin_robot("panda").joint_names
    pr2 = RobotModel.from_urdf(builtin_robot("pr2").urdf)
    assert len(pr2.joint_names) == 9  # arm + two gripper finger joints
    assert pr2.joint_names[:7] in {PR2_ARM, tuple(name.replace("r_", "l_", 1) for name in PR2_ARM)}


def test_pickle_rebuilds_an_equal_model(rng: np.random.Generator) -> None:
    robot = builtin_robot("pr2").with_camera("wide_stereo_optical_frame", MOUNT)
    copy = pickle.loads(pickle.dumps(robot))
    assert copy.joint_names == robot.joint_names and copy.camera_frame == robot.camera_frame
    assert copy.locked == robot.locked and copy.tip_link == robot.tip_link
    q = random_q(robot, rng, 5)
    np.testing.assert_array_equal(copy.T_world_camera(q), robot.T_world_camera(q))


def test_builtin_models_are_cached_and_read_only() -> None:
    robot = builtin_robot("panda")
    assert builtin_robot("panda") is robot
    with pytest.raises(AttributeError):
        robot.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        robot.with_camera("panda_hand", MOUNT).T_parent_camera[0, 0] = 2.0
