"""The arm's collision model: the URDF's collision shapes on the arm, hand and fingers, as coal convexes.

:meth:`ArmGeometry.from_robot` reads the ``<collision>`` elements of the robot's URDF (pinocchio's
``buildGeomFromUrdfString``; ``package://`` paths resolve against example-robot-data's share
folder and any folders the caller adds), keeps the shapes of the links that move with the arm
joints (the base links that never move sit on the table and are left out unless asked for), and
turns every mesh into its convex hull (coal: mesh vs box ≈ 250 µs, convex hull vs box ≈ 14 µs).

**Open hand.** The grasp approaches with the hand open, so hand joints are modelled at their
open values (Panda: each finger 0.04 m, see :data:`OPEN_HAND`). The arm model keeps the fingers
locked at 0; a finger shape's placement ``T_link_shape`` in its link's frame therefore includes
the finger's travel: ``T_link_shape = T_link(0)_link(open) · T_link_shape(URDF)``, computed once
from the full URDF model at the open configuration.

Placements of every shape for joints q come from :meth:`ArmGeometry.placements` (batched, numpy
FK) or from pinocchio's ``updateGeometryPlacements`` on :attr:`ArmGeometry.geometry_model`,
which is attached to ``robot.pin_model`` (the collision checker uses the latter, all in C++).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.errors import RobotError
from occlugrasp_cli.readonly import ReadOnly
from occlugrasp_cli.robot.builtin import robot_data_dir
from occlugrasp_cli.robot.description import parse_urdf
from occlugrasp_cli.robot.model import RobotModel

__all__ = ["OPEN_HAND", "ArmGeometry"]

# Open values of hand joints by joint name [m] or [rad]; joints not in the URDF are ignored.
OPEN_HAND: dict[str, float] = {
    "panda_finger_joint1": 0.04,
    "panda_finger_joint2": 0.04,
    # PR2's gripper: 0.548 rad is the finger joints' upper limit (fully open; the tips mimic it with multiplier 1).
    "r_gripper_l_finger_joint": 0.548,
    "r_gripper_r_finger_joint": 0.548,
    "r_gripper_l_finger_tip_joint": 0.548,
    "r_gripper_r_finger_tip_joint": 0.548,
}


def _se3_matrix(placement: pin.SE3) -> NDArray[np.float64]:
    return np.array(placement.homogeneous, dtype=float)


def _package_dirs(extra: Iterable[str | Path]) -> list[str]:
    dirs = [str(Path(p)) for p in extra]
    # package://example-robot-data/robots/... resolves against the folder holding example-robot-data/.
    with contextlib.suppress(RobotError):
        dirs.append(str(robot_data_dir().parent.parent))
    return dirs


def _convex(geometry: coal.CollisionGeometry) -> coal.CollisionGeometry:
    """The convex hull of a mesh (a new coal.Convex); primitives are returned as they are."""
    if isinstance(geometry, coal.BVHModelBase):
        geometry.buildConvexHull(True, "Qt")
        hull = geometry.convex
        hull.computeLocalAABB()
        return hull
    geometry.computeLocalAABB()
    return geometry


class ArmGeometry:
    """Collision shapes of a robot arm (convex hulls and primitives), attached to its links.

    Build it with :meth:`from_robot`. S shapes, in URDF order.

    Attributes:
        robot: the arm model the shapes move with.
        names: (S,) shape names, e.g. ``"panda_link4_0"``.
        links: (S,) the link each shape belongs to.
        geometries: (S,) coal geometries (``coal.Convex`` for meshes, primitives as in the URDF).
        T_link_shape: (S, 4, 4) pose of each shape in its link's frame [m] (open hand included).
        hand: open values of the hand joints used [m] or [rad], by joint name.
        geometry_model: a ``pin.GeometryModel`` of the shapes on ``robot.pin_model``.
    """

    def __init__(
        self,
        robot: RobotModel,
        names: tuple[str, ...],
        links: tuple[str, ...],
        geometries: tuple[coal.CollisionGeometry, ...],
        T_link_shape: NDArray[np.float64],
        hand: dict[str, float],
    ) -> None:
        """Internal; use :meth:`from_robot`."""
        self._robot = robot
        self._names = names
        self._links = links
        self._geometries = geometries
        T_link_shape.setflags(write=False)
        self._T_link_shape = T_link_shape
        self._hand = hand
        model = robot.pin_model
        gmodel = pin.GeometryModel()
        for name, link, geometry, T in zip(names, links, geometries, T_link_shape, strict=True):
            frame_id = model.getFrameId(link, pin.FrameType.BODY)
            frame = model.frames[frame_id]
            placement = frame.placement * pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
            gmodel.addGeometryObject(
                pin.GeometryObject(name, frame.parentJoint, frame_id, placement, geometry)
            )
        self._gmodel = gmodel
        self._distinct_links = tuple(dict.fromkeys(links))

    @classmethod
    def from_robot(
        cls,
        robot: RobotModel,
        *,
        links: Sequence[str] | None = None,
        hand: Mapping[str, float] | None = None,
        package_dirs: Iterable[str | Path] = (),
    ) -> ArmGeometry:
        """The collision shapes of ``robot``'s URDF.

        Args:
            robot: the arm (``builtin_robot("panda")`` …).
            links: links whose shapes to keep. Default: every link with a collision shape that
                moves with an arm joint (Panda: link1…link7, hand, both fingers; link0 is left out).
            hand: open value of hand joints by name; default :data:`OPEN_HAND` (names not in the
                URDF are ignored). Joints not given stay at the arm model's locked values.
            package_dirs: more folders to resolve ``package://`` mesh paths against.

        Raises:
            RobotError: the URDF has no collision geometry (on the chosen links), a mesh can't be
                loaded, an unknown link is asked for, or a hand joint sits before an arm joint.
        """
        full = parse_urdf(robot.urdf).model
        objects = _collision_objects(robot, full, package_dirs)
        chosen = _chosen_links(robot, full, objects, links)
        q_full, used_hand = _open_configuration(robot, full, hand)
        data = full.createData()
        pin.forwardKinematics(full, data, q_full)
        q0 = np.zeros(robot.n_joints)

        names, shape_links, geometries, placements = [], [], [], []
        for o in objects:
            link = full.frames[o.parentFrame].name
            if link not in chosen:
                continue
            T_world_shape = _se3_matrix(data.oMi[o.parentJoint] * o.placement)
            T_world_link = robot.T_world_frame(q0, link)
            names.append(o.name)
            shape_links.append(link)
            geometries.append(_convex(o.geometry))
            placements.append(np.linalg.solve(T_world_link, T_world_shape))
        T = np.array(placements)
        T[:, 3] = (0.0, 0.0, 0.0, 1.0)
        return cls(robot, tuple(names), tuple(shape_links), tuple(geometries), T, used_hand)

    # ---------------------------------------------------------------- attributes

    robot = ReadOnly[RobotModel]("The arm model the shapes move with.")
    names = ReadOnly[tuple[str, ...]]("(S,) shape names.")
    links = ReadOnly[tuple[str, ...]]("(S,) the link of each shape.")
    geometries = ReadOnly[tuple[coal.CollisionGeometry, ...]](
        "(S,) coal geometries (convex hulls of the meshes; primitives as they are)."
    )
    T_link_shape = ReadOnly[NDArray[np.float64]](
        "(S, 4, 4) pose of each shape in its link's frame [m], read-only; fingers include the opening."
    )

    @property
    def link_names(self) -> tuple[str, ...]:
        """The distinct links with shapes, base→tip."""
        return self._distinct_links

    @property
    def hand(self) -> dict[str, float]:
        """Open values of the hand joints used, by joint name (a copy)."""
        return dict(self._hand)

    @property
    def geometry_model(self) -> pin.GeometryModel:
        """The shapes as a ``pin.GeometryModel`` attached to ``robot.pin_model`` (do not modify)."""
        return self._gmodel

    def __len__(self) -> int:
        return len(self._names)

    def __repr__(self) -> str:
        return (
            f"ArmGeometry(robot={self._robot.name!r}, shapes={len(self)}, links={len(self._distinct_links)})"
        )

    # ---------------------------------------------------------------- placements

    def placements(self, q: ArrayLike) -> NDArray[np.float64]:
        """World pose of every shape for joints ``q``.

        Args:
            q: (n,) or (N, n) joint angles [rad].

        Returns:
            (S, 4, 4) or (N, S, 4, 4) T_world_shape [m].
        """
        angles = np.asarray(q, dtype=float)
        per_link = {link: self._robot.T_world_frame(angles, link) for link in self._distinct_links}
        out = np.stack([per_link[link] for link in self._links], axis=-3)
        return out @ self._T_link_shape


def _collision_objects(
    robot: RobotModel, full: pin.Model, package_dirs: Iterable[str | Path]
) -> list[pin.GeometryObject]:
    """The URDF's collision shapes on the full model ``full``; RobotError if it has none or a mesh fails."""
    try:
        full_geometry = pin.buildGeomFromUrdfString(
            full, robot.urdf, pin.GeometryType.COLLISION, package_dirs=_package_dirs(package_dirs)
        )
    except (ValueError, RuntimeError, OSError) as error:
        raise RobotError(
            f"can't load the collision geometry of robot {robot.name}: {' '.join(str(error).split())}"
        ) from error
    objects = list(full_geometry.geometryObjects)
    if not objects:
        raise RobotError(
            f"robot {robot.name}'s URDF has no <collision> geometry; collision checks need one per link"
        )
    return objects


