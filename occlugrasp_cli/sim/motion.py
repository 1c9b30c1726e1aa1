"""Arm motions for the simulated recorder: hold still, a short camera sweep, joint waypoints, or a
tour of views that see the handles.

Motions are sampled joint trajectories. The sweep moves the camera sideways at the paper's
exploration speed (5 cm/s) with its orientation fixed; waypoint motions interpolate linearly in
joint space, timed so the camera never moves faster than ``speed`` and no joint exceeds its
velocity limit, and may hold still at each waypoint. ``reveal`` visits a view of each graspable's
handle in turn (:func:`~occlugrasp_cli.sim.views.handle_views`), holding at each, along straight
joint paths that keep the arm and camera ``clearance`` from the scene meshes (lifted
intermediate waypoints are added where a straight path would come closer).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import SimError
from ..robot import IKOptions, RobotModel, look_at, solve_ik
from .fields import is_finite
from .views import Clearance, HandleView, ViewOptions, _ik_near, handle_views
from .world import SimWorld

__all__ = [
    "CAMERA_SPEED",
    "MOTIONS",
    "JointTrajectory",
    "MotionPlan",
    "RevealOptions",
    "hold",
    "load_motion",
    "plan_reveal",
    "sweep",
    "waypoints",
    "write_motion_file",
]

CAMERA_SPEED = 0.05  # [m/s] the paper's exploration speed
MOTIONS = ("sweep", "hold", "reveal")
_RATE_HZ = 100.0
_LIFTS = (0.1, 0.2, 0.3)  # [m] heights tried for an intermediate camera waypoint above a blocked path


@dataclass(frozen=True)
class JointTrajectory:
    """Joint positions ``q`` (K, n) [rad] and velocities ``qd`` (K, n) [rad/s] at ``t_s`` (K,) [s] from 0."""

    t_s: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]

    @property
    def duration(self) -> float:
        return float(self.t_s[-1])

    def held_until(self, t_end_s: float) -> JointTrajectory:
        """The same motion, then still at its last pose until ``t_end_s`` [s] (same sample period)."""
        dt = float(self.t_s[1] - self.t_s[0]) if len(self.t_s) > 1 else 1.0 / _RATE_HZ
        extra = int(np.ceil((t_end_s - self.duration) / dt - 1e-9))
        if extra <= 0:
            return self
        t = np.concatenate([self.t_s, self.duration + dt * np.arange(1, extra + 1)])
        q = np.vstack([self.q, np.repeat(self.q[-1:], extra, axis=0)])
        qd = np.vstack([self.qd, np.zeros((extra, self.q.shape[1]))])
        return JointTrajectory(t, q, qd)

    def at(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint positions (len(t), n) interpolated at times ``t_s`` [s] (clamped to the motion)."""
        return np.stack([np.interp(t_s, self.t_s, self.q[:, j]) for j in range(self.q.shape[1])], -1)


def _from_samples(q: NDArray[np.float64], dt: float) -> JointTrajectory:
    t = np.asarray(np.arange(len(q)) * dt, dtype=np.float64)
    qd = np.asarray(np.gradient(q, dt, axis=0), dtype=float) if len(q) > 1 else np.zeros_like(q)
    return JointTrajectory(t, q, qd)


def hold(q0: NDArray[np.float64], duration: float = 1.0) -> JointTrajectory:
    """Stay at ``q0`` for ``duration`` [s]."""
    check_duration(duration)
    n = int(round(duration * _RATE_HZ)) + 1
    return _from_samples(np.repeat(np.asarray(q0, float)[None], n, axis=0), 1.0 / _RATE_HZ)


