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
:data:`_REPLAN_GROWTH` more of the space around it was observed.

The run ends ``done`` when every object is grasped (in simulation, where their number is known),
or when no occluded region of at least ``min_region_volume`` is left and no handle is (a region an earlier extraction found counts as left while half of it is still unknown:
:data:`_STILL_HIDDEN`), ``budget`` when the robot-time budget or the plan limit is reached, ``interrupted`` on
Ctrl-C (the arm is stopped first), ``fault`` when the robot reports one (a collision in
simulation). The recording is closed readable in every case.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..cache import write_json_atomic
from ..errors import OcclugraspError
from ..frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from ..frontiers.geometry import Plane
from ..grasping import GraspOptions, HandleOptions, plan_grasp
from ..grasping.collision import CollisionChecker, map_obstacles
from ..grasping.grasp import _handle_neighbourhood, table_plane
from ..grasping.paths import PathOptions, plan_path, time_path
from ..limits import HORIZON, SAMPLES
from ..mapping import Bounds, ShadowMap, TsdfMap
from ..mapping.fusion import choose_voxel_size, frame_points
from ..planning import METHODS, controls_to_execute, make_planner, plan_exploration
from ..robot import ArmGeometry, IKOptions, RobotModel, solve_ik
from .detection import HandleTracker, isolated
from .link import ExecutionStatus, RobotLink, Trajectory, new_view
from .recording import RunRecorder
from .safety import Guard, NearView, SafetyOptions

__all__ = ["OUTCOMES", "RUN_SCHEMA", "RunError", "RunOptions", "RunResult", "run", "workspace_bounds"]

RUN_SCHEMA = "occlugrasp/run/1"
OUTCOMES = ("done", "budget", "interrupted", "fault")
FORGET_MARGIN = 0.06  # [m] around a grasped handle: the object's body is in there
TRIED_RADIUS = 0.03  # [m] a missed handle's neighbourhood, not tried again
_WAIT_S = 0.5  # [s] robot time between looks at an execution (frames are fused meanwhile)
_LIFT = 0.10  # [m] straight up after the retreat
_REGION_MARGIN = 0.05  # [m] beyond the arm's shapes along a motion: the map checked against it
_GRASP_MARGIN = 0.3  # [m] around the arm and the handles: the map the grasp planner avoids
_COARSE_CELL = 0.02  # [m] obstacle cells for exploration and the carry (the grasp's are finer)
# [m] how close exploration and the carry may pass the map's obstacles: a measured surface's cells
# sit within a voxel or two of the true surface (a finger grazing a box's top touched it). Below
# the clearance carved around the arm's recorded configurations (map_obstacles: 1.5 cm).
_PADDING = 0.01
_FALLBACK_SAMPLES = 50  # sampled plans tried when a plan's first step can't be executed
_CORRIDOR = 0.25  # [m] around a handle: where a grasp's approach and hand go
_REPLAN_GROWTH = (
    0.10  # a handle that could not be grasped is planned again when this share more is seen near it
)
_IDLE_LIMIT = 5  # iterations in a row that move nothing before the run gives up
# A region found before and missing from this extraction is explored still while this share of
# it is unknown (its occluder seen from too close or askew no longer passes as one, but nothing
# behind it was seen): a run is done when the hidden space was looked into, not when it stops
# being recognised as a region.
_STILL_HIDDEN = 0.5
_HIDDEN_SAMPLES = 200  # points drawn from a region's Gaussian to tell how much of it is still unknown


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


Progress = Callable[[str], None]


