"""The options of the plan and grasp stages (:mod:`occlugrasp_cli.pipeline`): what they plan, with
which seed; checked when made, before any stage runs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from . import checks

if TYPE_CHECKING:
    from .grasping import GraspOptions, HandleOptions
    from .planning import Planner

__all__ = ["GraspStageOptions", "PlanStageOptions"]


@dataclass(frozen=True)
class PlanStageOptions:
    """What the plan stage plans: ``method`` (one of ``planning.METHODS``), N ``samples`` (used by
    ``sample`` only), T ``horizon`` steps, M ``regions`` to explore, the random ``seed``."""

    method: str = "optimize"
    samples: int = 200
    horizon: int = 5
    regions: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        from .limits import HORIZON, SAMPLED_STEPS
        from .planning import PlanningError

        self.planner()  # the method and N, checked by the planner they make
        checks.integer(self.horizon, "the horizon T (steps)", PlanningError, ge=1)
        # Refused before any stage runs: the planning problem checks again, but only after fusing.
        HORIZON.check(self.horizon, f"horizon {self.horizon}", option="horizon")
        if self.method == "sample":
            steps = self.samples * self.horizon
            SAMPLED_STEPS.check(
                steps, f"{self.samples} samples of {self.horizon} steps", hint="sample fewer or shorter"
            )
        checks.integer(self.regions, "the number of regions M", PlanningError, ge=1)
        checks.integer(self.seed, "seed", PlanningError, ge=0)

    def planner(self) -> Planner:
        from .planning import make_planner

        return make_planner(self.method, samples=self.samples)

    def params(self) -> dict[str, Any]:
        """The plan's cache key: what changes the plan (N only for the sampling planner)."""
        return {
            "method": self.method,
            "samples": self.samples if self.method == "sample" else None,
            "horizon": self.horizon,
            "regions": self.regions,
            "seed": self.seed,
        }


@dataclass(frozen=True)
class GraspStageOptions:
    """What the grasp stage does: how it detects ``handles`` and plans the ``grasp`` (whose
    ``handle`` picks one), with the random ``seed``. None: the library's defaults."""

    handles: HandleOptions | None = None
    grasp: GraspOptions | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        from .grasping import GraspError

        checks.integer(self.seed, "seed", GraspError, ge=0)
