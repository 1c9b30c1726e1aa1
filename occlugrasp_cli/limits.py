"""Every size-like input's ceiling, in one place (documented in docs/limits.md).

A request above a limit is refused before anything is allocated, with one line that names the
limit and how to raise it (its environment variable, and its option where one exists). The
defaults keep each stage well inside 4 GiB and a few minutes on a 2-core machine.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from . import checks
from .errors import InternalError, OcclugraspError

__all__ = [
    "CAMERA_HZ",
    "CAMERA_PIXELS",
    "FRAMES",
    "HORIZON",
    "JOBS",
    "LIMITS",
    "MAP_GIB",
    "MOTION_S",
    "MOTION_WAYPOINTS",
    "PLAN_GIB",
    "RECORD_PIXELS",
    "SAMPLED_STEPS",
    "SAMPLES",
    "SCENE_OBJECTS",
    "SCENE_PARTS",
    "SESSION_GIB",
    "TRIALS",
    "Limit",
    "LimitError",
]


class LimitError(OcclugraspError):
    """A request larger than a configured limit (memory or time); a user's choice, so exit code 2."""


@dataclass(frozen=True)
class Limit:
    """A ceiling ``default`` on ``what`` (in ``unit``), raised by the environment variable ``env``."""

    what: str
    env: str
    default: float
    unit: str = ""

    def __post_init__(self) -> None:
        checks.number(self.default, f"the default of limit {self.env}", InternalError, gt=0)

    @property
    def value(self) -> float:
        """The limit in force: ``env`` if set to a positive finite number, else the default.

        A bad value in the variable is an error rather than silently the default, so that a user
        who raised a limit knows when it did not take.
        """
        raw = os.environ.get(self.env)
        if raw is None or raw.strip() == "":
            return self.default
        try:
            v = float(raw)
        except ValueError:
            v = math.nan
        if not (checks.is_number(v) and v > 0):
            raise LimitError(
                f"environment variable {self.env}={raw!r} must be a positive number ({self.what})"
            )
        return v

    def check(self, need: float, request: str, *, option: str | None = None, hint: str | None = None) -> None:
        """Refuse ``need`` above the limit; ``request`` says what asked for it (``a horizon of 1000 steps``).

        ``option`` is the option to lower (``--horizon``), or ``hint`` says what else to change.
        """
        limit = self.value
        if not (need <= limit):  # NaN is refused too
            unit = f" {self.unit}" if self.unit else ""
            how = hint or (f"lower {option}" if option else "ask for less")
            raise LimitError(
                f"{request}: {_fmt(need)}{unit} {self.what}, over the limit of {_fmt(limit)}{unit}: "
                f"{how}, or raise the limit with {self.env}=N"
            )


def _fmt(v: float) -> str:
    if math.isfinite(v) and v == int(v) and abs(v) < 1e15:
        return f"{int(v):,}"
    return f"{v:.3g}"


MAP_GIB = Limit("of map memory", "OCCLUGRASP_MAX_MAP_GIB", 1.0, "GiB")
PLAN_GIB = Limit("of optimizer memory", "OCCLUGRASP_MAX_PLAN_GIB", 2.5, "GiB")
HORIZON = Limit("planning steps", "OCCLUGRASP_MAX_HORIZON", 20)
SAMPLES = Limit("sampled trajectories", "OCCLUGRASP_MAX_SAMPLES", 100_000)
# Sampling's time grows like N·T: 10⁶ sequence-steps take ~20 s here (N = 10⁵ at T = 20 took 30 s).
SAMPLED_STEPS = Limit("sampled steps (trajectories × horizon)", "OCCLUGRASP_MAX_SAMPLED_STEPS", 1_000_000)
CAMERA_PIXELS = Limit("camera pixels per image", "OCCLUGRASP_MAX_CAMERA_PIXELS", 2048 * 2048)
CAMERA_HZ = Limit("camera frame rate", "OCCLUGRASP_MAX_CAMERA_HZ", 1000, "Hz")
FRAMES = Limit("frames in one recording", "OCCLUGRASP_MAX_FRAMES", 20_000)
# Rendering runs at ~1.1·10⁷ pixels/s here (640×480: 29 ms a frame; 160×120: 1.5 ms): 2·10⁸ pixels
# are ~20 s. A 1000 Hz sweep of a 640×480 camera (2001 frames) would take a minute.
RECORD_PIXELS = Limit("recorded pixels (frames × width × height)", "OCCLUGRASP_MAX_RECORD_PIXELS", 2e8)
MOTION_S = Limit("of motion", "OCCLUGRASP_MAX_MOTION_S", 1800, "s")
# Each waypoint costs a joint-limit check and a camera path of 41 poses (~0.5 ms): 10,000 take seconds.
MOTION_WAYPOINTS = Limit("waypoints in one motion file", "OCCLUGRASP_MAX_MOTION_WAYPOINTS", 10_000)
SCENE_OBJECTS = Limit("scene objects", "OCCLUGRASP_MAX_SCENE_OBJECTS", 200)
SCENE_PARTS = Limit("scene parts (boxes, cylinders, meshes)", "OCCLUGRASP_MAX_SCENE_PARTS", 1000)
# 20,000 frames of 640×480 16-bit depth are 12 GB uncompressed: a real session fits with room.
SESSION_GIB = Limit("of session files", "OCCLUGRASP_MAX_SESSION_GIB", 16, "GiB")
# Each job is a process (or a Dask worker) holding a map and a renderer, ~0.5-1 GiB.
JOBS = Limit("trials at a time", "OCCLUGRASP_MAX_JOBS", 64)
# Every trial's key, record and table row are held at once; Table I is 150 trials of minutes each.
TRIALS = Limit("trials in one trial set (scenes × methods × seeds)", "OCCLUGRASP_MAX_TRIALS", 100_000)

LIMITS = (
    MAP_GIB,
    PLAN_GIB,
    HORIZON,
    SAMPLES,
    SAMPLED_STEPS,
    CAMERA_PIXELS,
    CAMERA_HZ,
    FRAMES,
    RECORD_PIXELS,
    MOTION_S,
    MOTION_WAYPOINTS,
    SCENE_OBJECTS,
    SCENE_PARTS,
    SESSION_GIB,
    JOBS,
    TRIALS,
)