def workspace_bounds(
    robot: RobotModel, tool_frame: str, table: Plane | None, T_world_camera: NDArray[np.float64]
) -> tuple[Bounds, str]:
    """The arm's reachable workspace above the table, in front of the camera's start pose.

    Camera and tool positions of 4000 random joint samples, kept within ±50° of the azimuth about
    the base of the point the start camera looks at, from 3 cm below the table (or the base) up;
    the shorter sides are then grown to the longest (the map's volume is a cube of it anyway).
    """
    q = robot.limits.sample(np.random.default_rng(0), 4000)
    pts = np.concatenate([robot.T_world_camera(q)[:, :3, 3], robot.T_world_frame(q, tool_frame)[:, :3, 3]])
    # The sector around the point the camera looks at (0.7 m along its optical axis).
    look = T_world_camera[:3, 3] + 0.7 * T_world_camera[:3, 2]
    az0 = math.atan2(look[1], look[0])
    az = np.arctan2(pts[:, 1], pts[:, 0])
    near = np.abs((az - az0 + np.pi) % (2 * np.pi) - np.pi) <= np.radians(50)
    near &= np.hypot(pts[:, 0], pts[:, 1]) >= 0.1
    z0 = float(-table.d) if table is not None else 0.0
    near &= pts[:, 2] >= z0 - 0.03
    p = np.vstack([pts[near], T_world_camera[:3, 3] + 0.1, T_world_camera[:3, 3] - 0.1])
    lo3, hi3 = p.min(axis=0), p.max(axis=0)
    lo3[2] = z0 - 0.03
    # The map's volume is a cube of its longest side: up to that side, the shorter ones grow for
    # nothing, the horizontal ones toward the base (plans may look from above it), the height up.
    side = float(np.max(hi3 - lo3))
    for axis in (0, 1):
        spare = side - (hi3[axis] - lo3[axis])
        down = spare if lo3[axis] > 0 else (0.0 if hi3[axis] < 0 else 0.5 * spare)
        lo3[axis], hi3[axis] = lo3[axis] - down, hi3[axis] + spare - down
    hi3[2] = min(float(pts[:, 2].max()), lo3[2] + side)
    why = (
        "the camera's and tool's reach within ±50° of the start view, "
        + (f"from 3 cm below the table (z = {z0:.3f} m)" if table is not None else "from 3 cm below the base")
        + " up to the reach; the shorter sides grown to the longest (toward the base)"
    )
    return Bounds(tuple(lo3.round(3)), tuple(hi3.round(3))), why


class _Clock:
    """Computing time per part [s] (wall) and robot time per activity [s] (robot clock)."""

    def __init__(self) -> None:
        self.compute: dict[str, float] = dict.fromkeys(
            ("fusing", "frontiers", "planning", "detecting", "grasp_planning", "checking"), 0.0
        )
        self.robot: dict[str, float] = dict.fromkeys(("exploring", "grasping", "idle"), 0.0)

    def timed(self, part: str) -> _Timer:
        return _Timer(self.compute, part)


class _Timer:
    def __init__(self, into: dict[str, float], key: str) -> None:
        self.into, self.key = into, key

    def __enter__(self) -> _Timer:
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.into[self.key] += time.perf_counter() - self.t0


