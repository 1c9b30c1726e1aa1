"""Batched forward kinematics against pinocchio and against closed-form answers."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from occlugrasp_cli.robot import RobotModel, builtin_robot
from occlugrasp_cli.transforms import make_transform, rpy_to_matrix

from .conftest import random_q

# Frames per robot: tip, a link in the middle of the arm, the hand after the tip, a locked finger,
# a link that doesn't move with the arm at all.
FRAMES = {
    "panda": ["panda_link8", "panda_link4", "panda_hand", "panda_leftfinger", "panda_link0"],
    "pr2": [
        "r_gripper_palm_link",
        "r_upper_arm_link",
        "r_gripper_tool_frame",
        "r_gripper_l_finger_tip_link",
        "head_tilt_link",
        "l_gripper_palm_link",
    ],
}

MOUNT = make_transform([0.03, -0.05, 0.06], rpy_to_matrix([0.1, -0.4, 1.2]))


def pinocchio_frame(robot: RobotModel, q: np.ndarray, frame: str) -> np.ndarray:
    """T_world_frame (4, 4) by pinocchio on the reduced model, one configuration."""
    model, data = robot.pin_model, robot.pin_data
    pin.forwardKinematics(model, data, robot.to_pin_q(q))
    pin.updateFramePlacements(model, data)
    return data.oMf[model.getFrameId(frame)].homogeneous.copy()


@pytest.mark.parametrize("name", ["panda", "pr2"])
def test_batched_fk_matches_pinocchio(name: str, rng: np.random.Generator) -> None:
    robot = builtin_robot(name).with_camera(FRAMES[name][0], MOUNT)
    q = random_q(robot, rng, 40)
    for frame in [*FRAMES[name], "camera"]:
        batch = robot.T_world_frame(q, frame)
        assert batch.shape == (40, 4, 4)
        expected = np.array([pinocchio_frame(robot, qi, frame) for qi in q])
        np.testing.assert_allclose(batch, expected, rtol=0, atol=1e-9, err_msg=frame)
        single = robot.T_world_frame(q[7], frame)
        assert single.shape == (4, 4)
        np.testing.assert_allclose(single, expected[7], rtol=0, atol=1e-9, err_msg=frame)
    np.testing.assert_allclose(robot.T_world_camera(q), robot.T_world_frame(q, "camera"), rtol=0, atol=0)


@pytest.mark.parametrize("name", ["panda", "pr2"])
def test_fk_matches_the_full_unreduced_model(name: str, rng: np.random.Generator) -> None:
    """Locked joints sit at their locked values: compare with pinocchio's full model of the URDF."""
    robot = builtin_robot(name)
    full = pin.buildModelFromXML(robot.urdf)
    data = full.createData()
    q = random_q(robot, rng, 10)
    values = {**robot.locked}
    for frame in FRAMES[name]:
        fid = full.getFrameId(frame)
        for qi in q:
            values.update(zip(robot.joint_names, qi, strict=True))
            q_full = pin.neutral(full)
            for j in range(1, full.njoints):
                joint = full.joints[j]
                value = values[full.names[j]]
                if joint.nq == 2:
                    q_full[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
                else:
                    q_full[joint.idx_q] = value
            pin.framesForwardKinematics(full, data, q_full)
            np.testing.assert_allclose(
                robot.T_world_frame(qi, frame), data.oMf[fid].homogeneous, rtol=0, atol=1e-9, err_msg=frame
            )


def test_pr2_torso_is_locked_at_0_2() -> None:
    robot = builtin_robot("pr2")
    assert robot.locked["torso_lift_joint"] == pytest.approx(0.2)
    lowered = RobotModel.from_urdf(robot.urdf, tip_link="r_gripper_palm_link")
    q = np.zeros(7)
    lift = (
        robot.T_world_frame(q, "r_gripper_palm_link")[:3, 3]
        - lowered.T_world_frame(q, "r_gripper_palm_link")[:3, 3]
    )
    np.testing.assert_allclose(lift, [0.0, 0.0, 0.2], atol=1e-12)


def test_any_batch_shape(robot: RobotModel, rng: np.random.Generator) -> None:
    q = random_q(robot, rng, 6).reshape(2, 3, robot.n_joints)
    T = robot.T_world_frame(q, robot.tip_link)
    assert T.shape == (2, 3, 4, 4)
    np.testing.assert_array_equal(T.reshape(6, 4, 4), robot.T_world_frame(q.reshape(6, -1), robot.tip_link))
    assert robot.T_world_frame(q[:0].reshape(0, robot.n_joints), robot.tip_link).shape == (0, 4, 4)


def test_frame_depends_only_on_joints_before_it(rng: np.random.Generator) -> None:
    robot = builtin_robot("panda")
    q = random_q(robot, rng, 5)
    moved = q.copy()
    moved[:, 3:] = random_q(robot, rng, 5)[:, 3:]
    np.testing.assert_array_equal(
        robot.T_world_frame(q, "panda_link3"), robot.T_world_frame(moved, "panda_link3")
    )
    assert not np.allclose(robot.T_world_frame(q, "panda_link4"), robot.T_world_frame(moved, "panda_link4"))
    base = robot.T_world_frame(q, "panda_link0")
    np.testing.assert_array_equal(base, np.broadcast_to(np.eye(4), (5, 4, 4)))


def test_results_are_rigid_transforms(robot: RobotModel, rng: np.random.Generator) -> None:
    T = robot.T_world_frame(random_q(robot, rng, 100), robot.tip_link)
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (100, 4)))


