"""Belief model of active exploration (paper Sec. IV): camera, visibility, EKF, cost.

Example::

    problem = ExplorationProblem.from_frontiers(robot, frontier_set, q0, horizon=5, regions=2)
    costs = problem.cost(U)  # U (N, T, n) [rad] → (N,)
    f, g = problem.cost_and_gradient(U[0], slope=27.0)  # g (T, n), central differences
"""

from __future__ import annotations

from occlugrasp_cli.belief.camera import CARMINE, CameraModel, DepthNoise, camera_poses
from occlugrasp_cli.belief.differences import FD_STEP, central_difference
from occlugrasp_cli.belief.ekf import ekf_update, information_increment, trace_of_inverse
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.belief.evaluation import Evaluation
from occlugrasp_cli.belief.options import BeliefOptions
from occlugrasp_cli.belief.problem import ExplorationProblem
from occlugrasp_cli.belief.visibility import (
    OCCLUDER_MODES,
    CentringTerm,
    Occluders,
    ShadowTerms,
    centring_term,
    frustum_signed_distance,
    shadow_signed_distance,
    shared_shadow_signed_distance,
    smooth_max,
    visibility,
    visible_signed_distance,
)

__all__ = [
    "CARMINE",
    "FD_STEP",
    "OCCLUDER_MODES",
    "BeliefError",
    "BeliefOptions",
    "CameraModel",
    "CentringTerm",
    "DepthNoise",
    "Evaluation",
    "ExplorationProblem",
    "Occluders",
    "ShadowTerms",
    "camera_poses",
    "central_difference",
    "centring_term",
    "ekf_update",
    "frustum_signed_distance",
    "information_increment",
    "shadow_signed_distance",
    "shared_shadow_signed_distance",
    "smooth_max",
    "trace_of_inverse",
    "visibility",
    "visible_signed_distance",
]
