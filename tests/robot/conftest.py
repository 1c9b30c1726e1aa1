"""Fixtures for the robot tests: the built-in robots and random joint angles inside their limits."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.robot import BUILTIN_ROBOTS, RobotModel, builtin_robot


def random_q(robot: RobotModel, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Joint angles (n_joints,) or (n, n_joints) [rad] uniform inside the limits (±π if continuous)."""
    lower = np.where(np.isfinite(robot.limits.lower), robot.limits.lower, -np.pi)
    upper = np.where(np.isfinite(robot.limits.upper), robot.limits.upper, np.pi)
    shape = (robot.n_joints,) if n is None else (n, robot.n_joints)
    return rng.uniform(lower, upper, shape)


@pytest.fixture(params=BUILTIN_ROBOTS)
def robot(request: pytest.FixtureRequest) -> RobotModel:
    """Each built-in robot in turn."""
    return builtin_robot(request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20150526)
