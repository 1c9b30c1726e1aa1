"""ArmGeometry: the URDF's collision shapes per link, convex hulls, open fingers, placements vs pinocchio."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import ConvexHull

from occlugrasp_cli.errors import RobotError
from occlugrasp_cli.robot import ArmGeometry, RobotModel, builtin_robot

from .conftest import random_q

PANDA_LINKS = (
    *(f"panda_link{i}" for i in range(1, 8)),
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return builtin_robot("panda")


@pytest.fixture(scope="module")
def geometry(panda: RobotModel) -> ArmGeometry:
    return ArmGeometry.from_robot(panda)


def test_a_shape_per_moving_link(geometry: ArmGeometry) -> None:
    assert geometry.link_names == PANDA_LINKS  # link0 never moves: left out
    assert set(geometry.links) == set(PANDA_LINKS)
    assert len(geometry.names) == len(geometry.geometries) == len(geometry.T_link_shape) == len(geometry)
    for link, shape in zip(geometry.links, geometry.geometries, strict=True):
        # Meshes became convex hulls; the fingers are boxes in the URDF.
        expected = coal.Box if "finger" in link else coal.Convex
        assert isinstance(shape, expected), (link, type(shape))


def test_base_link_on_request(panda: RobotModel) -> None:
    g = ArmGeometry.from_robot(panda, links=["panda_link0", "panda_hand"])
    assert g.link_names == ("panda_link0", "panda_hand")
    # link0 is fixed in the world: the same pose for any joints.
    P = g.placements(np.array([[0.0] * 7, [0.5, -0.3, 0.2, -2.0, 0.1, 1.5, 0.3]]))
    np.testing.assert_allclose(P[0, 0], P[1, 0], atol=1e-12)
    assert not np.allclose(P[0, 1], P[1, 1])


def test_convex_hull_contains_the_mesh(panda: RobotModel, geometry: ArmGeometry) -> None:
    from occlugrasp_cli.robot.collision import _package_dirs
    from occlugrasp_cli.robot.description import parse_urdf

    full = parse_urdf(panda.urdf).model
    meshes = pin.buildGeomFromUrdfString(
        full, panda.urdf, pin.GeometryType.COLLISION, package_dirs=_package_dirs(())
    )
    link4 = next(o.geometry for o in meshes.geometryObjects if o.name == "panda_link4_0")
    vertices = np.asarray(link4.vertices())
    hull = geometry.geometries[geometry.names.index("panda_link4_0")]
    hull_points = np.asarray(hull.points())
    # Every hull point is a mesh vertex and every mesh vertex is inside the hull.
    d = np.min(np.linalg.norm(hull_points[:, None] - vertices[None], axis=2), axis=1)
    assert np.max(d) < 1e-9

    eq = ConvexHull(hull_points).equations
    assert np.max(vertices @ eq[:, :3].T + eq[:, 3]) < 1e-6


def test_fingers_are_open(geometry: ArmGeometry) -> None:
    assert geometry.hand == {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}
    left = geometry.T_link_shape[geometry.names.index("panda_leftfinger_0")]
    right = geometry.T_link_shape[geometry.names.index("panda_rightfinger_0")]
    # URDF origin (0, ±0.0185, 0.011) plus 0.04 m of travel along each finger's axis (±y).
    np.testing.assert_allclose(left[:3, 3], [0.0, 0.0185 + 0.04, 0.011], atol=1e-9)
    np.testing.assert_allclose(right[:3, 3], [0.0, -(0.0185 + 0.04), 0.011], atol=1e-9)
    P = geometry.placements(np.array([0.1, -0.5, 0.2, -2.0, 0.3, 1.8, 0.4]))
    gap = (
        P[geometry.names.index("panda_leftfinger_0"), :3, 3]
        - P[geometry.names.index("panda_rightfinger_0"), :3, 3]
    )
    assert np.linalg.norm(gap) == pytest.approx(2 * (0.0185 + 0.04), abs=1e-9)


def test_closed_hand_on_request(panda: RobotModel) -> None:
    g = ArmGeometry.from_robot(panda, hand={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})
    left = g.T_link_shape[g.names.index("panda_leftfinger_0")]
    np.testing.assert_allclose(left[:3, 3], [0.0, 0.0185, 0.011], atol=1e-9)


def test_placements_match_pinocchio(panda: RobotModel, geometry: ArmGeometry) -> None:
    rng = np.random.default_rng(3)
    q = random_q(panda, rng, 6)
    batch = geometry.placements(q)
    assert batch.shape == (6, len(geometry), 4, 4)
    model = panda.pin_model
    data = model.createData()
    gdata = geometry.geometry_model.createData()
    for k in range(len(q)):
        pin.framesForwardKinematics(model, data, panda.to_pin_q(q[k]))
        pin.updateGeometryPlacements(model, data, geometry.geometry_model, gdata)
        for s, link in enumerate(geometry.links):
            frame = data.oMf[model.getFrameId(link, pin.FrameType.BODY)].homogeneous
            np.testing.assert_allclose(batch[k, s], frame @ geometry.T_link_shape[s], atol=1e-9)
            np.testing.assert_allclose(batch[k, s], gdata.oMg[s].homogeneous, atol=1e-9)
    np.testing.assert_allclose(geometry.placements(q[2]), batch[2], atol=1e-12)
    # The arm meshes sit at their link origins (identity in the URDF).
    np.testing.assert_allclose(
        geometry.T_link_shape[geometry.names.index("panda_link3_0")], np.eye(4), atol=1e-12
    )


def test_pr2_arm() -> None:
    g = ArmGeometry.from_robot(builtin_robot("pr2"))
    assert "r_forearm_link" in g.link_names and "r_gripper_palm_link" in g.link_names
    assert all(link.startswith("r_") for link in g.link_names)  # torso, head, left arm don't move


URDF_NO_COLLISION = """<robot name="bare">
  <link name="base"/>
  <link name="arm"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>"""


def test_urdf_without_collision_geometry() -> None:
    robot = RobotModel.from_urdf(URDF_NO_COLLISION, name="bare")
    with pytest.raises(RobotError, match="no <collision> geometry"):
        ArmGeometry.from_robot(robot)


def test_unknown_links_and_hand_joints(panda: RobotModel) -> None:
    with pytest.raises(RobotError, match=r"links without collision geometry in robot panda: panda_link9"):
        ArmGeometry.from_robot(panda, links=["panda_link9"])
    with pytest.raises(RobotError, match="hand joints not in robot panda: gripper"):
        ArmGeometry.from_robot(panda, hand={"gripper": 0.1})