class _Run:
    """The state of one run (module docstring); :func:`run` drives it."""

    def __init__(self, link: RobotLink, options: RunOptions, out: Path, progress: Progress | None) -> None:
        self.link = link
        self.options = options
        self.out = out
        self.say = progress or (lambda _line: None)
        self.info = link.describe()
        self.robot = self.info.robot
        self.gripper = self.info.gripper
        self.guard = Guard(link, self.robot, self.gripper, options.safety)
        self.geometry = ArmGeometry.from_robot(self.robot)
        self.rng = np.random.default_rng(options.seed)
        self.clock = _Clock()
        self.t0_ns = link.now_ns()
        self.recorder = RunRecorder(out / "session", self.info, self.t0_ns)
        self.map: TsdfMap | None = None
        self.shadows: ShadowMap | None = None
        self.pending: list[Any] = []  # frames before the map exists
        self.T_cams: list[NDArray[np.float64]] = []
        self.q_frames: list[NDArray[np.float64]] = []
        self.q_now = np.zeros(self.robot.n_joints)
        self.cam_prev: NDArray[np.float64] | None = None
        self.distance = 0.0
        self.finger = 0.5 * self.gripper.max_opening
        self.holding = False
        # From the approach until backed out: the hand may touch (or, in simulation, be inside) the
        # object, so where the arm was then is not known to be free space.
        self.touching = False
        self.table: Plane | None = None
        self.attempts: list[dict[str, Any]] = []
        self.tried: list[NDArray[np.float64]] = []
        self.refused: list[str] = []
        self.plans = 0
        self.iteration = 0
        self.collisions = 0
        self.map_why: dict[str, Any] = {}
        self.q_start = self.q_now
        self.last_handles = 0
        self.last_grasp = ""
        self.fused = 0
        self.map_version = 0
        self._surface: tuple[int, int, NDArray[np.float64]] | None = None
        self.tracker = HandleTracker()
        self.frontier_table: Plane | None = None
        self.last_regions: Any = None  # the last frontier set with a region of the least volume
        self.unplannable: dict[tuple[float, ...], int] = {}  # handle centre → observed voxels near it then

    # -- robot data ------------------------------------------------------------------------

    def sync(self) -> None:
        """Take what the robot reported since the last look: record it, fuse the frames."""
        joints, frames = self.link.joint_states(), self.link.frames()
        self.recorder.robot_data(joints, frames, self.finger)
        if joints:
            self.q_now = joints[-1].position.copy()
            cams = self.robot.T_world_camera(np.stack([j.position for j in joints]))[:, :3, 3]
            if self.cam_prev is not None:
                cams = np.vstack([self.cam_prev, cams])
            self.distance += float(np.sum(np.linalg.norm(np.diff(cams, axis=0), axis=1)))
            self.cam_prev = cams[-1:]
        # Frames from (nearly) where the last fused one was seen add no view, only noise averaging;
        # while the hand holds an object, the object fills the view: both are recorded, not fused.
        new = []
        for f in frames:
            if not self.holding and self._keyframe(f.T_world_camera):
                new.append(f)
                self.T_cams.append(f.T_world_camera)
                if not self.touching:
                    self.q_frames.append(f.joints if f.joints is not None else self.q_now)
        if self.map is None:
            self.pending += new
            return
        assert self.shadows is not None  # made with the map
        with self.clock.timed("fusing"):
            for f in self.pending + new:
                self.map.integrate(f)
                self.shadows.integrate(f)
                self.fused += 1
        self.pending = []

    def _keyframe(self, T: NDArray[np.float64]) -> bool:
        return new_view(self.T_cams[-1] if self.T_cams else None, T)

    def now_s(self) -> float:
        return (self.link.now_ns() - self.t0_ns) / 1e9

    def make_map(self) -> None:
        o = self.options
        if o.bounds is not None:
            bounds, why = o.bounds, "given with --bounds"
        else:
            frames = self.pending[-3:]
            pts = np.concatenate([frame_points(f) for f in frames]) if frames else np.zeros((0, 3))
            self.table = table_plane(pts, np.random.default_rng(0)) if len(pts) else None
            bounds, why = workspace_bounds(
                self.robot, self.gripper.tcp_frame, self.table, self.pending[-1].T_world_camera
            )
        if o.voxel_size is not None:
            voxel, vwhy = o.voxel_size, "given with --voxel-size"
        else:
            voxel, vwhy = choose_voxel_size(bounds)
        self.map = TsdfMap(bounds, voxel)
        # Hidden unknown space, told from space no camera looked into, at the obstacles' cells.
        self.shadows = ShadowMap(bounds, max(self.options.grasp.cell, voxel))
        self.map_why = {"bounds": bounds.to_list(), "bounds_why": why, "voxel_size": voxel, "voxel_why": vwhy}

    # -- execution ---------------------------------------------------------------------------

    def send(self, traj: Trajectory, what: str) -> ExecutionStatus | None:
        """Check, send and follow a trajectory to its end (fusing meanwhile); None when refused."""
        stamp = self.link.now_ns()
        verdict = self.guard.check(traj, self.q_now)
        if not verdict.ok:
            self.refused.append(f"{what}: {verdict.reason}")
            self.recorder.event(stamp, event="refused", what=what, reason=verdict.reason)
            return None
        if self.options.dry_run:
            self.say(f"  dry run: would send {what}: {len(traj.t_s)} points, {traj.duration:.1f} s")
            return None
        self.recorder.trajectory(traj, stamp)
        verdict = self.guard.execute(traj, self.q_now)
        if not verdict.ok:  # the state moved between check and send
            self.refused.append(f"{what}: {verdict.reason}")
            return None
        t_start = self.now_s()
        status = self.link.wait(0.0)
        try:
            while not status.done:
                status = self.link.wait(_WAIT_S)
                self.sync()
        except KeyboardInterrupt:
            self.link.stop()
            self.sync()
            raise
        self.sync()
        bucket = "exploring" if traj.kind == "explore" else "grasping"
        self.clock.robot[bucket] += self.now_s() - t_start
        self.recorder.event(
            self.link.now_ns(), event="executed", what=what, state=status.state, reason=status.reason
        )
        if status.state == "fault" and status.reason.startswith("collision"):
            self.collisions += 1
        return status

    def grip(self, close: bool) -> Any:
        t = self.now_s()
        result = self.link.gripper(close=close)
        self.finger = 0.5 * result.opening
        self.sync()  # frames taken while the fingers moved: the object was still held, or not yet
        self.holding = bool(result.holding)
        self.clock.robot["grasping"] += self.now_s() - t
        return result

    def hold(self, seconds: float) -> None:
        t = self.now_s()
        self.link.wait(seconds)
        self.sync()
        self.clock.robot["idle"] += self.now_s() - t

    # -- the world model ----------------------------------------------------------------------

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
            region = _swept_box(self.geometry, joints, _REGION_MARGIN)
        with self.clock.timed("checking"):
            obstacles = map_obstacles(
                self.map,
                free_configurations=_spread([*self.q_frames, self.q_now]),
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
        lo, hi = _swept_box(self.geometry, joints, _REGION_MARGIN)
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
            region = _grasp_region(self.geometry, self.q_now, detection.handles)
            plan = plan_grasp(
                self.robot,
                self.map,
                detection,
                self.q_now,
                surface_points=points,
                recorded_joints=_spread([*self.q_frames, self.q_now]),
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
                self.unplannable[_key(h.centre)] = self._observed_near(h.centre)
            return None
        self.guard.set_world(self.table, checker, self.near)
        handle = next(h for h in detection.handles if h.id == plan.handle)
        return self.attempt(plan, handle)

    def _observed_near(self, centre: NDArray[np.float64]) -> int:
        """Observed voxels within :data:`_CORRIDOR` of ``centre`` (3,) [m] (where a grasp of it goes)."""
        assert self.map is not None
        m = self.map
        lo = np.clip(m.world_to_index(centre - _CORRIDOR), 0, m.shape)
        hi = np.clip(m.world_to_index(centre + _CORRIDOR) + 1, 0, m.shape)
        return int(np.count_nonzero(m.weight[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]))

    def _failed_before(self, handle: Any) -> bool:
        """Whether the same handle (kept by the tracker, so unchanged) could not be grasped before
        and the space its grasp would go through is hardly better known since."""
        seen = self.unplannable.get(_key(handle.centre))
        return seen is not None and self._observed_near(handle.centre) <= seen * (1 + _REPLAN_GROWTH)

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
                self.unplannable[_key(handle.centre)] = self._observed_near(handle.centre)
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

    def _end_attempt(self, record: dict[str, Any], outcome: str, why: str) -> str:
        record["outcome"], record["why"] = outcome, why
        if record["t_s"] is None:
            record["t_s"] = self.now_s()
        self.attempts.append(record)
        return outcome

    def forget(self, handle: Any) -> None:
        """The grasped object has left: the space around its handle, down to the table, is unknown again."""
        assert self.map is not None and self.shadows is not None
        ends = np.stack([handle.centre + s * 0.5 * handle.length * handle.axis for s in (-1, 1)])
        r = handle.radius + FORGET_MARGIN
        lo, hi = ends.min(axis=0) - r, ends.max(axis=0) + r
        if self.table is not None:
            lo[2] = min(lo[2], -self.table.d + 0.005)
        self.map.forget(lo, hi)
        self.shadows.forget(lo, hi)
        self.map_version += 1

    def retreat(
        self, approach: NDArray[np.float64], spheres: tuple[tuple[NDArray[np.float64], float], ...]
    ) -> ExecutionStatus | None:
        """Back out along the approach, then 10 cm straight up."""
        q_back = approach[::-1]
        T = self.robot.T_world_frame(q_back[-1], self.gripper.tcp_frame).copy()
        T[:3, 3] += np.array([0.0, 0.0, _LIFT])
        ik = solve_ik(
            self.robot,
            self.gripper.tcp_frame,
            T,
            q_back[-1],
            options=IKOptions(restarts=0, max_iterations=100),
        )
        path = np.vstack([q_back, ik.q[None]]) if ik.found else q_back
        t = time_path(self.robot, path, self.gripper.tcp_frame, 0.97 * self.options.safety.tool_speed)
        return self.send(Trajectory(t, path, "retreat", allowed=spheres), "retreat and lift")

    def carry(self) -> None:
        """To the drop pose, by a collision-free path in the map where one is found."""
        drop = self.drop_joints
        assert self.map is not None
        # The map around the straight way there, with room for a detour; the path found is
        # checked against the map around itself when it strays outside.
        region = _swept_box(self.geometry, np.stack([self.q_now, drop]), _GRASP_MARGIN)
        checker = self.checker(cell=_COARSE_CELL, region=region)
        found = plan_path(checker, self.q_now, drop, PathOptions(time_budget=2.0), self.rng)
        path = found.path if found.found else np.stack([self.q_now, drop])
        self.guard.set_world(self.table, self.covering(checker, region, path, _COARSE_CELL), self.near)
        t = time_path(self.robot, path, self.gripper.tcp_frame, 0.97 * self.options.safety.tool_speed)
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

    @functools.cached_property
    def near(self) -> NearView:
        """Where the map saw surfaces and what they hide, for the safety check's near-view rule."""
        return NearView(self._seen_blocked, self.info.intrinsics, self.info.min_range)

    def _seen_blocked(self, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] are on or behind a surface the cameras saw."""
        assert self.map is not None and self.shadows is not None
        m = self.map
        ijk = m.world_to_index(points)
        inside = m.in_map(ijk)
        out = np.zeros(len(points), dtype=bool)
        i, j, k = ijk[inside].T
        out[inside] = m.solid[i, j, k]
        return out | self.shadows.hidden(points)

    def _hidden_share(self, region: Any) -> float:
        """Share of points drawn from ``region``'s Gaussian, inside the map, that are unknown in it."""
        assert self.map is not None
        rng = np.random.default_rng(0)  # the same draw each time: the share changes with the map only
        pts = rng.multivariate_normal(region.mean, region.covariance, _HIDDEN_SAMPLES)
        ijk = self.map.world_to_index(pts)
        ijk = ijk[self.map.in_map(ijk)]
        if not len(ijk):
            return 0.0
        return float(np.mean(self.map.unknown[ijk[:, 0], ijk[:, 1], ijk[:, 2]]))

    def to_execute(self, result: Any, fs: Any) -> tuple[Trajectory | None, str]:
        """The longest start of a plan's first T − 1 steps that stays in the map and passes the safety
        checks, or None and why not."""
        assert self.map is not None
        o = self.options
        ex = controls_to_execute(result, self.robot, fs.table, table_clearance=o.safety.table_clearance)
        steps = _inside_map(self.robot, ex.joints, self.map)
        joints = ex.joints[: steps + 1]
        if len(joints) < 2:
            return None, ex.reason if steps == ex.steps else "the camera would leave the map"
        self.guard.set_world(self.table, self.checker(joints, _COARSE_CELL), self.near)
        traj = self.executable(joints)
        if traj is None:
            return None, self.guard.check(self.explore_trajectory(joints[:2]), self.q_now).reason
        return traj, ""

    def explore_trajectory(self, joints: NDArray[np.float64]) -> Trajectory:
        frame = self.robot.camera_frame or self.robot.tip_link
        t = time_path(self.robot, joints, frame, 0.97 * self.options.safety.camera_speed)
        return Trajectory(t, joints, "explore")

    def executable(self, joints: NDArray[np.float64]) -> Trajectory | None:
        """The longest start of the exploration waypoints (k + 1, n) that the safety check passes."""
        for k in range(len(joints) - 1, 0, -1):
            traj = self.explore_trajectory(joints[: k + 1])
            if self.guard.check(traj, self.q_now).ok:
                return traj
        return None

    @property
    def drop_joints(self) -> NDArray[np.float64]:
        if self.options.drop_joints is not None:
            return np.asarray(self.options.drop_joints, dtype=float)
        if self.info.drop_joints is not None:
            return self.info.drop_joints
        return self.q_start


def _key(centre: NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(np.round(np.asarray(centre, dtype=float), 4).tolist())


def _swept_box(
    geometry: ArmGeometry, joints: NDArray[np.float64], margin: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lo, hi) [m] around the arm's collision shapes (their bounding spheres) along ``joints``
    (K, n), densified, ± ``margin``."""
    q = np.asarray(joints, dtype=float)
    steps = [np.linspace(a, b, 6)[:-1] for a, b in itertools.pairwise(q)]
    dense = np.vstack([*steps, q[-1:]])
    centre, radius = _bounding_spheres(geometry)
    T = geometry.placements(dense)  # (K, S, 4, 4)
    c = np.einsum("ksij,sj->ksi", T[..., :3, :3], centre) + T[..., :3, 3]
    lo = (c - radius[:, None]).reshape(-1, 3).min(axis=0)
    hi = (c + radius[:, None]).reshape(-1, 3).max(axis=0)
    return lo - margin, hi + margin


@functools.lru_cache(maxsize=8)
def _bounding_spheres(geometry: ArmGeometry) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each shape's bounding sphere in its own frame: centres (S, 3) [m], radii (S,) [m]."""
    centre, radius = [], []
    for g in geometry.geometries:
        g.computeLocalAABB()
        centre.append(np.asarray(g.aabb_center, dtype=float))
        radius.append(float(g.aabb_radius))
    return np.asarray(centre), np.asarray(radius)


def _grasp_region(
    geometry: ArmGeometry, q: NDArray[np.float64], handles: Any
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lo, hi) [m]: the arm now and every handle, ± :data:`_GRASP_MARGIN` (where a transit and
    approach go; the safety check then covers the planned trajectory's own swept box)."""
    lo, hi = _swept_box(geometry, q[None], 0.0)
    c = np.asarray([h.centre for h in handles]).reshape(-1, 3)
    return np.minimum(lo, c.min(axis=0)) - _GRASP_MARGIN, np.maximum(hi, c.max(axis=0)) + _GRASP_MARGIN


def _spread(qs: list[NDArray[np.float64]], step: float = 0.05, most: int = 80) -> NDArray[np.float64]:
    """Configurations (K, n) the arm was in, at least ``step`` [rad] apart (the last always kept)."""
    kept = [qs[0]]
    for q in qs[1:]:
        if np.max(np.abs(q - kept[-1])) >= step:
            kept.append(q)
    kept.append(qs[-1])
    out = np.asarray(kept)
    if len(out) > most:
        out = np.vstack([out[np.linspace(0, len(out) - 2, most - 1).astype(int)], out[-1:]])
    return out


def _inside_map(robot: RobotModel, joints: NDArray[np.float64], m: TsdfMap, margin: float = 0.05) -> int:
    """How many steps of ``joints`` (k + 1, n) keep the camera inside the map, ``margin`` [m] from its faces."""
    p = robot.T_world_camera(joints)[:, :3, 3]
    lo, hi = np.asarray(m.bounds.lo) + margin, np.asarray(m.bounds.hi) - margin
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    for k in range(1, len(joints)):
        if not inside[k]:
            return k - 1
    return len(joints) - 1


def _write(path: Path, doc: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, doc)


def run(
    link: RobotLink, options: RunOptions, out: str | Path, *, progress: Progress | None = None
) -> RunResult:
    """Explore and grasp until done, out of budget, interrupted or faulted; everything under ``out``.

    Raises:
        RunError: ``out`` exists and is not empty.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise RunError(f"{out} exists and is not empty; choose a new --out folder")
    out.mkdir(parents=True, exist_ok=True)
    r = _Run(link, options, out, progress)
    outcome, reason = "budget", ""
    wall0 = time.perf_counter()
    try:
        r.hold(options.look)
        r.q_start = r.q_now.copy()
        r.make_map()
        r.sync()
        outcome, reason = _loop(r)
    except KeyboardInterrupt:
        link.stop()
        outcome, reason = "interrupted", "Ctrl-C: the arm was stopped"
    finally:
        with_session = not r.recorder.closed
        if with_session:
            r.recorder.event(link.now_ns(), event="end", outcome=outcome, reason=reason)
            r.recorder.close()
    doc = _summary(r, outcome, reason, time.perf_counter() - wall0)
    from ..report.figures import run_figure

    try:
        surface = r.map.surface_points() if r.map is not None else np.zeros((0, 3))
        cams = np.asarray(r.T_cams)[:, :3, 3] if r.T_cams else np.zeros((0, 3))
        run_figure(doc, surface, cams, out / "run.png")
    except Exception as err:  # a figure must never lose a run's record
        doc["figure_error"] = str(err)
    write_json_atomic(out / "run.json", doc)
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
            r.say(_line(r, fields, "dry run: a grasp planned, nothing sent", t_it))
            return "done", "dry run: one iteration planned, nothing sent"
        if grasp == "refused":
            did = f"grasp refused: {r.refused[-1]}"
        elif grasp is not None:
            did = f"attempt: {grasp} ({r.attempts[-1]['why']})"
            if grasp in ("collision", "fault"):
                r.say(_line(r, fields, did, t_it))
                return "fault", r.attempts[-1]["why"]
        else:
            did, more = r.explore(it_dir)
            fields.update(more)
            if did == "nothing to explore":
                r.say(_line(r, fields, did, t_it))
                if r.last_handles:
                    return "done", (
                        f"no occluded region above the least volume is left; {r.last_handles} handle(s) "
                        f"in the map could not be grasped ({r.last_grasp})"
                    )
                return "done", "no occluded region above the least volume and no handle is left"
            if did.startswith("fault"):
                r.say(_line(r, fields, did, t_it))
                return "fault", did[len("fault: ") :]
            if o.dry_run:
                r.say(_line(r, fields, did, t_it))
                return "done", "dry run: one iteration planned, nothing sent"
        r.say(_line(r, fields, did, t_it))
        r.iteration += 1
        if r.distance > moved_before:
            idle = 0
        else:
            # Nothing moved: let a little robot time pass (new frames, a new plan) but not forever.
            idle += 1
            if idle >= _IDLE_LIMIT:
                return "budget", f"{idle} iterations in a row moved nothing (last: {did})"
            r.hold(0.5)


def _line(r: _Run, f: dict[str, Any], did: str, t_it: float) -> str:
    parts = [f"it {r.iteration:3d}", f"t {r.now_s():6.1f} s"]
    if "regions" in f:
        parts.append(
            f"regions {f['regions']}" + (f" (remembered {f['remembered']})" if "remembered" in f else "")
        )
    if "cost" in f:
        parts.append(f"plan {f['cost']:.3g} in {f['plan_s']:.2f} s")
    if "travel" in f:
        parts.append(f"camera {f['travel']:.2f} m")
    parts.append(f"handles {f.get('handles', 0)}")
    parts.append(f"compute {time.perf_counter() - t_it:.1f} s")
    return "  ".join(parts) + f"  → {did}"


def _summary(r: _Run, outcome: str, reason: str, wall_s: float) -> dict[str, Any]:
    c = r.clock.compute
    robot_s = r.now_s()
    computing = sum(c.values())
    total = robot_s + computing
    grasped = sum(a["outcome"] == "grasped" for a in r.attempts)
    missed = sum(a["outcome"] == "missed" for a in r.attempts)
    time_s = {
        "total": total,
        "motion": r.clock.robot["exploring"] + r.clock.robot["grasping"],
        "robot": robot_s,
        "computing": computing,
        "wall": wall_s,
        "frontiers": c["frontiers"],
        "planning": c["planning"],
        "exploring": r.clock.robot["exploring"],
        "grasping": r.clock.robot["grasping"] + c["grasp_planning"],
        "grasp_planning": c["grasp_planning"],
        "fusing": c["fusing"],
        "detecting": c["detecting"],
        "checking": c["checking"],
        "per_object_s": total / grasped if grasped else None,
    }
    return {
        "schema": RUN_SCHEMA,
        "robot": r.info.uri,
        "method": r.options.method,
        "samples": r.options.samples if r.options.method == "sample" else None,
        "horizon": r.options.horizon,
        "regions": r.options.regions,
        "seed": r.options.seed,
        "outcome": {"outcome": outcome, "reason": reason},
        "objects": r.info.objects,
        "grasped": grasped,
        "missed": missed,
        "collisions": r.collisions,
        "joint_names": list(r.robot.joint_names),
        "attempts": r.attempts,
        "plans": r.plans,
        "iterations": r.iteration + (1 if outcome != "interrupted" else 0),
        "distance_m": r.distance,
        "time_s": time_s,
        "frames": r.recorder.frames,
        "fused_frames": r.fused,
        "refused": r.refused,
        "map": r.map_why,
        "options": {k: v for k, v in asdict(r.options).items() if k not in ("safety", "handles", "grasp")},
        "session": "session",
    }
