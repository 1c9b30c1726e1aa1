"""The swept cylinders hold every placement of every arm shape, whatever the joints."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from occlugrasp_cli.robot import ArmGeometry, RobotModel
from occlugrasp_cli.robot.swept import _points, swept_cylinders

from .conftest import random_q


def test_every_shape_stays_inside_its_cylinder_at_random_joints(
    robot: RobotModel, rng: np.random.Generator
) -> None:
    geometry = ArmGeometry.from_robot(robot)
    cylinders = swept_cylinders(geometry)
    assert len(cylinders) == len(geometry)
    assert all(c is not None for c in cylinders)  # every built-in arm: revolute joints, convex shapes
    model = robot.pin_model
    data = model.createData()
    gmodel = geometry.geometry_model
    gdata = gmodel.createData()
    joints = [c.joints for c in cylinders if c is not None]
    assert min(joints) == 1 and max(joints) == robot.n_joints
    for q in random_q(robot, rng, 200):
        pin.updateGeometryPlacements(model, data, gmodel, gdata, robot.to_pin_q(q))
        for k, c in enumerate(cylinders):
            assert c is not None
            local = _points(gmodel.geometryObjects[k].geometry)
            assert local is not None
            T = gdata.oMg[k]
            x = local @ np.asarray(T.rotation).T + np.asarray(T.translation)
            rel = x - c.origin
            h = rel @ c.axis
            r = np.linalg.norm(rel - h[:, None] * c.axis, axis=1)
            assert np.all(h >= c.low - 1e-9) and np.all(h <= c.high + 1e-9)
            assert np.all(r <= c.radius + 1e-9)


def test_the_first_links_cylinders_are_tight_about_the_base(robot: RobotModel) -> None:
    cylinders = [c for c in swept_cylinders(ArmGeometry.from_robot(robot)) if c is not None]
    first = [c for c in cylinders if c.joints == 1]
    # The link the first joint turns only spins about its axis: a narrow cylinder, nothing like the reach.
    assert first and max(c.radius for c in first) < 0.5 * max(c.radius for c in cylinders)
