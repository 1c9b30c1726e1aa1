"""Exploring in the run loop: the map as the safety check's obstacles, frontiers → plan → the first
T − 1 steps executed, and what the arm does when no plan can be executed (it backs off).

:class:`Exploring` is the part of the run's state that explores; :class:`~.loop._Run` adds the
grasps. The module docstring of :mod:`.loop` tells the loop as a whole.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..cache import write_json_atomic
from ..frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from ..grasping.collision import CollisionChecker, map_obstacles
from ..planning import controls_to_execute, make_planner, plan_exploration
from ..robot import IKOptions, solve_ik
from .link import Trajectory
from .state import RunState
from .workspace import inside_map, spread, swept_box

__all__ = ["COARSE_CELL", "Exploring", "write_doc"]

_REGION_MARGIN = 0.05  # [m] beyond the arm's shapes along a motion: the map checked against it
COARSE_CELL = 0.02  # [m] obstacle cells for exploration and the carry (the grasp's are finer)
# [m] how close exploration and the carry may pass the map's obstacles: a measured surface's cells
# sit within a voxel or two of the true surface (a finger grazing a box's top touched it). Below
# the clearance carved around the arm's recorded configurations (map_obstacles: 1.5 cm).
_PADDING = 0.01
_FALLBACK_SAMPLES = 50  # sampled plans tried when a plan's first step can't be executed
# [m] how far the camera backs off when no plan can be executed (the near-view rule refuses a
# camera within its minimum range of seen surfaces; a plan from there keeps coming too close)
_BACK_OFF = 0.08
_BACK_OFF_STEPS = 4  # waypoints of the back-off, checked as an exploration motion
_BACK_OFF_HOME = 0.3  # [rad] the most a joint moves when the arm backs off toward its start
_AT_START = 1e-3  # [rad] an arm this close to its start joints has no way back to it
# The back-off keeps the view's direction (its roll is free) to a millimetre and half a degree.
_BACK_OFF_IK = IKOptions(
    restarts=0, max_iterations=100, position_tolerance=1e-3, rotation_tolerance=1e-2, axis_only=True
)
# A region found before and missing from this extraction is explored still while this share of
# it is unknown (its occluder seen from too close or askew no longer passes as one, but nothing
# behind it was seen): a run is done when the hidden space was looked into, not when it stops
# being recognised as a region.
_STILL_HIDDEN = 0.5


class Exploring(RunState):
    """The run's state, and what it does to explore (module docstring)."""

    # -- the world model as obstacles -------------------------------------------------------

    def checker(
        self,
        joints: NDArray[np.float64] | None = None,
        cell: float | None = None,
        region: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        padding: float = _PADDING,
    ) -> CollisionChecker:
        """The map as the safety check's obstacles (what the grasp planner treats as occupied):
        around the arm along ``joints`` (K, n) [rad] or inside ``region`` (lo, hi) [m] when given
        (cheaper), else everywhere; ``padding`` [m] as the checker's."""
        assert self.map is not None
        if joints is not None:
            region = swept_box(self.geometry, joints, _REGION_MARGIN)
        with self.clock.timed("checking"):
            obstacles = map_obstacles(
                self.map,
                free_configurations=spread([*self.q_frames, self.q_now]),
                robot=self.geometry,
                table=self.table,
                cell=max(cell or self.options.grasp.cell, self.map.voxel_size),
                views=self.shadows,
                region=region,
            )
        return CollisionChecker(self.robot, self.geometry, obstacles, padding=padding)

    def covering(
        self,
        checker: CollisionChecker,
        region: tuple[NDArray[np.float64], NDArray[np.float64]],
        joints: NDArray[np.float64],
        cell: float | None = None,
    ) -> CollisionChecker:
        """A checker for a motion along ``joints`` (K, n) [rad]: ``checker`` (built on ``region``)
        when the motion's swept box lies inside the region (the same map, built the same way),
        else the map around the motion, with ``checker``'s padding (a grasp planned at none must
        not be refused for passing within the exploration's)."""
        lo, hi = swept_box(self.geometry, joints, _REGION_MARGIN)
        if np.all(lo >= region[0]) and np.all(hi <= region[1]):
            return checker
        return self.checker(joints, cell, padding=checker.padding)

    # -- exploring -----------------------------------------------------------------------------

    def explore(self, it_dir: Path) -> tuple[str, dict[str, Any]]:
        """Frontiers → plan → execute the first T − 1 steps. (what happened, line fields)."""
        assert self.map is not None
        o = self.options
        cam = self.robot.T_world_camera(self.q_now)
        fields: dict[str, Any] = {}
        with self.clock.timed("frontiers"):
            try:
                seen = self._surface
                fresh = seen is not None and seen[:2] == (self.map.frames, self.map_version)
                fs = extract_regions(
                    self.map,
                    cam[:3, 3],
                    FrontierOptions(),
                    np.random.default_rng(self.iteration),
                    surface_points=seen[2] if fresh and seen is not None else None,
                    table=self.frontier_table,
                )
            except FrontierError as err:
                return f"no frontiers: {err}", fields
        self.frontier_table = fs.table  # the table stays: found once, on the first map that shows it
        if self.table is None and fs.table is not None:
            self.table = fs.table
        fs = self._to_explore(fs, cam, fields)
        big = fs.regions
        fields["regions"] = len(big)
        write_doc(
            it_dir / "regions.json",
            {
                "schema": "occlugrasp/frontiers/1",
                "T_world_camera": cam.tolist(),
                **frontier_set_to_dict(fs),
                "remembered": fields.get("remembered", 0),
            },
        )
        if not big:
            return "nothing to explore", fields
        planner = make_planner(o.method, samples=o.samples)
        with self.clock.timed("planning"):
            result = plan_exploration(
                self.robot, fs, self.q_now, planner, self.rng, horizon=o.horizon, regions=o.regions
            )
        self.plans += 1
        fields.update(cost=result.cost, plan_s=result.plan_time)
        write_doc(
            it_dir / "plan.json",
            {"schema": "occlugrasp/plan/1", **result.to_dict(), "joint_names": list(self.robot.joint_names)},
        )
        traj, why = self.plan_or_fallback(result, fs)
        backed_off = ""
        if traj is None:
            self.refused.append(f"exploration: {why}")
            backed = self.back_off()
            if backed is None:
                return f"plan {result.status}, nothing to execute: {why}", fields
            traj, where = backed
            backed_off = f"no plan could be executed ({why}): backed off {where}"
        joints = traj.q
        before = self.distance
        status = self.send(traj, f"exploration ({len(joints) - 1} steps)")
        fields["travel"] = self.distance - before
        if status is None:
            return f"exploration refused: {self.refused[-1] if self.refused else 'dry run'}", fields
        if status.state == "fault":
            return f"fault: {status.reason}", fields
        if backed_off:
            return backed_off, fields
        return f"explored {len(joints) - 1} of {o.horizon} steps", fields

    def plan_or_fallback(self, result: Any, fs: Any) -> tuple[Trajectory | None, str]:
        """What of the plan can be executed (:meth:`to_execute`); when nothing, what of a sampled
        plan can, and why not. The planner knows neither obstacles nor the map's bounds: when the
        plan's first step already leaves the map or hits it, this iteration's sampled draw is tried."""
        traj, why = self.to_execute(result, fs)
        if traj is not None:
            return traj, why
        o = self.options
        with self.clock.timed("planning"):
            other = plan_exploration(
                self.robot,
                fs,
                self.q_now,
                make_planner("sample", samples=_FALLBACK_SAMPLES),
                self.rng,
                horizon=o.horizon,
                regions=o.regions,
            )
        traj, why2 = self.to_execute(other, fs)
        return traj, f"{why}; sampled instead: {why2}"

    def back_off(self) -> tuple[Trajectory, str] | None:
        """When no plan can be executed: the camera moved :data:`_BACK_OFF` back along its view,
        else up (still looking the same way), else the arm part of the way back to its start, if
        that passes the safety checks; and where to. A plan from too close to what it explores, or
        boxed in, is refused whatever it does; from a step back it may not be."""
        cam = self.robot.T_world_camera(self.q_now)
        frame = self.robot.camera_frame
        assert frame is not None and self.map is not None
        candidates = []
        for where, direction in (("along its view", -cam[:3, 2]), ("up", np.array([0.0, 0.0, 1.0]))):
            target = cam.copy()
            target[:3, 3] += _BACK_OFF * direction
            ik = solve_ik(self.robot, frame, target, self.q_now, options=_BACK_OFF_IK)
            if ik.found:
                candidates.append((f"{_BACK_OFF * 100:.0f} cm {where}", ik.q))
        home = self.q_start - self.q_now
        if float(np.max(np.abs(home))) > _AT_START:
            share = min(1.0, _BACK_OFF_HOME / float(np.max(np.abs(home))))
            candidates.append((f"{share:.0%} of the way to the start", self.q_now + share * home))
        for where, goal in candidates:
            joints = self.q_now + np.linspace(0.0, 1.0, _BACK_OFF_STEPS + 1)[:, None] * (goal - self.q_now)
            if inside_map(self.robot, joints, self.map) < len(joints) - 1:
                continue
            self.guard.set_world(self.table, self.checker(joints, COARSE_CELL), self.near)
            traj = self.explore_trajectory(joints)
            if self.guard.check(traj, self.q_now).ok:
                return traj, where
        return None

    def _to_explore(self, fs: Any, cam: NDArray[np.float64], fields: dict[str, Any]) -> Any:
        """The frontier set with its regions of the least volume, or, when none is left, the last
        such set's regions still mostly unknown (their count in ``fields["remembered"]``)."""
        assert self.map is not None
        big = [r for r in fs.regions if r.voxels * self.map.voxel_size**3 >= self.options.min_region_volume]
        fs = replace(
            fs,
            regions=tuple(big),
            reason=fs.reason or ("" if big else "every occluded region is below the least volume"),
        )
        if big:
            self.last_regions = fs
        elif self.last_regions is not None:
            still = tuple(r for r in self.last_regions.regions if self._hidden_share(r) >= _STILL_HIDDEN)
            if still:
                fields["remembered"] = len(still)
                fs = replace(self.last_regions, camera_position=cam[:3, 3], regions=still, reason="")
        return fs

    def to_execute(self, result: Any, fs: Any) -> tuple[Trajectory | None, str]:
        """The longest start of a plan's first T − 1 steps that stays in the map and passes the safety
        checks, or None and why not."""
        assert self.map is not None
        o = self.options
        ex = controls_to_execute(result, self.robot, fs.table, table_clearance=o.safety.table_clearance)
        steps = inside_map(self.robot, ex.joints, self.map)
        joints = ex.joints[: steps + 1]
        if len(joints) < 2:
            return None, ex.reason if steps == ex.steps else "the camera would leave the map"
        self.guard.set_world(self.table, self.checker(joints, COARSE_CELL), self.near)
        traj = self.executable(joints)
        if traj is None:
            return None, self.guard.check(self.explore_trajectory(joints[:2]), self.q_now).reason
        return traj, ""


def write_doc(path: Path, doc: dict[str, Any]) -> None:
    """Write an iteration's JSON document, its folder made first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, doc)
