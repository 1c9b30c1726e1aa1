"""The arm model: a URDF reduced to one serial arm, with an optional camera mount, and batched FK.

:meth:`RobotModel.from_urdf` builds the full pinocchio model, keeps the revolute and continuous
joints on the chain from the root link to the tip link, and locks every other joint (fingers,
torso, head, the other arm, prismatic joints) at a fixed value. The world frame is the URDF's
root link. Joint angles ``q`` are plain angles [rad] in base→tip order, continuous joints
included (pinocchio itself stores those as (cos, sin); see :meth:`RobotModel.to_pin_q`).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.errors import InternalError, RobotError
from occlugrasp_cli.readonly import ReadOnly
from occlugrasp_cli.robot.description import parse_urdf
from occlugrasp_cli.robot.kinematics import CONTINUOUS_TYPES, REVOLUTE_TYPES, FrameChain
from occlugrasp_cli.robot.limits import JointLimits

__all__ = ["RobotModel"]

_NAMES_SHOWN = 12

# Frame types in the order a name is resolved when frames share it (a joint named like a link).
_FRAME_PRIORITY = {
    pin.FrameType.OP_FRAME: 0,
    pin.FrameType.BODY: 1,
    pin.FrameType.JOINT: 2,
    pin.FrameType.FIXED_JOINT: 3,
    pin.FrameType.SENSOR: 4,
}


def _listing(names: Sequence[str], limit: int = _NAMES_SHOWN) -> str:
    """``a, b, c`` — at most ``limit`` names, then how many there are in all."""
    shown = ", ".join(names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... ({len(names)} in all)"


def _unknown(what: str, name: str, valid: Sequence[str], kind: str) -> RobotError:
    """RobotError for an unknown name, with close matches first and some valid names."""
    close = difflib.get_close_matches(name, valid, n=3)
    hint = f"did you mean {', '.join(close)}? " if close else ""
    return RobotError(f"unknown {what} {name!r}; {hint}the robot's {kind} include: {_listing(valid)}")


def _movable(joint: pin.JointModel) -> bool:
    """Whether a joint can be an arm joint: URDF revolute or continuous."""
    return joint.shortname() in REVOLUTE_TYPES | CONTINUOUS_TYPES


def _movable_chain(full: pin.Model, frame_id: int) -> list[int]:
    """The revolute and continuous joints (pinocchio ids) from the root to frame ``frame_id``, root first."""
    chain = []
    joint = int(full.frames[frame_id].parentJoint)
    while joint > 0:
        if _movable(full.joints[joint]):
            chain.append(joint)
        joint = int(full.parents[joint])
    return chain[::-1]


def _locked_configuration(
    full: pin.Model, lock_ids: list[int], requested: dict[str, float]
) -> tuple[NDArray[np.float64], dict[str, float]]:
    """The configuration (nq,) of ``full`` the locked joints are held at, and the value of each
    single-coordinate locked joint (requested values clamped into its limits, else 0)."""
    q_ref = pin.neutral(full)
    used_locked: dict[str, float] = {}
    for j in lock_ids:
        joint_name = str(full.names[j])
        joint = full.joints[j]
        value = requested.get(joint_name, 0.0)
        if not np.isfinite(value):
            raise RobotError(f"locked joint {joint_name} must be a finite value, got {value}")
        if joint.nq == 1 and joint.nv == 1:
            low = full.lowerPositionLimit[joint.idx_q]
            high = full.upperPositionLimit[joint.idx_q]
            value = float(np.clip(value, low, high)) if low <= high else value
            q_ref[joint.idx_q] = value
            used_locked[joint_name] = value
        elif joint.shortname() in CONTINUOUS_TYPES:  # (cos, sin)
            q_ref[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
            used_locked[joint_name] = value
        elif joint_name in requested:  # floating, planar, spherical: left at neutral
            raise RobotError(
                f"joint {joint_name} has {joint.nv} degrees of freedom and can't be locked at one value"
            )
    return q_ref, used_locked


def _arm_limits(full: pin.Model, arm: list[int]) -> JointLimits:
    """Position and velocity limits of the arm joints ``arm`` (continuous joints: ±inf positions)."""
    lower, upper, velocity = [], [], []
    for j in arm:
        joint = full.joints[j]
        if joint.shortname() in CONTINUOUS_TYPES:
            lower.append(-np.inf)
            upper.append(np.inf)
        else:
            lower.append(full.lowerPositionLimit[joint.idx_q])
            upper.append(full.upperPositionLimit[joint.idx_q])
        velocity.append(full.velocityLimit[joint.idx_v])
    joint_names = tuple(str(full.names[j]) for j in arm)
    return JointLimits(np.array(lower), np.array(upper), np.array(velocity), names=joint_names)


def _checked_transform(T: ArrayLike, what: str) -> NDArray[np.float64]:
    matrix = np.array(T, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise RobotError(f"{what} must be a finite 4x4 transform, got shape {matrix.shape}")
    R = matrix[:3, :3]
    if not np.allclose(matrix[3], (0.0, 0.0, 0.0, 1.0)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise RobotError(f"{what} is not a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    if np.linalg.det(R) < 0:
        raise RobotError(f"{what} is a reflection, not a rotation")
    matrix[3] = (0.0, 0.0, 0.0, 1.0)
    matrix.setflags(write=False)
    return matrix


def _rebuild(
    urdf: str,
    name: str,
    tip_link: str,
    locked: dict[str, float],
    camera: tuple[str, NDArray[np.float64], str] | None,
) -> RobotModel:
    """Unpickling: build the model again from its URDF (pinocchio objects are not pickled)."""
    robot = RobotModel.from_urdf(urdf, name=name, tip_link=tip_link, locked=locked)
    if camera is not None:
        parent, T_parent_camera, frame = camera
        robot = robot.with_camera(parent, T_parent_camera, name=frame)
    return robot


class RobotModel:
    """One arm of a robot: joints, limits, links, an optional camera frame, and batched FK.

    Build it with :meth:`from_urdf` (or ``builtin_robot`` / ``load_robot``). It is immutable from
    the outside: :meth:`with_camera` returns a new model. ``pin_data`` is scratch space for
    pinocchio calls on ``pin_model``; the methods here don't use it.

    Attributes:
        name: "panda", "pr2" or what the caller passed.
        urdf: the URDF text it was built from.
        base_frame: the URDF root link; this is the world frame.
        tip_link: the link whose chain from the root defines the arm.
        joint_names: the n arm joints, base→tip.
        limits: limits of the arm joints (continuous joints have ±inf position limits).
        locked: value of every locked joint with a single coordinate [rad] or [m], after clamping.
        camera_frame: name of the added camera frame; None until :meth:`with_camera`.
        T_parent_camera: (4, 4) camera pose in ``camera_parent`` [m]; None without a camera.
        camera_parent: link the camera is mounted on; None without a camera.
        pin_model: the reduced pinocchio model (arm joints only, the others locked).
        pin_data: a ``pin.Data`` of ``pin_model``.
    """

    def __init__(
        self,
        *,
        name: str,
        urdf: str,
        base_frame: str,
        tip_link: str,
        requested_locked: dict[str, float],
        locked: dict[str, float],
        limits: JointLimits,
        link_names: tuple[str, ...],
        bare_model: pin.Model,
        camera: tuple[str, NDArray[np.float64], str] | None = None,
    ) -> None:
        """Internal; use :meth:`from_urdf`. ``bare_model`` is the reduced model without a camera."""
        self._name = name
        self._urdf = urdf
        self._base_frame = base_frame
        self._tip_link = tip_link
        self._requested_locked = requested_locked
        self._locked = locked
        self._limits = limits
        self._link_names = link_names
        self._link_set = frozenset(link_names)
        self._bare_model = bare_model
        if camera is None:
            pin_model = bare_model
        else:
            parent_link, T, frame_name = camera
            parent_id = bare_model.getFrameId(parent_link, pin.FrameType.BODY)
            parent = bare_model.frames[parent_id]
            placement = parent.placement * pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
            pin_model = pin.Model(bare_model)
            pin_model.addFrame(
                pin.Frame(frame_name, parent.parentJoint, parent_id, placement, pin.FrameType.OP_FRAME)
            )
        self._pin_model = pin_model
        self._pin_data = pin_model.createData()
        self._camera = camera
        self._joint_names = tuple(str(n) for n in list(pin_model.names)[1:])

        frame_ids: dict[str, int] = {}
        for i, frame in enumerate(pin_model.frames):
            best = frame_ids.get(frame.name)
            if best is None or _FRAME_PRIORITY[frame.type] < _FRAME_PRIORITY[pin_model.frames[best].type]:
                frame_ids[frame.name] = i
        self._frame_ids = frame_ids
        self._chains: dict[str, FrameChain] = {}

        joints = [pin_model.joints[j] for j in range(1, pin_model.njoints)]
        self._continuous = np.array([j.shortname() in CONTINUOUS_TYPES for j in joints], dtype=bool)
        self._idx_q = np.array([j.idx_q for j in joints], dtype=np.intp)
        # Angles in pinocchio's order and no continuous joint: the configuration is the angles.
        self._plain_q = pin_model.nq == len(joints) and bool(
            np.array_equal(self._idx_q, np.arange(len(joints))) and not self._continuous.any()
        )

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_urdf(
        cls,
        urdf: str,
        *,
        name: str = "urdf",
        tip_link: str | None = None,
        locked: Mapping[str, float] | None = None,
    ) -> RobotModel:
        """Build the arm model from URDF text.

        Args:
            urdf: the URDF document.
            name: what to call the robot.
            tip_link: last link of the arm chain. Default: the link whose chain from the root
                has the most revolute/continuous joints (ties: the first in document order).
            locked: position of joints off the arm [rad] or [m], by joint name; joints not given
                are locked at 0. Values are clamped into the joint's limits. Names that are not
                locked joints of this URDF (arm joints, other robots' joints) are ignored, so a
                whole joint state can be passed.

        Raises:
            RobotError: the text is not URDF, ``tip_link`` is not a link, or the chain to it has
                no revolute or continuous joint.
        """
        parsed = parse_urdf(urdf)
        full = parsed.model
        requested = {str(k): float(v) for k, v in (locked or {}).items()}
        body_ids = {f.name: i for i, f in enumerate(full.frames) if f.type == pin.FrameType.BODY}
        link_names = tuple(f.name for f in full.frames if f.type == pin.FrameType.BODY)
        if tip_link is None:
            ordered = [link for link in parsed.link_order if link in body_ids]
            ordered += [link for link in link_names if link not in set(ordered)]
            tip_link = max(ordered, key=lambda link: len(_movable_chain(full, body_ids[link])))
        elif tip_link not in body_ids:
            raise _unknown("tip link", tip_link, link_names, "links")
        arm = _movable_chain(full, body_ids[tip_link])
        if not arm:
            raise RobotError(
                f"the chain from {parsed.root_link} to {tip_link} has no revolute or continuous joint"
            )
        lock_ids = [j for j in range(1, full.njoints) if j not in set(arm)]
        q_ref, used_locked = _locked_configuration(full, lock_ids, requested)
        reduced = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else pin.Model(full)
        limits = _arm_limits(full, arm)
        reduced_names = tuple(str(n) for n in list(reduced.names)[1:])
        if reduced_names != limits.names:  # pragma: no cover - pinocchio keeps parents before children
            raise InternalError(
                f"reduced model joints {reduced_names} differ from the arm chain {limits.names}"
            )
        return cls(
            name=name,
            urdf=urdf,
            base_frame=parsed.root_link,
            tip_link=tip_link,
            requested_locked=requested,
            locked=used_locked,
            limits=limits,
            link_names=link_names,
            bare_model=reduced,
        )

    def with_camera(self, parent_link: str, T_parent_camera: ArrayLike, name: str = "camera") -> RobotModel:
        """A new model with a camera frame ``name`` mounted on ``parent_link``; ``self`` is unchanged.

        A camera added before is replaced (the model has at most one camera).

        Args:
            parent_link: a link of the robot (see :attr:`link_names`).
            T_parent_camera: (4, 4) pose of the camera (ROS optical frame) in ``parent_link`` [m].
            name: name of the new frame; must not be a frame of the URDF.

        Raises:
            RobotError: unknown parent link, a name already taken, or not a rigid transform.
        """
        if parent_link not in self._link_set:
            raise _unknown("camera parent link", parent_link, self._link_names, "links")
        T = _checked_transform(T_parent_camera, "T_parent_camera")
        if any(frame.name == name for frame in self._bare_model.frames):
            raise RobotError(f"camera frame name {name!r} is already a frame of the robot; choose another")
        return RobotModel(
            name=self._name,
            urdf=self._urdf,
            base_frame=self._base_frame,
            tip_link=self._tip_link,
            requested_locked=self._requested_locked,
            locked=self._locked,
            limits=self._limits,
            link_names=self._link_names,
            bare_model=self._bare_model,
            camera=(parent_link, T, name),
        )

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self._urdf, self._name, self._tip_link, self._requested_locked, self._camera))

    def __repr__(self) -> str:
        camera = f"{self.camera_frame!r} on {self.camera_parent!r}" if self._camera else "None"
        return (
            f"RobotModel(name={self._name!r}, joints={self.n_joints}, base={self._base_frame!r}, "
            f"tip={self._tip_link!r}, camera={camera})"
        )

    # ---------------------------------------------------------------- read-only attributes

    name = ReadOnly[str]('What the robot is called: "panda", "pr2" or what the caller passed.')
    urdf = ReadOnly[str]("The URDF text the model was built from.")
    base_frame = ReadOnly[str]("The URDF root link; the world frame.")
    tip_link = ReadOnly[str]("The link whose chain from the root defines the arm.")
    joint_names = ReadOnly[tuple[str, ...]]("The n arm joints, base→tip.")
    limits = ReadOnly[JointLimits]("Position [rad] and velocity [rad/s] limits of the arm joints.")
    pin_model = ReadOnly[pin.Model]("The reduced pinocchio model: the arm joints, every other joint locked.")
    pin_data = ReadOnly[pin.Data]("A ``pin.Data`` of :attr:`pin_model`, scratch space for pinocchio calls.")
    link_names = ReadOnly[tuple[str, ...]](
        "Every URDF link (pinocchio BODY frames), including those after the tip."
    )

    @property
    def n_joints(self) -> int:
        """Number n of arm joints."""
        return len(self._joint_names)

    @property
    def locked(self) -> dict[str, float]:
        """Value each single-coordinate locked joint is held at [rad] or [m] (a copy)."""
        return dict(self._locked)

    @property
    def camera_frame(self) -> str | None:
        """Name of the added camera frame; None until :meth:`with_camera`."""
        return self._camera[2] if self._camera else None

    @property
    def T_parent_camera(self) -> NDArray[np.float64] | None:
        """(4, 4) camera pose in :attr:`camera_parent` [m] (read-only); None without a camera."""
        return self._camera[1] if self._camera else None

    @property
    def camera_parent(self) -> str | None:
        """Link the camera is mounted on; None without a camera."""
        return self._camera[0] if self._camera else None

    def has_link(self, name: str) -> bool:
        """Whether ``name`` is a URDF link of the robot."""
        return name in self._link_set

    def has_frame(self, name: str) -> bool:
        """Whether :meth:`T_world_frame` knows ``name`` (a link, a joint or the camera frame)."""
        return name in self._frame_ids

    # ---------------------------------------------------------------- joints

    def _angles(self, q: ArrayLike) -> NDArray[np.float64]:
        angles = np.asarray(q, dtype=float)
        if angles.ndim == 0 or angles.shape[-1] != self.n_joints:
            raise RobotError(
                f"expected joint angles of shape ({self.n_joints},) or (N, {self.n_joints}) "
                f"for {self._name}, got shape {angles.shape}"
            )
        return angles

    def to_pin_q(self, q: ArrayLike) -> NDArray[np.float64]:
        """Configuration of :attr:`pin_model` from joint angles.

        Args:
            q: (..., n) joint angles [rad].

        Returns:
            (..., nq) pinocchio configuration; a continuous joint takes two entries (cos, sin).
        """
        angles = self._angles(q)
        if self._plain_q:
            return angles.copy()  # what the general way gives, without its index arithmetic
        out = np.empty((*angles.shape[:-1], self._pin_model.nq))
        plain = ~self._continuous
        out[..., self._idx_q[plain]] = angles[..., plain]
        out[..., self._idx_q[self._continuous]] = np.cos(angles[..., self._continuous])
        out[..., self._idx_q[self._continuous] + 1] = np.sin(angles[..., self._continuous])
        return out

    def from_pin_q(self, q_pin: ArrayLike) -> NDArray[np.float64]:
        """Joint angles (..., n) [rad] from a configuration (..., nq) of :attr:`pin_model`.

        Continuous joints come back in (-π, π].
        """
        config = np.asarray(q_pin, dtype=float)
        if config.ndim == 0 or config.shape[-1] != self._pin_model.nq:
            raise RobotError(
                f"expected a pinocchio configuration of length {self._pin_model.nq}, got shape {config.shape}"
            )
        out = np.empty((*config.shape[:-1], self.n_joints))
        plain = ~self._continuous
        out[..., plain] = config[..., self._idx_q[plain]]
        cos = config[..., self._idx_q[self._continuous]]
        sin = config[..., self._idx_q[self._continuous] + 1]
        out[..., self._continuous] = np.arctan2(sin, cos)
        return out

    def joint_index(self, names: Sequence[str]) -> NDArray[np.intp]:
        """Where each arm joint sits in a joint-state name list.

        Args:
            names: joint names of a ``JointState`` message, in its order; extra names (fingers,
                other joints) are fine. A repeated name counts at its first position.

        Returns:
            (n,) int array: ``positions[index]`` gives the arm joint angles in :attr:`joint_names`
            order.

        Raises:
            RobotError: ``joint state lacks the robot's joints: a, b (it has: x, y, ...)``.
        """
        position: dict[str, int] = {}
        for i, joint in enumerate(names):
            position.setdefault(str(joint), i)
        missing = [joint for joint in self._joint_names if joint not in position]
        if missing:
            listed = [str(joint) for joint in names]
            has = _listing(listed, limit=20) if listed else "no joints"
            raise RobotError(f"joint state lacks the robot's joints: {', '.join(missing)} (it has: {has})")
        return np.array([position[joint] for joint in self._joint_names], dtype=np.intp)

    def clip(self, q: ArrayLike, margin: float = 1e-4) -> NDArray[np.float64]:
        """Joint angles (n,) or (N, n) [rad] clamped ``margin`` [rad] inside the limits (a new array)."""
        return self._limits.clip(q, margin)

    # ---------------------------------------------------------------- kinematics

    def _chain(self, frame: str) -> FrameChain:
        chain = self._chains.get(frame)
        if chain is None:
            frame_id = self._frame_ids.get(frame)
            if frame_id is None:
                valid = list(self._link_names) + ([self.camera_frame] if self.camera_frame else [])
                raise _unknown("frame", frame, valid, "links")
            chain = FrameChain.from_pinocchio(self._pin_model, frame_id)
            self._chains[frame] = chain
        return chain

    def T_world_frame(self, q: ArrayLike, frame: str) -> NDArray[np.float64]:
        """Pose of a frame in the world (the base frame), batched.

        Args:
            q: (n,) or (N, n) joint angles [rad] (any leading batch shape works).
            frame: a link, joint or the camera frame; links after the tip (hand, fingers held at
                their locked values) and links off the arm (constant poses) are fine.

        Returns:
            (4, 4) or (N, 4, 4) T_world_frame [m].
        """
        angles = self._angles(q)
        return self._chain(frame).transforms(angles)

    def T_world_camera(self, q: ArrayLike) -> NDArray[np.float64]:
        """Pose of the camera frame in the world: (n,) → (4, 4), (N, n) → (N, 4, 4) [m].

        Raises:
            RobotError: no camera was added with :meth:`with_camera`.
        """
        if self._camera is None:
            raise RobotError(f"robot {self._name} has no camera frame; mount one with with_camera()")
        return self.T_world_frame(q, self._camera[2])
