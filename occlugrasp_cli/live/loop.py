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
:data:`.exploring._STILL_HIDDEN`), ``budget`` when the robot-time budget or the plan limit is reached, ``interrupted`` on
Ctrl-C (the arm is stopped first), ``fault`` when the robot reports one (a collision in
simulation). The recording is closed readable in every case.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OcclugraspError
from ..grasping import plan_grasp
from ..grasping.collision import CollisionChecker
from ..grasping.grasp import _handle_neighbourhood, table_plane
from ..grasping.paths import PathOptions, plan_path, time_path
from .detection import isolated
from .exploring import COARSE_CELL, Exploring, write_doc
from .link import RobotLink, Trajectory
from .options import OUTCOMES, RUN_SCHEMA, Progress, RunError, RunOptions, RunResult
from .recording import discard_out, make_out
from .state import FORGET_MARGIN, SPEED_SHARE
from .summary import progress_line, write_run
from .workspace import GRASP_MARGIN, grasp_region, handle_key, spread, swept_box, workspace_bounds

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
_IDLE_LIMIT = 5  # iterations in a row that move nothing before the run gives up
_IDLE_WAIT_S = 0.5  # [s] robot time let pass after an iteration that moved nothing (new frames)
_CARRY_PLAN_S = 2.0  # [s] the path planner's time for the carry to the drop pose
_key = handle_key  # the name tests/live/test_run.py uses


class _Run(Exploring):
    """What one run does next (module docstring); :func:`run` drives it."""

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
            write_doc(it_dir / "handles.json", {"schema": "occlugrasp/handles/1", **detection.to_dict()})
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
        write_doc(
            it_dir / "handles.json",
            {
                "schema": "occlugrasp/handles/1",
                **detection.to_dict(),
                "scores": {k: s.to_dict() for k, s in plan.scores.items()},
            },
        )
        write_doc(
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
        checker = self.checker(cell=COARSE_CELL, region=region)
        found = plan_path(checker, self.q_now, drop, PathOptions(time_budget=_CARRY_PLAN_S), self.rng)
        path = found.path if found.found else np.stack([self.q_now, drop])
        self.guard.set_world(self.table, self.covering(checker, region, path, COARSE_CELL), self.near)
        t = time_path(self.robot, path, self.gripper.tcp_frame, SPEED_SHARE * self.options.safety.tool_speed)
        self.send(Trajectory(t, path, "carry"), "carry to the drop pose")


def run(
    link: RobotLink,
    options: RunOptions,
    out: str | Path,
    *,
    progress: Progress | None = None,
    keep: bool = True,
) -> RunResult:
    """Explore and grasp until done, out of budget, interrupted or faulted; everything under ``out``.

    ``keep=False`` is for a caller that deletes ``out`` after reading ``run.json`` (a trial): no
    ``run.png`` is drawn and no session recorded.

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
        r = _Run(link, options, out, progress, record=keep)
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
    doc = write_run(r, out, outcome, reason, time.perf_counter() - wall0, figure=keep)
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
