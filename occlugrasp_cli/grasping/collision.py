"""Obstacles for the grasp and the arm's collision checker, under one name.

The pieces live in their own modules: :mod:`.obstacles` (the fused map as cells, the table, boxes,
a mesh; built on :mod:`.cells`), :mod:`.views` (which unknown space the cameras saw hidden) and
:mod:`.checker` (the arm against the obstacles). Everything is importable from here as well.
"""

from __future__ import annotations

from .checker import CollisionChecker, PathContact, trajectory_contacts
from .obstacles import Obstacle, Obstacles, box_obstacles, map_obstacles, mesh_obstacles
from .views import CameraViews, HiddenSpace

__all__ = [
    "CameraViews",
    "CollisionChecker",
    "HiddenSpace",
    "Obstacle",
    "Obstacles",
    "PathContact",
    "box_obstacles",
    "map_obstacles",
    "mesh_obstacles",
    "trajectory_contacts",
]
