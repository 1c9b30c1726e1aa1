"""Synthetic planning scenes: the Panda's wrist camera, a square occluder face, a region behind it."""

from __future__ import annotations

import functools

import numpy as np

from occlugrasp_cli.belief import BeliefOptions, CameraModel, ExplorationProblem
from occlugrasp_cli.frontiers import Frontier, FrontierSet, OrientedBox, Plane, Region
from occlugrasp_cli.robot import RobotModel, builtin_robot

from ..conftest import MOUNT

# The kitchen scene's start: the camera ~0.58 m above the table, looking forward and down.
Q_START = np.array([0.0, -1.2, 0.0, -2.9, 0.0, 2.7, 0.785])
TABLE = Plane(np.array([0.0, 0.0, 1.0]), 0.0, 0)  # z = 0
COVARIANCE = np.diag([0.004, 0.003, 0.002])  # [m²]


@functools.cache
def camera_robot() -> RobotModel:
    """The Panda with the real wrist-camera calibration on panda_link8."""
    return builtin_robot("panda").with_camera("panda_link8", MOUNT, name="camera")


def camera_pose(q: np.ndarray = Q_START) -> np.ndarray:
    return camera_robot().T_world_camera(q)


def occluded_scene(
    q: np.ndarray = Q_START,
    *,
    face_distance: float = 0.5,
    face_size: float = 0.16,
    depth: float = 0.05,
    region_distance: float = 0.8,
    region_offset: tuple[float, float] = (0.03, 0.02),
    with_region: bool = True,
    table: Plane | None = TABLE,
) -> FrontierSet:
    """A square box face ``face_distance`` [m] ahead of the camera at ``q``, facing it, and a region
    ``region_distance`` [m] ahead (offset in the camera's x, y by ``region_offset`` [m]) in its shadow."""
    T = camera_pose(q)
    R, o = T[:3, :3], T[:3, 3]
    centre = o + (face_distance + depth / 2) * R[:, 2]
    box = OrientedBox(centre, R.copy(), np.array([face_size, face_size, depth]), "upright")
    faces = box.faces()
    c, n, corners = min(faces, key=lambda f: float(np.linalg.norm(f[0] - o)))
    frontier = Frontier(corners, c, n)
    mean = o + region_distance * R[:, 2] + region_offset[0] * R[:, 0] + region_offset[1] * R[:, 1]
    regions = (Region(mean, R @ COVARIANCE @ R.T, 500, box, frontier, 100),) if with_region else ()
    return FrontierSet(o, table, regions, (frontier,), (box,))


def occluded_problem(
    horizon: int = 3, options: BeliefOptions | None = None, q: np.ndarray = Q_START, **scene: object
) -> ExplorationProblem:
    """The :func:`occluded_scene` as an exploration problem (Carmine camera)."""
    return ExplorationProblem.from_frontiers(
        camera_robot(),
        occluded_scene(q, **scene),  # type: ignore[arg-type]
        q,
        horizon=horizon,
        regions=2,
        camera=CameraModel(),
        options=options,
    )