def sweep(
    robot: RobotModel, q0: NDArray[np.float64], amplitude: float = 0.05, speed: float = CAMERA_SPEED
) -> JointTrajectory:
    """Move the camera ``amplitude`` [m] along its own +x (image right) and back, at ``speed`` [m/s].

    Each 10 ms sample is solved by IK for the camera pose from the previous sample, so the camera
    keeps its orientation; a pose the arm can't hold ends the sweep there.
    """
    if robot.camera_frame is None:
        raise SimError("a sweep needs the robot's camera frame")
    T0 = robot.T_world_camera(q0)
    step = speed / _RATE_HZ
    n = int(round(amplitude / step))
    offsets = np.concatenate([np.arange(n + 1), np.arange(n - 1, -1, -1)]) * step
    q = np.asarray(q0, float).copy()
    out = [q.copy()]
    opts = IKOptions(position_tolerance=1e-5, rotation_tolerance=1e-4, restarts=0, max_iterations=50)
    for d in offsets[1:]:
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + d * T0[:3, 0]
        res = solve_ik(robot, robot.camera_frame, T, q, options=opts)
        if not res.found or np.max(np.abs(res.q - q)) > 0.2:
            break  # the arm can't keep the camera on the line here
        q = res.q
        out.append(q.copy())
    return _from_samples(np.asarray(out), 1.0 / _RATE_HZ)


def waypoints(
    robot: RobotModel,
    points: NDArray[np.float64],
    speed: float = CAMERA_SPEED,
    holds_s: NDArray[np.float64] | None = None,
) -> JointTrajectory:
    """Linear joint-space motion through ``points`` (W, n) [rad], camera speed ≤ ``speed`` [m/s].

    ``holds_s`` (W,) [s]: how long the arm stays still on arriving at each point (default none).
    """
    points = np.asarray(points, dtype=float)
    holds = np.zeros(len(points)) if holds_s is None else np.asarray(holds_s, dtype=float)
    checks.number(speed, "the camera speed", SimError, gt=0, unit="m/s")
    if not (np.all(np.isfinite(holds)) and np.all(holds >= 0)):
        raise SimError("hold times must be finite seconds >= 0")
    vmax = np.where(robot.limits.velocity > 0, robot.limits.velocity, np.inf)
    durations = []
    for a, b in itertools.pairwise(points):
        s = np.linspace(0.0, 1.0, 41)[:, None]
        path = a + s * (b - a)
        if robot.camera_frame is not None:
            p = robot.T_world_camera(path)[:, :3, 3]
            length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        else:
            length = 0.0
        durations.append(max(length / speed, float(np.max(np.abs(b - a) / vmax)), 1.0 / _RATE_HZ))
    # The samples are allocated at 100 Hz: a slow motion over a long way is refused before that.
    check_duration(float(sum(durations) + holds.sum()))
    samples = [points[0]]
    samples.extend([points[0]] * int(round(holds[0] * _RATE_HZ)))
    for i, (a, b) in enumerate(itertools.pairwise(points), start=1):
        k = max(int(np.ceil(durations[i - 1] * _RATE_HZ)), 1)
        u = np.arange(1, k + 1)[:, None] / k
        samples.extend(a + u * (b - a))
        samples.extend([b] * int(round(holds[i] * _RATE_HZ)))
    return _from_samples(np.asarray(samples), 1.0 / _RATE_HZ)


def check_duration(seconds: float) -> None:
    """Refuse a motion longer than the limit (``OCCLUGRASP_MAX_MOTION_S``) before it is sampled."""
    from ..limits import MOTION_S

    MOTION_S.check(seconds, "the motion", hint="shorten it or raise its camera 'speed'")


@dataclass(frozen=True)
class RevealOptions:
    """Settings of the ``reveal`` motion.

    Attributes:
        speed: camera speed in transit [m/s]; much faster than the exploration sweep so that
            sessions stay small (~60 KB a frame), still 8 cm a frame at 10 Hz.
        hold_s: time the arm stays at each view [s].
        views: the view search, and the clearance kept along the transits.
        max_depth: levels of intermediate waypoints tried where a straight joint path is blocked.
    """

    speed: float = 0.8
    hold_s: float = 0.3
    views: ViewOptions = field(default_factory=ViewOptions)
    max_depth: int = 3

    def __post_init__(self) -> None:
        checks.number(self.speed, "reveal speed", SimError, gt=0, le=2, unit="m/s")
        checks.number(self.hold_s, "reveal hold_s", SimError, ge=0, le=10, unit="s")
        checks.integer(self.max_depth, "reveal max_depth", SimError, ge=0)


