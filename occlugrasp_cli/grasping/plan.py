"""The settings and the outcome of :func:`.grasp.plan_grasp`: :class:`GraspOptions`, :class:`GraspPlan`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..robot import IKOptions
from .obstacles import Obstacles
from .paths import PathOptions
from .poses import GraspError, GraspPose
from .reach import PREGRASP_IK, STEP_IK
from .score import HandleScore

__all__ = ["GraspOptions", "GraspPlan"]


@dataclass(frozen=True)
class GraspOptions:
    """Settings of :func:`plan_grasp`.

    Attributes:
        handle: id of the handle to grasp (``h0`` …); None takes the best-scored and falls back to
            the next ones.
        approaches: approach directions tried around a handle's axis (two hand orientations each).
        min_free: least share of an approach corridor in observed free space.
        ik_candidates: most candidate poses tried with IK per handle.
        ik_retries: IK solutions from random joints tried for a pose whose first solution's
            approach collides.
        approach_steps: IK points along the straight 10 cm approach (the tool point stays on the
            line within the IK tolerance).
        handle_margin: free space carved around the handle for the fingers: everything within the
            handle's radius plus this [m] of its axis segment (and of its ends).
        cell: obstacle cell [m] (the map is coarsened conservatively to it).
        padding: distance [m] under which the arm counts as touching an obstacle.
        path: the OMPL path search (time budget per search, planner, resolution).
        time_budget: total planning time [s] across candidates and handles before giving up.
        pregrasp_ik: IK for a pre-grasp (:func:`.reach.approach_ik`, restarts included).
        step_ik: IK for each point of the straight approach, from the previous point's joints.
    """

    handle: str | None = None
    approaches: int = 16
    min_free: float = 0.8
    ik_candidates: int = 48
    ik_retries: int = 3
    approach_steps: int = 5
    handle_margin: float = 0.045
    cell: float = 0.01
    padding: float = 0.005
    path: PathOptions = field(default_factory=PathOptions)
    time_budget: float = 6.0
    pregrasp_ik: IKOptions = PREGRASP_IK
    step_ik: IKOptions = STEP_IK

    def __post_init__(self) -> None:
        for name, low in (("approaches", 4), ("ik_candidates", 1), ("ik_retries", 0), ("approach_steps", 1)):
            checks.integer(getattr(self, name), f"grasp option {name}", GraspError, ge=low)
        checks.number(self.min_free, "grasp option min_free", GraspError, ge=0, le=1)
        for name in ("handle_margin", "padding"):
            checks.number(getattr(self, name), f"grasp option {name}", GraspError, ge=0, unit="m")
        checks.number(self.cell, "grasp option cell", GraspError, gt=0, unit="m")
        checks.number(self.time_budget, "grasp option time_budget", GraspError, gt=0, unit="s")
        for name, kind in (("path", PathOptions), ("pregrasp_ik", IKOptions), ("step_ik", IKOptions)):
            if not isinstance(getattr(self, name), kind):
                raise GraspError(f"grasp option {name} must be {kind.__name__}, got {getattr(self, name)!r}")

    def params(self) -> dict[str, Any]:
        """Every setting as JSON values (nested options as dicts): the grasp stage's cache key."""
        return asdict(self)


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """The outcome of :func:`plan_grasp`.

    Attributes:
        found: whether a full trajectory was planned.
        status: one line: "planned" or why not ("no handle: …", "no IK …", "no path …").
        handle: id of the planned handle (or the one that was asked for); None without handles.
        scores: every handle's score parts by id.
        pose: the grasp pose (tool frame at the grasp and the pre-grasp); None when not found.
        q_start: (n,) joints the plan starts from [rad].
        path: (K, n) joints [rad] from ``q_start`` to the pre-grasp, collision-free in the map.
        approach: (A, n) joints [rad] from the pre-grasp to the grasp along the straight approach.
        t_s: (K + A - 1,) times [s] of the whole trajectory (path then approach), tool point at
            most ``Gripper.speed`` fast and every joint within its velocity limit.
        checks: what was verified on the result (map collision re-check, limits, handle between
            the fingers, IK errors).
        attempts: one line per handle tried, with what happened.
        seconds: time per step [s].
        obstacles: the map as the transit was planned against (its ``region`` only); None when
            no path was searched. A caller checking the trajectory may reuse it where it holds.
    """

    found: bool
    status: str
    handle: str | None
    scores: dict[str, HandleScore]
    pose: GraspPose | None
    q_start: NDArray[np.float64]
    path: NDArray[np.float64]
    approach: NDArray[np.float64]
    t_s: NDArray[np.float64]
    checks: dict[str, Any]
    attempts: list[str]
    seconds: dict[str, float]
    obstacles: Obstacles | None = None

    @classmethod
    def empty(
        cls,
        status: str,
        q_start: NDArray[np.float64],
        n: int,
        *,
        handle: str | None = None,
        scores: dict[str, HandleScore] | None = None,
        attempts: list[str] | None = None,
        seconds: dict[str, float] | None = None,
    ) -> GraspPlan:
        """A plan that found nothing (``status`` says why), with no path for an arm of ``n`` joints."""
        none = np.zeros((0, n))
        return cls(
            found=False,
            status=status,
            handle=handle,
            scores=scores or {},
            pose=None,
            q_start=q_start,
            path=none,
            approach=none,
            t_s=np.zeros(0),
            checks={},
            attempts=attempts or [],
            seconds=seconds or {},
        )

    @property
    def trajectory(self) -> NDArray[np.float64]:
        """(K + A - 1, n) the whole joint trajectory [rad], start → pre-grasp → grasp."""
        if len(self.path) == 0:
            return self.path
        return np.vstack([self.path, self.approach[1:]])

    def to_dict(self) -> dict[str, Any]:
        pose = None
        if self.pose is not None:
            pose = {
                "T_world_tcp": self.pose.T_world_tcp.tolist(),
                "T_world_pregrasp": self.pose.T_world_pregrasp.tolist(),
                "approach": self.pose.approach.tolist(),
                "free_fraction": self.pose.free_fraction,
            }
        return {
            "found": self.found,
            "status": self.status,
            "handle": self.handle,
            "grasp": pose,
            "q_start": self.q_start.tolist(),
            "q_pregrasp": self.path[-1].tolist() if self.found else None,
            "q_grasp": self.approach[-1].tolist() if self.found else None,
            "trajectory": {
                "t_s": self.t_s.tolist(),
                "q": self.trajectory.tolist(),
                "pregrasp_index": len(self.path) - 1 if self.found else None,
                "duration_s": float(self.t_s[-1]) if len(self.t_s) else 0.0,
            },
            "checks": self.checks,
            "attempts": self.attempts,
            "seconds": self.seconds,
        }
