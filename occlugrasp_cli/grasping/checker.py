"""Whether the arm at given joints touches the obstacles: :class:`CollisionChecker`, and every contact
along a path (:func:`trajectory_contacts`).

The checker puts the arm's shapes and the obstacles in one pinocchio ``GeometryModel`` (arm shape
× obstacle pairs) so forward kinematics, placements and every coal query run in C++. ``padding``
[m] is coal's security margin: closer than that counts as a collision. Self-collision is not
checked (the arm's own joint limits keep the Panda from folding into itself in most of its range;
a grasp path is short).

Two shortcuts leave every answer as it was: pairs whose shape can't reach the obstacle at any
joints (:mod:`..robot.swept`: the Panda's first link beside the base) are not queried, and a
configuration asked again (the dense re-checks step to the same joints) is answered from memory.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..robot import RobotModel
from ..robot.collision import ArmGeometry
from ..robot.swept import SweptCylinder, swept_cylinders
from .obstacles import Obstacle, Obstacles
from .poses import GraspError

__all__ = ["CollisionChecker", "PathContact", "joint_steps", "trajectory_contacts"]


class PathContact(NamedTuple):
    """A colliding sample of a path: ``segment`` index k (between waypoints k and k+1), ``s`` in [0, 1]
    along it, the joints ``q`` (n,) [rad] and ``what`` was hit (a :meth:`CollisionChecker.first_contact` message)."""

    segment: int
    s: float
    q: NDArray[np.float64]
    what: str


def joint_steps(q0: NDArray[np.float64], q1: NDArray[np.float64], resolution: float) -> int:
    """How many equal steps take q0 to q1 (n,) [rad] with no joint moving more than ``resolution`` [rad] a step."""
    return max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / resolution - 1e-9))


def _bisection_order(k: int) -> list[int]:
    """Indices 1 … k−1 in coarse-to-fine order (midpoints first): a collision is usually found early."""
    order: list[int] = []
    seen = {0, k}
    queue = [(0, k)]
    while queue:
        nxt = []
        for a, b in queue:
            if b - a < 2:
                continue
            m = (a + b) // 2
            if m not in seen:
                seen.add(m)
                order.append(m)
            nxt += [(a, m), (m, b)]
        queue = nxt
    return order


class CollisionChecker:
    """Whether the arm at joints q touches the obstacles (closer than ``padding``), counting calls.

    Args:
        robot: the arm.
        geometry: its collision shapes; None builds :meth:`ArmGeometry.from_robot` (moving links).
        obstacles: what it must not touch.
        padding: coal security margin [m]: shapes closer than this count as touching.

    Attributes:
        checks: configurations checked so far (every :meth:`is_free`, also inside segments).
    """

    def __init__(
        self,
        robot: RobotModel,
        geometry: ArmGeometry | None,
        obstacles: Obstacles,
        *,
        padding: float = 0.01,
    ) -> None:
        checks.number(padding, "collision padding", GraspError, ge=0, unit="m")
        geometry = geometry if geometry is not None else ArmGeometry.from_robot(robot)
        if geometry.robot.joint_names != robot.joint_names:
            raise GraspError("the arm geometry was built for another robot's joints")
        self.robot = robot
        self.geometry = geometry
        self.obstacles = obstacles
        self.padding = float(padding)
        self.checks = 0
        self._model = robot.pin_model
        self._data = self._model.createData()
        # The shapes hang on frames of the geometry's robot; a camera frame added later is
        # appended, so link frame ids are the same in ``robot.pin_model``.
        # Pairs whose shape can't reach the obstacle at any joints never collide: left out of the
        # collision queries (every answer stays the same), kept for distances.
        self._gmodel, self._all_pairs = _geometry_model(geometry, obstacles)
        self.skipped = 0
        for j, part in enumerate(obstacles.parts, start=len(geometry)):
            for i in _never_touching(_swept(geometry), part, self.padding):
                self._gmodel.removeCollisionPair(pin.CollisionPair(i, j))
                self.skipped += 1
        self._gdata = self._gmodel.createData()
        for request in self._gdata.collisionRequests:
            request.security_margin = self.padding
            request.num_max_contacts = 1
        self._pairs = [(int(p.first), int(p.second)) for p in self._gmodel.collisionPairs]
        self._full: tuple[pin.GeometryModel, pin.GeometryData] | None = None  # for distance()
        self._known: dict[bytes, bool] = {}  # is_free by the angles' bytes
        # The arm's angles are its pinocchio configuration (no continuous joint): passed as they are.
        self._plain = robot.pin_model.nq == robot.n_joints and bool(
            np.array_equal(robot.to_pin_q(np.arange(robot.n_joints, dtype=float)), np.arange(robot.n_joints))
        )

    def __repr__(self) -> str:
        return (
            f"CollisionChecker(robot={self.robot.name!r}, shapes={len(self.geometry)}, "
            f"obstacles={[p.name for p in self.obstacles.parts]}, padding={self.padding})"
        )

    def _pin_q(self, q: ArrayLike) -> NDArray[np.float64]:
        angles = np.asarray(q, dtype=float)
        if angles.shape != (self.robot.n_joints,):
            raise GraspError(
                f"expected joint angles of shape ({self.robot.n_joints},), got shape {angles.shape}"
            )
        return angles if self._plain else self.robot.to_pin_q(angles)

    def is_free(self, q: ArrayLike) -> bool:
        """True when no arm shape is within ``padding`` of an obstacle at joints q (n,) [rad].

        Each configuration is asked of coal once: the dense re-checks of a path (the segments
        OMPL found, the approach, :func:`trajectory_contacts`) step to the same joints again."""
        self.checks += 1
        if not self._pairs:
            return True
        angles = self._pin_q(q)
        key = angles.tobytes()
        free = self._known.get(key)
        if free is None:
            free = not pin.computeCollisions(self._model, self._data, self._gmodel, self._gdata, angles, True)
            if len(self._known) >= _KNOWN_MOST:
                self._known.clear()
            self._known[key] = free
        return free

    def first_contact(self, q: ArrayLike) -> str | None:
        """What the arm touches at q (n,) [rad], e.g. ``"panda_link5 hits the map at (0.61, 0.02, 0.33)"``; None if free."""
        self.checks += 1
        if not self._pairs:
            return None
        angles = self._pin_q(q)
        if self._known.get(angles.tobytes()) is True:  # the same pairs found nothing there
            return None
        if not pin.computeCollisions(self._model, self._data, self._gmodel, self._gdata, angles, False):
            return None
        for k, (i, j) in enumerate(self._pairs):
            result = self._gdata.collisionResults[k]
            if result.isCollision():
                link = self.geometry.links[i]
                what = self._gmodel.geometryObjects[j].name
                pos = self._contact_point(k, i, j)
                if pos is None:
                    return f"{link} hits {what}"
                x, y, z = pos
                return f"{link} hits {what} at ({x:.3f}, {y:.3f}, {z:.3f})"
        return "a collision"  # pragma: no cover - computeCollisions said so but no pair has it

    def _contact_point(self, k: int, i: int, j: int) -> NDArray[np.float64] | None:
        """A world point of the contact of pair k (arm shape i, obstacle j), after a collision query."""
        result = self._gdata.collisionResults[k]
        if result.numContacts() > 0:
            pos = np.asarray(result.getContact(0).pos, dtype=float)
            if np.all(np.isfinite(pos)):
                return pos
        # pinocchio leaves NaN positions for some pairs (octrees within the margin): ask coal directly.
        objects = self._gmodel.geometryObjects
        request = coal.CollisionRequest()
        request.security_margin = self.padding
        res = coal.CollisionResult()
        T_i, T_j = self._gdata.oMg[i], self._gdata.oMg[j]
        coal.collide(
            objects[i].geometry,
            coal.Transform3s(T_i.rotation, T_i.translation),
            objects[j].geometry,
            coal.Transform3s(T_j.rotation, T_j.translation),
            request,
            res,
        )
        if res.isCollision():
            contact = res.getContact(0)
            for pos in (
                np.asarray(contact.pos, dtype=float),
                np.asarray(contact.getNearestPoint2(), dtype=float),
            ):
                if np.all(np.isfinite(pos)):
                    return pos
        return None

    def distance(self, q: ArrayLike) -> float:
        """Smallest distance [m] between an arm shape and an obstacle at q (n,) [rad]; inf without obstacles.

        Negative (or 0) when touching; padding is not subtracted.
        """
        self.checks += 1
        if not self._all_pairs:
            return math.inf
        if self._full is None:
            full, _ = _geometry_model(self.geometry, self.obstacles)
            self._full = (full, full.createData())
        gmodel, gdata = self._full
        pin.computeDistances(self._model, self._data, gmodel, gdata, self._pin_q(q))
        return float(min(r.min_distance for r in gdata.distanceResults))

    def segment_is_free(self, q0: ArrayLike, q1: ArrayLike, resolution: float = 0.02) -> bool:
        """Whether the straight joint-space segment q0 → q1 is free, checked every ``resolution`` [rad].

        Both ends are checked; intermediate states are at most ``resolution`` apart in every
        joint, visited midpoints first.
        """
        a, b = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
        checks.number(resolution, "check resolution", GraspError, gt=0, unit="rad")
        if not self.is_free(a) or not self.is_free(b):
            return False
        k = joint_steps(a, b, resolution)
        return all(self.is_free(a + (i / k) * (b - a)) for i in _bisection_order(k))

    def reset_count(self) -> None:
        """Set :attr:`checks` back to 0."""
        self.checks = 0


def _geometry_model(
    geometry: ArmGeometry, obstacles: Obstacles
) -> tuple[pin.GeometryModel, list[tuple[int, int]]]:
    """The arm's shapes and the obstacles in one model (obstacle j after the S arm shapes, on the
    universe), with every pair (arm shape, obstacle), obstacle by obstacle."""
    # The shapes hang on frames of the geometry's robot; a camera frame added later is
    # appended, so link frame ids are the same in ``robot.pin_model``.
    gmodel = pin.GeometryModel(geometry.geometry_model)
    for part in obstacles.parts:
        T = part.T_world_obstacle
        placement = pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))
        gid = gmodel.addGeometryObject(pin.GeometryObject(part.name, 0, 0, placement, part.geometry))
        for i in range(len(geometry)):
            gmodel.addCollisionPair(pin.CollisionPair(i, gid))
    return gmodel, [(int(p.first), int(p.second)) for p in gmodel.collisionPairs]


_KNOWN_MOST = 50_000  # configurations a checker remembers (~10 MB) before it starts afresh

_SWEPT: dict[int, tuple[ArmGeometry, list[SweptCylinder | None]]] = {}
_SWEPT_SLACK = 1e-3  # [m] more than coal's tolerances: a pair is left out only this clear of the margin


def _swept(geometry: ArmGeometry) -> list[SweptCylinder | None]:
    """:func:`swept_cylinders` of ``geometry``, computed once per geometry (checkers are many)."""
    held = _SWEPT.get(id(geometry))
    if held is None or held[0] is not geometry:
        held = (geometry, swept_cylinders(geometry))
        if len(_SWEPT) > 16:
            _SWEPT.clear()
        _SWEPT[id(geometry)] = held
    return held[1]


def _never_touching(swept: list[SweptCylinder | None], part: Obstacle, padding: float) -> list[int]:
    """The arm shapes (indices) that come within ``padding`` [m] of ``part`` at no joints.

    Shapes moved by fewer joints first; once a shape reaches the part, those moved by more joints
    are not asked (their cylinders are larger; their pairs are kept, which is always right)."""
    out: list[int] = []
    reached = None
    for i in sorted((i for i, s in enumerate(swept) if s is not None), key=lambda i: swept[i].joints):  # type: ignore[union-attr]
        joints = swept[i].joints  # type: ignore[union-attr]
        if reached is not None and joints > reached:
            break
        if _may_touch(swept[i], part, padding):
            reached = joints
        else:
            out.append(i)
    return out


def _may_touch(swept: SweptCylinder | None, part: Obstacle, padding: float) -> bool:
    """Whether an arm shape swept within ``swept`` may come within ``padding`` [m] of ``part``."""
    if swept is None:
        return True
    cylinder, T = swept.shape(padding + _SWEPT_SLACK)
    T_part = part.T_world_obstacle
    request, result = coal.CollisionRequest(), coal.CollisionResult()
    return bool(
        coal.collide(
            cylinder, T, part.geometry, coal.Transform3s(T_part[:3, :3], T_part[:3, 3]), request, result
        )
    )


def trajectory_contacts(
    checker: CollisionChecker, path: ArrayLike, resolution: float = 0.02, *, limit: int | None = None
) -> list[PathContact]:
    """Every colliding sample of a joint path (K, n) [rad], sampled every ``resolution`` [rad] per segment.

    Samples are the waypoints and the points between them at most ``resolution`` apart in every
    joint; ``limit`` stops after that many contacts. Empty when the whole path is free.
    """
    q = np.asarray(path, dtype=float)
    if q.ndim != 2 or q.shape[1] != checker.robot.n_joints or len(q) == 0:
        raise GraspError(f"a path must be joint angles of shape (K, {checker.robot.n_joints}), got {q.shape}")
    checks.number(resolution, "check resolution", GraspError, gt=0, unit="rad")
    out: list[PathContact] = []
    samples: list[tuple[int, float, NDArray[np.float64]]] = [(0, 0.0, q[0])]
    for k in range(len(q) - 1):
        steps = joint_steps(q[k], q[k + 1], resolution)
        samples += [(k, i / steps, q[k] + (i / steps) * (q[k + 1] - q[k])) for i in range(1, steps + 1)]
    for segment, s, config in samples:
        # is_free stops at the first colliding pair; only a contact asks what it is.
        if checker.is_free(config):
            continue
        checker.checks -= 1  # first_contact counts this sample again
        what = checker.first_contact(config)
        if what is not None:
            out.append(PathContact(segment, s, config.copy(), what))
            if limit is not None and len(out) >= limit:
                break
    return out