@dataclass(frozen=True)
class MotionPlan:
    """Joint waypoints of a motion, as a motion file holds them.

    Attributes:
        waypoints: (W, n) joint angles [rad] visited after the start, in order.
        holds_s: (W,) time the arm stays at each waypoint [s].
        speed: camera speed between waypoints [m/s].
        views: the handle views among the waypoints (``reveal``), in the order visited.
    """

    waypoints: NDArray[np.float64]
    holds_s: NDArray[np.float64]
    speed: float
    views: tuple[HandleView, ...] = ()

    def trajectory(self, robot: RobotModel, q0: NDArray[np.float64]) -> JointTrajectory:
        """The timed motion from ``q0`` (n,) [rad] through the waypoints."""
        return waypoints(
            robot, np.vstack([q0, self.waypoints]), self.speed, np.concatenate([[0.0], self.holds_s])
        )


def _route(
    clear: Clearance,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    home: NDArray[np.float64],
    clearance: float,
    depth: int,
    rng: np.random.Generator,
) -> list[NDArray[np.float64]] | None:
    """Waypoints after ``a`` ending at ``b`` whose straight joint paths keep ``clearance`` [m]; None if none found.

    A blocked path is split at a camera pose lifted above its middle (looking the average way),
    then, failing that, routed through ``home`` (the start pose).
    """
    if clear.path_distance(a, b) >= clearance:
        return [b]
    if depth == 0:
        return None
    robot = clear.robot
    Ta, Tb = robot.T_world_camera(a), robot.T_world_camera(b)
    mid = 0.5 * (a + b)
    z = Ta[:3, 2] + Tb[:3, 2]
    z = z / np.linalg.norm(z) if np.linalg.norm(z) > 1e-6 else Tb[:3, 2]
    for lift in _LIFTS:
        p = 0.5 * (Ta[:3, 3] + Tb[:3, 3]) + np.array([0.0, 0.0, lift])
        q = _ik_near(robot, look_at(p, p + z), mid, rng)
        if q is None or clear.distance(q[None])[0] < clearance:
            continue
        first = _route(clear, a, q, home, clearance, depth - 1, rng)
        second = _route(clear, q, b, home, clearance, depth - 1, rng) if first is not None else None
        if first is not None and second is not None:
            return first + second
    if not (np.array_equal(a, home) or np.array_equal(b, home)):
        first = _route(clear, a, home, home, clearance, depth - 1, rng)
        second = _route(clear, home, b, home, clearance, depth - 1, rng) if first is not None else None
        if first is not None and second is not None:
            return first + second
    return None


def plan_reveal(
    world: SimWorld,
    q0: NDArray[np.float64] | None = None,
    rng: np.random.Generator | None = None,
    options: RevealOptions | None = None,
) -> MotionPlan:
    """Waypoints from ``q0`` (n,) [rad] (default the scene's start) to a view of each handle in turn.

    Raises:
        SimError: a handle has no view (see :func:`handle_views`), or no clear path to a view
            was found (naming the handle).
    """
    options = RevealOptions() if options is None else options
    rng = np.random.default_rng(0) if rng is None else rng
    q0 = world.scene.start_joints if q0 is None else np.asarray(q0, dtype=float)
    views = handle_views(world, world.robot, q0, rng, options.views)
    clear = Clearance(world.scene, world.robot)
    gap = options.views.clearance
    here = q0
    points: list[NDArray[np.float64]] = []
    holds: list[float] = []
    for view in views:
        route = _route(clear, here, view.q, q0, gap, options.max_depth, rng)
        if route is None:
            raise SimError(
                f"scene {world.scene.name}: no path to the view of the handle of '{view.handle}' that keeps "
                f"the arm {gap * 100:.0f} cm from the objects"
            )
        points.extend(route)
        holds.extend([0.0] * (len(route) - 1) + [options.hold_s])
        here = view.q
    return MotionPlan(np.asarray(points), np.asarray(holds), float(options.speed), tuple(views))