# A planar arm: three joints about z, links 0.5 m, 0.3 m, then a tool 0.2 m out; base 0.1 m up.
# The third joint is continuous.
PLANAR = """<?xml version="1.0"?>
<robot name="planar">
  <link name="base"/>
  <link name="link1"/>
  <link name="link2"/>
  <link name="link3"/>
  <link name="tool"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="2"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="2"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit effort="1" velocity="4"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/><child link="tool"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
</robot>
"""


def planar_pose(x: float, y: float, yaw: float) -> np.ndarray:
    return make_transform([x, y, 0.1], rpy_to_matrix([0.0, 0.0, yaw]))


def test_planar_arm_closed_form() -> None:
    robot = RobotModel.from_urdf(PLANAR, name="planar")
    assert robot.joint_names == ("j1", "j2", "j3")
    assert robot.tip_link == "link3"  # the first link whose chain has all three joints
    assert robot.base_frame == "base"
    q = np.array([[0.3, -0.7, 4.0], [0.0, 0.0, 0.0], [-2.0, 1.5, -6.0]])
    T_tool = robot.T_world_frame(q, "tool")
    T_link2 = robot.T_world_frame(q, "link2")
    for k, (q1, q2, q3) in enumerate(q):
        a1, a12, a123 = q1, q1 + q2, q1 + q2 + q3
        x = 0.5 * np.cos(a1) + 0.3 * np.cos(a12) + 0.2 * np.cos(a123)
        y = 0.5 * np.sin(a1) + 0.3 * np.sin(a12) + 0.2 * np.sin(a123)
        np.testing.assert_allclose(T_tool[k], planar_pose(x, y, a123), atol=1e-12)
        np.testing.assert_allclose(
            T_link2[k], planar_pose(0.5 * np.cos(a1), 0.5 * np.sin(a1), a12), atol=1e-12
        )
    np.testing.assert_allclose(robot.T_world_frame(np.zeros(3), "tool")[:3, 3], [1.0, 0.0, 0.1])


# Unaligned and negative axes, rotated origins, a prismatic joint on the chain (locked), a
# continuous joint, fixed joints and a side branch: the general case against pinocchio.
TWISTED = """<robot name="twisted">
  <link name="root"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <link name="e"/><link name="f"/><link name="side"/><link name="flange"/>
  <joint name="ja" type="revolute"><parent link="root"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.2 0.5"/><axis xyz="0 0 -1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="jb" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.25 0.05" rpy="-1.2 0.4 0"/><axis xyz="0.6 0.8 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0.2 0 0" rpy="0 0 0.7"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.1" effort="1" velocity="1"/></joint>
  <joint name="jc" type="continuous"><parent link="c"/><child link="d"/>
    <origin xyz="0 0 0.15" rpy="0.5 0.5 0.5"/><axis xyz="0 0.28 0.96"/></joint>
  <joint name="fixed_de" type="fixed"><parent link="d"/><child link="e"/>
    <origin xyz="0.05 0.05 0.05" rpy="0 1.0 0"/></joint>
  <joint name="jd" type="revolute"><parent link="e"/><child link="f"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="3"/></joint>
  <joint name="jside" type="revolute"><parent link="b"/><child link="side"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="flange_joint" type="fixed"><parent link="f"/><child link="flange"/>
    <origin xyz="0 0 0.08" rpy="3.14159 0 0"/></joint>
</robot>"""


def test_general_chain_matches_pinocchio(rng: np.random.Generator) -> None:
    robot = RobotModel.from_urdf(TWISTED, locked={"slide": 0.07, "jside": 5.0})
    assert robot.joint_names == ("ja", "jb", "jc", "jd")
    assert robot.tip_link == "f"
    assert robot.locked == {"slide": pytest.approx(0.07), "jside": 1.0}  # clamped into its limits
    np.testing.assert_array_equal(robot.limits.lower, [-2, -2, -np.inf, -1])
    full = pin.buildModelFromXML(TWISTED)
    data = full.createData()
    q = random_q(robot, rng, 25)
    q[:, 2] *= 3.0  # continuous joint beyond ±π
    for frame in ["a", "b", "c", "d", "e", "f", "flange", "side"]:
        T = robot.T_world_frame(q, frame)
        for k, qi in enumerate(q):
            values = {"ja": qi[0], "jb": qi[1], "slide": 0.07, "jc": qi[2], "jd": qi[3], "jside": 1.0}
            q_full = np.zeros(full.nq)
            for j in range(1, full.njoints):
                joint, value = full.joints[j], values[full.names[j]]
                if joint.nq == 2:
                    q_full[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
                else:
                    q_full[joint.idx_q] = value
            pin.framesForwardKinematics(full, data, q_full)
            np.testing.assert_allclose(
                T[k], data.oMf[full.getFrameId(frame)].homogeneous, rtol=0, atol=1e-9, err_msg=frame
            )
