"""Grasp handles (ten Pas & Platt), their scores, grasp poses, IK and collision-free grasp trajectories.

detection = detect_handles(points, normals, HandleOptions(), rng)
plan = plan_grasp(robot, tsdf_map, detection, q_start, surface_points=points, recorded_joints=joints)
"""

from .checker import CollisionChecker, PathContact, trajectory_contacts
from .grasp import find_and_plan_grasp, plan_grasp
from .handles import Handle, HandleDetection, HandleError, HandleOptions, Shell, detect_handles
from .obstacles import Obstacle, Obstacles, box_obstacles, map_obstacles, mesh_obstacles
from .paths import PLANNERS, PathOptions, PathResult, plan_path, straight_path, time_path
from .plan import GraspOptions, GraspPlan
from .poses import (
    GRASP_SPEED,
    GRIPPERS,
    GraspError,
    GraspPose,
    Gripper,
    between_fingers,
    grasp_candidates,
    gripper_for,
)
from .reach import approach_ik
from .score import HandleScore, free_space_lookup, handle_score
from .table import table_plane
from .views import CameraViews, HiddenSpace

__all__ = [
    "GRASP_SPEED",
    "GRIPPERS",
    "PLANNERS",
    "CameraViews",
    "CollisionChecker",
    "GraspError",
    "GraspOptions",
    "GraspPlan",
    "GraspPose",
    "Gripper",
    "Handle",
    "HandleDetection",
    "HandleError",
    "HandleOptions",
    "HandleScore",
    "HiddenSpace",
    "Obstacle",
    "Obstacles",
    "PathContact",
    "PathOptions",
    "PathResult",
    "Shell",
    "approach_ik",
    "between_fingers",
    "box_obstacles",
    "detect_handles",
    "find_and_plan_grasp",
    "free_space_lookup",
    "grasp_candidates",
    "gripper_for",
    "handle_score",
    "map_obstacles",
    "mesh_obstacles",
    "plan_grasp",
    "plan_path",
    "straight_path",
    "table_plane",
    "time_path",
    "trajectory_contacts",
]
