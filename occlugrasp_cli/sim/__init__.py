"""The simulator: scene files and built-in scenes, the depth renderer, the simulated arm and recorder."""

from .motion import (
    MOTIONS,
    JointTrajectory,
    MotionPlan,
    RevealOptions,
    load_motion,
    plan_reveal,
    reveal,
    write_motion_file,
)
from .recorder import Recording, record_session
from .render import DepthRenderer, NoiseModel
from .scene import BUILTIN_SCENES, Handle, Scene, SceneObject, load_scene, parse_scene
from .views import Clearance, HandleView, ViewOptions, handle_views
from .world import SimWorld

__all__ = [
    "BUILTIN_SCENES",
    "MOTIONS",
    "Clearance",
    "DepthRenderer",
    "Handle",
    "HandleView",
    "JointTrajectory",
    "MotionPlan",
    "NoiseModel",
    "Recording",
    "RevealOptions",
    "Scene",
    "SceneObject",
    "SimWorld",
    "ViewOptions",
    "handle_views",
    "load_motion",
    "load_scene",
    "parse_scene",
    "plan_reveal",
    "record_session",
    "reveal",
    "write_motion_file",
]
