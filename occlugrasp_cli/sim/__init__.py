"""The simulator: scene files and built-in scenes, the depth renderer, the simulated arm and recorder."""

from .motion import JointTrajectory, load_motion
from .recorder import Recording, record_session
from .render import DepthRenderer, NoiseModel
from .scene import BUILTIN_SCENES, Handle, Scene, SceneObject, load_scene, parse_scene
from .world import SimWorld

__all__ = [
    "BUILTIN_SCENES",
    "DepthRenderer",
    "Handle",
    "JointTrajectory",
    "NoiseModel",
    "Recording",
    "Scene",
    "SceneObject",
    "SimWorld",
    "load_motion",
    "load_scene",
    "parse_scene",
    "record_session",
]
