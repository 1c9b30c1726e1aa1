"""Where an arm shape can ever be: a cylinder about the arm's first joint axis holding every
placement of the shape over all joint values (:func:`swept_cylinders`).

A collision checker drops the pairs (shape, obstacle) whose cylinder the obstacle does not reach:
they can't collide at any joints, and skipping them leaves every answer as it was (the base
links of a Panda sit among the map cells beside the robot and cost a third of a check).

The bound: the first joint turns about a fixed axis through a fixed point o₁. A shape on the
first joint's link turns rigidly about it, so its axial coordinates (along the axis) and its
distances from the axis keep their ranges. A shape further out lies within
``R = Σ |o_{i+1} − o_i| + max |x − o_m|`` of the second joint's origin o₂ (the distances between
successive revolute joints' origins, and of the shape's points from its own joint's origin,
are rigid), and o₂ turns about the first axis: the shape stays within R of that circle.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from occlugrasp_cli.robot.collision import ArmGeometry
from occlugrasp_cli.robot.kinematics import joint_axis

__all__ = ["SweptCylinder", "swept_cylinders"]


class SweptCylinder(NamedTuple):
    """A cylinder [m] about the first joint's axis: its base point ``origin`` (3,), unit ``axis``
    (3,), ``radius`` and axial range ``[low, high]`` from the origin along the axis; ``joints``:
    how many joints move the shape (the cylinders grow with them)."""

    origin: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    low: float
    high: float
    joints: int

    def shape(self, grow: float) -> tuple[coal.Cylinder, coal.Transform3s]:
        """The cylinder grown by ``grow`` [m] on every side, as a coal shape and its pose."""
        z = self.axis
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        centre = self.origin + 0.5 * (self.low + self.high) * z
        cylinder = coal.Cylinder(self.radius + grow, self.high - self.low + 2.0 * grow)
        return cylinder, coal.Transform3s(R, centre)


def _points(geometry: coal.CollisionGeometry) -> NDArray[np.float64] | None:
    """Points (P, 3) whose convex hull holds the shape, in its frame; None for a shape without them."""
    if isinstance(geometry, coal.ConvexBase):
        points = geometry.points() if callable(geometry.points) else geometry.points
        return np.asarray(points, dtype=float).reshape(-1, 3)
    if isinstance(geometry, coal.Box):
        h = np.asarray(geometry.halfSide, dtype=float)
        return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    if isinstance(geometry, coal.Sphere):
        r = float(geometry.radius)
        return np.vstack([np.eye(3), -np.eye(3)]) * r * np.sqrt(3.0)  # a cube around the ball
    return None


def _chain(model: pin.Model, joint: int) -> list[int] | None:
    """The revolute joints from the root to ``joint``, or None if one is not revolute."""
    chain = []
    while joint > 0:
        if joint_axis(model.joints[joint]) is None:
            return None
        chain.append(joint)
        joint = int(model.parents[joint])
    return chain[::-1]


def swept_cylinders(geometry: ArmGeometry) -> list[SweptCylinder | None]:
    """Per shape of ``geometry``, a cylinder holding it at every joint value (module docstring);
    None where no bound is made (a shape on no joint, a non-revolute joint, an unknown shape type)."""
    robot = geometry.robot
    model = robot.pin_model
    data = model.createData()
    pin.forwardKinematics(model, data, robot.to_pin_q(np.zeros(robot.n_joints)))
    out: list[SweptCylinder | None] = []
    for obj in geometry.geometry_model.geometryObjects:
        chain = _chain(model, int(obj.parentJoint))
        local = _points(obj.geometry)
        if not chain or local is None:
            out.append(None)
            continue
        first = data.oMi[chain[0]]
        o = np.array(first.translation, dtype=float)
        axis_local = joint_axis(model.joints[chain[0]])
        assert axis_local is not None  # _chain checked it
        a = np.array(first.rotation, dtype=float) @ axis_local
        a /= np.linalg.norm(a)
        T = data.oMi[int(obj.parentJoint)] * obj.placement
        x = local @ np.array(T.rotation).T + np.array(T.translation)  # (P, 3) world at q = 0
        if len(chain) == 1:
            rel = x - o
            h = rel @ a
            r = float(np.max(np.linalg.norm(rel - h[:, None] * a, axis=1)))
            out.append(SweptCylinder(o, a, r, float(h.min()), float(h.max()), 1))
            continue
        origins = [np.array(data.oMi[j].translation, dtype=float) for j in chain]
        R = sum(float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(origins[1:]))
        R += float(np.max(np.linalg.norm(x - origins[-1], axis=1)))
        rel = origins[1] - o
        h_c = float(rel @ a)
        rho = float(np.linalg.norm(rel - h_c * a))
        out.append(SweptCylinder(o, a, rho + R, h_c - R, h_c + R, len(chain)))
    return out