def write_motion_file(plan: MotionPlan, path: str | Path) -> Path:
    """Write ``plan`` as a motion file (``{"waypoints": ..., "hold_s": ..., "speed": ...}``) to edit or replay.

    ``load_motion(path, robot, q0)`` gives the same trajectory as ``plan.trajectory(robot, q0)``.
    """
    path = Path(path)
    doc = {
        "waypoints": [[float(v) for v in p] for p in plan.waypoints],
        "hold_s": [float(h) for h in plan.holds_s],
        "speed": float(plan.speed),
        "views": [
            {"handle": v.handle, "waypoint": _index_of(plan.waypoints, v.q), "pixels": v.pixels}
            for v in plan.views
        ],
    }
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def _index_of(points: NDArray[np.float64], q: NDArray[np.float64]) -> int:
    hits = np.flatnonzero(np.all(points == q, axis=1))
    return int(hits[0]) if len(hits) else -1


# A motion file's fields: write_motion_file writes all four (``views`` is informative).
MOTION_FILE_FIELDS = ("waypoints", "speed", "hold_s", "views")


def load_motion(
    spec: str,
    robot: RobotModel,
    q0: NDArray[np.float64],
    *,
    world: SimWorld | None = None,
    rng: np.random.Generator | None = None,
) -> JointTrajectory:
    """``sweep``, ``hold``, ``reveal`` or a JSON file ``{"waypoints": [[n angles], ...], "speed": 0.05}``.

    The motion starts at ``q0``: the file's first waypoint is where the arm goes first. A file may
    give ``"hold_s"``: seconds to stay at every waypoint, one number or one per waypoint. ``reveal``
    needs the ``world`` (its views depend on the scene) and draws from ``rng``.
    """
    if spec == "sweep":
        return sweep(robot, q0)
    if spec == "hold":
        return hold(q0)
    if spec == "reveal":
        if world is None:
            raise SimError("the reveal motion needs the simulated world (its views depend on the scene)")
        return plan_reveal(world, q0, rng).trajectory(world.robot, q0)
    path = Path(spec)
    if not path.exists():
        raise SimError(f"motion {spec!r} is neither one of {', '.join(MOTIONS)} nor an existing file")
    from ..files import read_json

    doc = read_json(path, "motion file", SimError)
    unknown = sorted(set(doc) - set(MOTION_FILE_FIELDS)) if isinstance(doc, dict) else []
    if unknown:  # a misspelt 'speed' or 'hold_s' would be silently the default
        raise SimError(
            f"{path}: unknown field(s) {', '.join(map(repr, unknown))}; valid: {', '.join(MOTION_FILE_FIELDS)}"
        )
    pts = doc.get("waypoints") if isinstance(doc, dict) else None
    n = len(robot.joint_names)
    if not isinstance(pts, list) or not pts or not all(isinstance(p, list) and len(p) == n for p in pts):
        raise SimError(f"{path}: field 'waypoints' must be a non-empty list of {n}-angle lists [rad]")
    from ..limits import MOTION_WAYPOINTS

    # Each waypoint is checked and timed in Python: refuse a huge list before that work.
    MOTION_WAYPOINTS.check(len(pts), f"{path}", hint="use fewer waypoints")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for p in pts for v in p):
        raise SimError(f"{path}: field 'waypoints' must hold numbers (joint angles [rad])")
    if not all(is_finite(v) for p in pts for v in p):  # an integer too large for a float is not
        raise SimError(f"{path}: field 'waypoints' must hold finite joint angles [rad] (no NaN or inf)")
    arr = np.asarray(pts, dtype=float)
    for i, p in enumerate(arr):
        bad = robot.limits.violations(p)
        if bad:
            raise SimError(f"{path}: waypoint {i} is outside the joint limits: {bad[0]}")
    speed = checks.number(
        doc.get("speed", CAMERA_SPEED), f"{path}: field 'speed'", SimError, gt=0, unit="m/s"
    )
    holds = doc.get("hold_s", 0.0)
    if checks.is_number(holds):
        holds = [holds] * len(arr)
    ok = isinstance(holds, list) and len(holds) == len(arr)
    if not ok or not all(checks.is_number(h) and 0 <= h <= 60 for h in holds):
        raise SimError(
            f"{path}: field 'hold_s' must be seconds in [0, 60] to stay at each waypoint: one number "
            f"or a list of {len(arr)}"
        )
    return waypoints(robot, np.vstack([q0, arr]), float(speed), np.array([0.0, *holds], dtype=float))
