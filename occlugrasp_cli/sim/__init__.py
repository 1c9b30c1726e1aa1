"""The simulator: scene files and built-in scenes, the depth renderer, the simulated arm and recorder,
and the oracle that judges what a trial allows from the truth."""

from typing import TYPE_CHECKING, Any

from .motion import (
    MOTIONS,
    JointTrajectory,
    MotionPlan,
    RevealOptions,
    load_motion,
    plan_reveal,
    write_motion_file,
)
from .recorder import Recording, record_session
from .render import DepthRenderer, NoiseModel
from .scene import BUILTIN_SCENES, Handle, Scene, SceneObject, load_scene, parse_scene
from .views import Clearance, HandleView, ViewOptions, handle_views
from .world import MAX_SEED, SimWorld, check_seed

if TYPE_CHECKING:
    from .oracle import OracleGrasp, OracleOptions, ViewPixels, oracle_grasp, seeded_trial, start_view_pixels

# The oracle needs the grasp planner (OMPL, coal): it is imported on first use, so the commands
# that only record, render or list scenes don't pay for it.
_ORACLE = ("OracleGrasp", "OracleOptions", "ViewPixels", "oracle_grasp", "seeded_trial", "start_view_pixels")


def __getattr__(name: str) -> Any:
    if name in _ORACLE:
        from . import oracle

        return getattr(oracle, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BUILTIN_SCENES",
    "MAX_SEED",
    "MOTIONS",
    "Clearance",
    "DepthRenderer",
    "Handle",
    "HandleView",
    "JointTrajectory",
    "MotionPlan",
    "NoiseModel",
    "OracleGrasp",
    "OracleOptions",
    "Recording",
    "RevealOptions",
    "Scene",
    "SceneObject",
    "SimWorld",
    "ViewOptions",
    "ViewPixels",
    "check_seed",
    "handle_views",
    "load_motion",
    "load_scene",
    "oracle_grasp",
    "parse_scene",
    "plan_reveal",
    "record_session",
    "seeded_trial",
    "start_view_pixels",
    "write_motion_file",
]
