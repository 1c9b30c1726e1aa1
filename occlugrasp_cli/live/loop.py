"""The run loop (paper Sec. IV-B and V): explore until a handle is seen, grasp it, go on.

One map for the whole run, fixed at the start (default bounds: :func:`workspace_bounds`); frames
the robot sends are fused as they arrive when the camera moved or turned enough since the last
fused one. Each iteration: detect handles on the map (searched again only where it changed:
:class:`.detection.HandleTracker`); if one
can be grasped (a collision-free grasp is planned), grasp it — transit to the pre-grasp, straight
approach, close, retreat and lift, carry to the drop pose, open; else extract the frontiers from
the current camera, plan T steps, execute the first T − 1 (the original's early stops, and before
the camera would leave the map) at ≤ 5 cm/s camera speed. Every trajectory passes
:class:`~.safety.Guard` before it is sent.

What the map forgets: after a grasp, the object has left with the hand, so the space it held (a box
around the handle, :data:`FORGET_MARGIN` wider, down to the table) becomes unknown again and is
observed anew; the rest of the map stays (the paper reset the whole map because KinFu assumed a
static scene). Handles that continue sideways into a surface or past both ends (box rims and
board edges) are not tried (:func:`.detection.isolated`). After a miss nothing is forgotten, and handles within :data:`TRIED_RADIUS` of the
missed one are not tried again (the object may still be there, but the same grasp would miss). A
handle whose grasp could not be planned, or whose planned grasp the safety checks refused, is
planned again only when the tracker searched it anew (its surface changed) or
:data:`.state._REPLAN_GROWTH` more of the space around it was observed.

The run ends ``done`` when every object is grasped (in simulation, where their number is known),
or when no occluded region of at least ``min_region_volume`` is left and no handle is (a region an earlier extraction found counts as left while half of it is still unknown:
:data:`_STILL_HIDDEN`), ``budget`` when the robot-time budget or the plan limit is reached, ``interrupted`` on
Ctrl-C (the arm is stopped first), ``fault`` when the robot reports one (a collision in
simulation). The recording is closed readable in every case.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..cache import write_json_atomic
from ..errors import OcclugraspError
from ..frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from ..grasping import plan_grasp
from ..grasping.collision import CollisionChecker, map_obstacles
from ..grasping.grasp import _handle_neighbourhood, table_plane
from ..grasping.paths import PathOptions, plan_path, time_path
from ..planning import controls_to_execute, make_planner, plan_exploration
from .detection import isolated
from .link import RobotLink, Trajectory
from .options import OUTCOMES, RUN_SCHEMA, Progress, RunError, RunOptions, RunResult
from .recording import discard_out, make_out
from .state import FORGET_MARGIN, SPEED_SHARE, RunState
from .summary import progress_line, write_run
from .workspace import GRASP_MARGIN, grasp_region, handle_key, inside_map, spread, swept_box, workspace_bounds

__all__ = [
    "FORGET_MARGIN",
    "OUTCOMES",
    "RUN_SCHEMA",
    "TRIED_RADIUS",
    "RunError",
    "RunOptions",
    "RunResult",
    "run",
    "workspace_bounds",
]

TRIED_RADIUS = 0.03  # [m] a missed handle's neighbourhood, not tried again
_REGION_MARGIN = 0.05  # [m] beyond the arm's shapes along a motion: the map checked against it
_COARSE_CELL = 0.02  # [m] obstacle cells for exploration and the carry (the grasp's are finer)
# [m] how close exploration and the carry may pass the map's obstacles: a measured surface's cells
# sit within a voxel or two of the true surface (a finger grazing a box's top touched it). Below
# the clearance carved around the arm's recorded configurations (map_obstacles: 1.5 cm).
_PADDING = 0.01
_FALLBACK_SAMPLES = 50  # sampled plans tried when a plan's first step can't be executed
_IDLE_LIMIT = 5  # iterations in a row that move nothing before the run gives up
_IDLE_WAIT_S = 0.5  # [s] robot time let pass after an iteration that moved nothing (new frames)
_CARRY_PLAN_S = 2.0  # [s] the path planner's time for the carry to the drop pose
# A region found before and missing from this extraction is explored still while this share of
# it is unknown (its occluder seen from too close or askew no longer passes as one, but nothing
# behind it was seen): a run is done when the hidden space was looked into, not when it stops
# being recognised as a region.
_STILL_HIDDEN = 0.5
_key = handle_key  # the name tests/live/test_run.py uses


class _Run(RunState):
    """What one run does next (module docstring); :func:`run` drives it."""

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

    # -- one iteration -----------------------------------------------------------------------

    def detect_and_grasp(self, it_dir: Path) -> str | None:
        """Detect handles; grasp the best plannable one. What was done, or None when nothing was tried."""
        assert self.map is not None
        with self.clock.timed("detecting"):
            cloud = self.map.surface_cloud()
            points = np.asarray(cloud.points)
            self._surface = (self.map.frames, self.map_version, points)
            normals = np.asarray(cloud.normals) if cloud.has_normals() else None
            detection = self.tracker.detect(self.map, points, normals, self.options.handles, self.rng)
            detection = isolated(detection, points)
            kept = tuple(
                h
                for h in detection.handles
                if all(np.linalg.norm(h.centre - c) > TRIED_RADIUS for c in self.tried)
            )
            if len(kept) < len(detection.handles):
                why = detection.reason if kept else "every detected handle was tried and missed"
                detection = replace(detection, handles=kept, found=bool(kept), reason="" if kept else why)
            self.last_handles = len(detection.handles)
            fresh = tuple(h for h in detection.handles if not self._failed_before(h))
            if len(fresh) < len(detection.handles):
                why = "no grasp of these handles was found before, and little more is known around them since"
                detection = replace(detection, handles=fresh, found=bool(fresh), reason="" if fresh else why)
        if not detection.found:
            _write(it_dir / "handles.json", {"schema": "occlugrasp/handles/1", **detection.to_dict()})
            return None
        with self.clock.timed("grasp_planning"):
            if self.table is None:
                self.table = table_plane(points, self.rng)
            region = grasp_region(self.geometry, self.q_now, detection.handles)
            plan = plan_grasp(
                self.robot,
                self.map,
                detection,
                self.q_now,
                surface_points=points,
                recorded_joints=spread([*self.q_frames, self.q_now]),
                viewpoint=self.T_cams[-1][:3, 3],
                table=self.table,
                views=self.shadows,
                options=self.options.grasp,
                rng=self.rng,
                geometry=self.geometry,
                region=region,
            )
        checker = None
        if plan.found:
            assert plan.obstacles is not None  # a found plan was searched against them
            planned = CollisionChecker(self.robot, self.geometry, plan.obstacles, padding=0.0)
            checker = self.covering(planned, region, plan.trajectory)
        _write(
            it_dir / "handles.json",
            {
                "schema": "occlugrasp/handles/1",
                **detection.to_dict(),
                "scores": {k: s.to_dict() for k, s in plan.scores.items()},
            },
        )
        _write(
            it_dir / "grasp.json",
            {"schema": "occlugrasp/grasp/1", **plan.to_dict(), "joint_names": list(self.robot.joint_names)},
        )
        self.last_grasp = plan.status
        if not plan.found:
            for h in detection.handles:
                self.unplannable[handle_key(h.centre)] = self._observed_near(h.centre)
            return None
        self.guard.set_world(self.table, checker, self.near)
        handle = next(h for h in detection.handles if h.id == plan.handle)
        return self.attempt(plan, handle)

    def attempt(self, plan: Any, handle: Any) -> str:
        """Execute a planned grasp and what follows it; the attempt's outcome."""
        try:
            return self._attempt(plan, handle)
        finally:
            self.touching = False

    def _attempt(self, plan: Any, handle: Any) -> str:
        K = len(plan.path)
        target = handle.centre.copy()
        spheres = tuple(_handle_neighbourhood(handle, self.options.grasp.handle_margin))
        transit = Trajectory(plan.t_s[:K] - plan.t_s[0], plan.path, "transit", target=target)
        approach = Trajectory(
            plan.t_s[K - 1 :] - plan.t_s[K - 1], plan.approach, "approach", target=target, allowed=spheres
        )
        record: dict[str, Any] = {
            "handle": handle.to_dict(),
            "object": None,
            "t_s": None,
            "joints_at_close": None,
        }
        record["handle"].pop("shells", None)
        outcome, why = "missed", ""
        for traj, what in ((transit, "transit to the pre-grasp"), (approach, "approach")):
            if len(traj.t_s) < 2:
                continue
            self.touching = traj.kind == "approach"
            status = self.send(traj, what)
            if status is None:
                # Never sent, so not an attempt (the refusal is in ``refused``), nor a miss: planned
                # again, as a handle no grasp was found for, once more is seen around it.
                self.unplannable[handle_key(handle.centre)] = self._observed_near(handle.centre)
                return "refused"
            if status.state != "succeeded":
                outcome = "collision" if status.reason.startswith("collision") else "fault"
                return self._end_attempt(record, outcome, status.reason)
        self.recorder.gripper(0.0, self.link.now_ns())
        result = self.grip(close=True)
        record["joints_at_close"] = self.q_now.tolist()
        record["t_s"] = self.now_s()
        truth = result.truth or {}
        record["object"] = truth.get("object")
        outcome, why = ("grasped", result.reason) if result.holding else ("missed", result.reason)
        if result.holding:
            self.forget(handle)
        else:
            self.tried.append(handle.centre.copy())
        self.recorder.event(
            self.link.now_ns(), event="attempt", outcome=outcome, why=why, object=record["object"]
        )
        # Back out along the approach and up, whatever happened (a missed object may still be there).
        back = self.retreat(plan.approach, spheres)
        self.touching = False
        if back is not None and back.state == "fault":
            return self._end_attempt(
                record, "collision" if back.reason.startswith("collision") else outcome, back.reason
            )
        if result.holding:
            self.carry()
        self.recorder.gripper(self.gripper.max_opening, self.link.now_ns())
        self.grip(close=False)
        return self._end_attempt(record, outcome, why)

    def carry(self) -> None:
        """To the drop pose, by a collision-free path in the map where one is found."""
        drop = self.drop_joints
        assert self.map is not None
        # The map around the straight way there, with room for a detour; the path found is
        # checked against the map around itself when it strays outside.
        region = swept_box(self.geometry, np.stack([self.q_now, drop]), GRASP_MARGIN)
        checker = self.checker(cell=_COARSE_CELL, region=region)
        found = plan_path(checker, self.q_now, drop, PathOptions(time_budget=_CARRY_PLAN_S), self.rng)
        path = found.path if found.found else np.stack([self.q_now, drop])
        self.guard.set_world(self.table, self.covering(checker, region, path, _COARSE_CELL), self.near)
        t = time_path(self.robot, path, self.gripper.tcp_frame, SPEED_SHARE * self.options.safety.tool_speed)
        self.send(Trajectory(t, path, "carry"), "carry to the drop pose")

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
        _write(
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
        _write(
            it_dir / "plan.json",
            {"schema": "occlugrasp/plan/1", **result.to_dict(), "joint_names": list(self.robot.joint_names)},
        )
        traj, why = self.to_execute(result, fs)
        if traj is None:
            # The planner knows neither obstacles nor the map's bounds: when the plan's first step
            # already leaves the map or hits it, a sampled plan (this iteration's draw) is tried.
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
            why = f"{why}; sampled instead: {why2}"
        if traj is None:
            self.refused.append(f"exploration: {why}")
            return f"plan {result.status}, nothing to execute: {why}", fields
        joints = traj.q
        before = self.distance
        status = self.send(traj, f"exploration ({len(joints) - 1} steps)")
        fields["travel"] = self.distance - before
        if status is None:
            return f"exploration refused: {self.refused[-1] if self.refused else 'dry run'}", fields
        if status.state == "fault":
            return f"fault: {status.reason}", fields
        return f"explored {len(joints) - 1} of {o.horizon} steps", fields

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
        self.guard.set_world(self.table, self.checker(joints, _COARSE_CELL), self.near)
        traj = self.executable(joints)
        if traj is None:
            return None, self.guard.check(self.explore_trajectory(joints[:2]), self.q_now).reason
        return traj, ""


def _write(path: Path, doc: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, doc)


def run(
    link: RobotLink, options: RunOptions, out: str | Path, *, progress: Progress | None = None
) -> RunResult:
    """Explore and grasp until done, out of budget, interrupted or faulted; everything under ``out``.

    Raises:
        RunError: ``out`` exists and is not empty.
        OcclugraspError: the run can't start as asked (e.g. a map over the memory limit); then
            nothing of it is left under ``out``.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} exists and is not empty; choose a new --out folder")
    made = make_out(out)
    try:
        r = _Run(link, options, out, progress)
    except OcclugraspError:
        discard_out(out, made)
        raise
    outcome, reason = "budget", ""
    wall0 = time.perf_counter()
    try:
        r.hold(options.look)
        r.q_start = r.q_now.copy()
        try:
            r.make_map()  # its bounds come from the first look: only now is its size known
        except OcclugraspError:  # e.g. over the memory limit: a bad input leaves nothing behind
            r.recorder.abort()
            discard_out(out, made)
            raise
        r.sync()
        outcome, reason = _loop(r)
    except KeyboardInterrupt:
        link.stop()
        outcome, reason = "interrupted", "Ctrl-C: the arm was stopped"
    finally:
        if not r.recorder.closed:
            r.recorder.event(link.now_ns(), event="end", outcome=outcome, reason=reason)
            r.recorder.close()
    doc = write_run(r, out, outcome, reason, time.perf_counter() - wall0)
    return RunResult(out, doc)


def _loop(r: _Run) -> tuple[str, str]:
    o = r.options
    idle = 0
    while True:
        moved_before = r.distance
        grasped = sum(a["outcome"] == "grasped" for a in r.attempts)
        if r.info.objects and grasped >= r.info.objects:
            # Only a simulator knows how many there are; a real robot searches until nothing is left.
            return "done", f"every object is grasped ({grasped} of {r.info.objects})"
        if r.now_s() >= o.budget:
            return "budget", f"the {o.budget:g} s budget is spent"
        if r.plans >= o.max_plans:
            return "budget", f"the plan limit ({o.max_plans}) is reached"
        it_dir = r.out / "iterations" / f"{r.iteration:03d}"
        t_it = time.perf_counter()
        grasp = r.detect_and_grasp(it_dir)
        fields: dict[str, Any] = {"handles": r.last_handles}
        if grasp is not None and o.dry_run:
            r.say(progress_line(r, fields, "dry run: a grasp planned, nothing sent", t_it))
            return "done", "dry run: one iteration planned, nothing sent"
        if grasp == "refused":
            did = f"grasp refused: {r.refused[-1]}"
        elif grasp is not None:
            did = f"attempt: {grasp} ({r.attempts[-1]['why']})"
            if grasp in ("collision", "fault"):
                r.say(progress_line(r, fields, did, t_it))
                return "fault", r.attempts[-1]["why"]
        else:
            did, more = r.explore(it_dir)
            fields.update(more)
            if did == "nothing to explore":
                r.say(progress_line(r, fields, did, t_it))
                if r.last_handles:
                    return "done", (
                        f"no occluded region above the least volume is left; {r.last_handles} handle(s) "
                        f"in the map could not be grasped ({r.last_grasp})"
                    )
                return "done", "no occluded region above the least volume and no handle is left"
            if did.startswith("fault"):
                r.say(progress_line(r, fields, did, t_it))
                return "fault", did[len("fault: ") :]
            if o.dry_run:
                r.say(progress_line(r, fields, did, t_it))
                return "done", "dry run: one iteration planned, nothing sent"
        r.say(progress_line(r, fields, did, t_it))
        r.iteration += 1
        if r.distance > moved_before:
            idle = 0
        else:
            # Nothing moved: let a little robot time pass (new frames, a new plan) but not forever.
            idle += 1
            if idle >= _IDLE_LIMIT:
                return "budget", f"{idle} iterations in a row moved nothing (last: {did})"
            r.hold(_IDLE_WAIT_S)
