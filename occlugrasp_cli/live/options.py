"""What a run is asked to do (:class:`RunOptions`), what it did (:class:`RunResult`), and its error."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import checks
from ..errors import OcclugraspError
from ..grasping import GraspOptions, HandleOptions
from ..limits import HORIZON, SAMPLED_STEPS, SAMPLES
from ..mapping import Bounds
from ..planning import METHODS
from .safety import SafetyOptions

__all__ = ["OUTCOMES", "RUN_SCHEMA", "Progress", "RunError", "RunOptions", "RunResult"]

RUN_SCHEMA = "occlugrasp/run/1"
OUTCOMES = ("done", "budget", "interrupted", "fault")

Progress = Callable[[str], None]


class RunError(OcclugraspError):
    """A run can't be started as asked (bad option, out folder in use)."""


@dataclass(frozen=True)
class RunOptions:
    """Settings of :func:`run`.

    Attributes:
        method: ``optimize`` or ``sample``; ``samples``: N for ``sample``.
        horizon, regions: T steps and M regions of each plan (the paper: 5, 2).
        budget: most robot time [s] (simulated time in simulation).
        max_plans: most exploration plans.
        bounds, voxel_size: the map; None: :func:`workspace_bounds`, and the voxel ``fuse`` chooses.
        drop_joints: (n,) [rad] where grasped objects are carried; None: the robot's (sim: the
            scene's start pose).
        min_region_volume: occluded regions smaller than this [m³] are not worth exploring.
        look: robot time [s] held still at the start, fusing, before the first decision.
        dry_run: plan and print what would be sent, send nothing.
        seed: randomness of the planners, detector, IK and OMPL.
    """

    method: str = "optimize"
    samples: int = 10
    horizon: int = 5
    regions: int = 2
    budget: float = 300.0
    max_plans: int = 40
    bounds: Bounds | None = None
    voxel_size: float | None = None
    drop_joints: tuple[float, ...] | None = None
    min_region_volume: float = 2e-4
    look: float = 1.0
    dry_run: bool = False
    seed: int = 0
    safety: SafetyOptions = field(default_factory=SafetyOptions)
    handles: HandleOptions = field(default_factory=HandleOptions)
    grasp: GraspOptions = field(default_factory=GraspOptions)

    def __post_init__(self) -> None:
        checks.choice(self.method, "--method", METHODS, RunError)
        for name in ("samples", "horizon", "regions", "max_plans"):
            checks.integer(getattr(self, name), _flag(name), RunError, ge=1)
        # The CLI's tests match these three messages (tests/test_cli_run.py): checks' predicates,
        # the run's own words.
        for name in ("budget", "look", "min_region_volume"):
            if not (checks.is_number(v := getattr(self, name)) and v >= 0):
                raise RunError(f"{_flag(name)} must be a number >= 0, got {v!r}")
        if self.budget <= 0:
            raise RunError(f"--budget must be > 0 seconds, got {self.budget!r}")
        if self.voxel_size is not None and not (checks.is_number(self.voxel_size) and self.voxel_size > 0):
            raise RunError(f"--voxel-size must be a positive length [m], got {self.voxel_size!r}")
        checks.integer(self.seed, "--seed", RunError, ge=0)
        for v in self.drop_joints or ():
            checks.number(v, "--drop-joints", RunError, unit="rad")
        # Size limits before anything is written (the planners check them again, later).
        HORIZON.check(self.horizon, f"--horizon {self.horizon}", option="--horizon")
        if self.method == "sample":
            SAMPLES.check(self.samples, f"--samples {self.samples}", option="--samples")
            steps = self.samples * self.horizon
            SAMPLED_STEPS.check(
                steps, f"--samples {self.samples} of --horizon {self.horizon}", hint="lower either"
            )


def _flag(name: str) -> str:
    return f"--{name.replace('_', '-')}"


@dataclass
class RunResult:
    """What :func:`run` did: ``doc`` is ``run.json``; ``out`` the run folder."""

    out: Path
    doc: dict[str, Any]

    @property
    def outcome(self) -> str:
        return str(self.doc["outcome"]["outcome"])