def _chosen_links(
    robot: RobotModel, full: pin.Model, objects: list[pin.GeometryObject], links: Sequence[str] | None
) -> list[str]:
    """The links whose shapes are kept: ``links``, or every link with a shape that moves with the arm."""
    with_shapes = tuple(dict.fromkeys(full.frames[o.parentFrame].name for o in objects))
    model = robot.pin_model
    if links is None:
        chosen = [
            link
            for link in with_shapes
            if model.frames[model.getFrameId(link, pin.FrameType.BODY)].parentJoint > 0
        ]
    else:
        chosen = list(dict.fromkeys(links))
        unknown = [link for link in chosen if link not in with_shapes]
        if unknown:
            raise RobotError(
                f"links without collision geometry in robot {robot.name}: {', '.join(unknown)}; "
                f"links with geometry: {', '.join(with_shapes)}"
            )
    if not chosen:
        raise RobotError(f"robot {robot.name} has no collision geometry on the links that move")
    return chosen


def _open_configuration(
    robot: RobotModel, full: pin.Model, hand: Mapping[str, float] | None
) -> tuple[NDArray[np.float64], dict[str, float]]:
    """The full model's configuration matching the arm model at q = 0 with the hand open, and the
    open values of the hand joints used."""
    q_full = pin.neutral(full)
    arm_joints = set(robot.joint_names)
    locked = robot.locked
    open_values = dict(OPEN_HAND if hand is None else hand)
    arm_ids = [full.getJointId(name) for name in robot.joint_names]
    used_hand: dict[str, float] = {}
    for j in range(1, full.njoints):
        name = str(full.names[j])
        joint = full.joints[j]
        if name in arm_joints:
            continue
        value = locked.get(name)
        if name in open_values:
            if any(_is_ancestor(full, j, a) for a in arm_ids):
                raise RobotError(f"hand joint {name} comes before an arm joint; it can't be held open")
            if joint.nq != 1:
                raise RobotError(f"hand joint {name} has {joint.nq} coordinates; only 1-coordinate joints")
            value = float(open_values[name])
            used_hand[name] = value
        if value is None or joint.nq != 1:
            if joint.nq == 2 and value is not None:  # continuous: (cos, sin)
                q_full[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
            continue
        q_full[joint.idx_q] = value
    unknown_hand = [name for name in (hand or {}) if not full.existJointName(name)]
    if unknown_hand:
        raise RobotError(f"hand joints not in robot {robot.name}: {', '.join(unknown_hand)}")
    return q_full, used_hand


def _is_ancestor(model: pin.Model, ancestor: int, joint: int) -> bool:
    """Whether joint ``ancestor`` lies on the chain from the root to ``joint`` (pinocchio ids)."""
    while joint > 0:
        if joint == ancestor:
            return True
        joint = int(model.parents[joint])
    return False
