"""The safety check every trajectory passes before it is sent to a robot.

:func:`check_trajectory` refuses a :class:`~occlugrasp_cli.live.link.Trajectory` that breaks one of
these rules, in this order, naming the first broken one with its numbers:

1. **shape**: ``t_s`` (K,) with K ≥ 2, from 0, strictly increasing; ``q`` (K, n) finite, n the
   robot's joints.
2. **start**: the first point is within ``start_tolerance`` [rad] of the current joints, per joint.
3. **motion**, on dense samples of the path as the robot executes it (linear in time and joints),
   no joint moving more than ``resolution`` [rad] between samples: joint position limits; joint
   velocities (exact per segment for linear interpolation); the Cartesian speed of the camera
   frame (``explore``) or of the gripper's tool point (every other kind) against its limit ×
   ``speed_margin``; with a table, camera and tool point at least ``table_clearance`` above it.
4. **map**: only an ``approach`` (and the ``retreat`` back out of it, the object in the hand) may
   carry ``allowed`` spheres; with a collision checker, no arm shape touches the obstacles at any
   sample (those obstacles carved by the spheres).
5. **near view**, with a :class:`NearView`, for ``explore`` only: the camera does not come within
   its minimum range of surfaces the map saw. A depth camera returns nothing from a surface
   closer than that, so what lies beyond the part it saw stays unseen however close it comes
   (and the map's obstacles take space no camera saw into as free: a shelf's side wall going on
   above the frame, the top of a box the camera rose beside). At camera poses along the path
   (every ``near_step``), at most ``near_blocked`` of the points of its near view
   (:data:`NEAR_FROM` to the minimum range, across the image) may lie on or behind a seen
   surface, or no more than at the pose it starts from where that is more (a camera already too
   close may move away, or along, but not closer). (Unknown space no camera saw into does not count: rays into the open return
   nothing either, so it is everywhere around a camera that looks past the scene.)

Speeds and heights are judged on the continuous path, not only at the samples: between two
samples the point's path is a cubic Hermite curve through the samples' positions and tangents
(the tangents by a tiny finite step of forward kinematics), whose error at 0.01 rad steps is far
below a micrometre, so a sample-by-sample check can't miss a dip below the table or a speed peak
between samples. :class:`Guard` is where a loop sends trajectories: it checks, and only a
trajectory that passed reaches :meth:`RobotLink.execute`.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..frontiers.geometry import Plane
from ..grasping.collision import CollisionChecker, trajectory_contacts
from ..grasping.poses import Gripper
from ..robot import RobotModel
from ..session import Intrinsics
from .link import LinkError, RobotLink, Trajectory
from .motion import FramePath, dense_samples

__all__ = ["NEAR_FROM", "Guard", "NearView", "SafetyError", "SafetyOptions", "Verdict", "check_trajectory"]

_T0_TOLERANCE = 1e-9  # [s] how far from 0 the first time may be
_CARVED_KEEP = 8  # carved checkers kept per map checker
# [m] where the near view starts: closer, the arm's own hand and fingers fill the view.
NEAR_FROM = 0.15
_NEAR_RAYS = (6, 5)  # rays across the image (u, v) for the near view
_NEAR_DEPTH_STEP = 0.04  # [m] between the near view's points along a ray


# The only trajectories that may enter the target handle's neighbourhood despite the map.
NEIGHBOURHOOD_KINDS = ("approach", "retreat")


class SafetyError(LinkError):
    """The safety check was used wrongly (bad options, a robot without a camera or tool frame)."""


@dataclass(frozen=True)
class SafetyOptions:
    """Limits of :func:`check_trajectory`.

    Attributes:
        camera_speed: camera-centre speed limit for kind ``explore`` [m/s] (the paper's 5 cm/s).
        tool_speed: tool-point (``gripper.tcp_frame``) speed limit for every other kind [m/s].
        start_tolerance: largest difference between the first point and the current joints, per
            joint [rad].
        table_clearance: least height of the camera frame and the tool point above the table [m].
        resolution: largest joint step between checked interpolated samples [rad].
        speed_margin: factor on the speed limits, for the numerical slack of the timing [1].
        near_blocked: largest share of the camera's near view on or behind seen surfaces (rule 5) [1].
        near_step: camera travel between the poses whose near view is checked [m].
    """

    camera_speed: float = 0.05
    tool_speed: float = 0.08
    start_tolerance: float = 0.02
    table_clearance: float = 0.01
    resolution: float = 0.01
    speed_margin: float = 1.02
    near_blocked: float = 0.1
    near_step: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            value = checks.number(getattr(self, f.name), f"safety option {f.name}", SafetyError, gt=0)
            object.__setattr__(self, f.name, value)


@dataclass(frozen=True, eq=False)
class NearView:
    """What rule 5 needs: ``blocked`` maps world points (K, 3) [m] to whether they lie on or behind
    a surface the map saw (False outside the map), ``intrinsics`` of the depth camera, and its
    ``min_range`` [m] (no return from closer)."""

    blocked: Callable[[NDArray[np.float64]], NDArray[np.bool_]]
    intrinsics: Intrinsics
    min_range: float

    @functools.cached_property
    def points(self) -> NDArray[np.float64]:
        """(K, 3) the near view's points in the camera's optical frame [m]."""
        i = self.intrinsics
        u = np.linspace(0.0, i.width - 1.0, _NEAR_RAYS[0])
        v = np.linspace(0.0, i.height - 1.0, _NEAR_RAYS[1])
        z = np.arange(NEAR_FROM, self.min_range + 1e-9, _NEAR_DEPTH_STEP)
        uu, vv, zz = np.meshgrid(u, v, z, indexing="ij")
        return np.stack([(uu - i.cx) / i.fx * zz, (vv - i.cy) / i.fy * zz, zz], -1).reshape(-1, 3)


class Verdict(NamedTuple):
    """The outcome of a safety check.

    Attributes:
        ok: whether the trajectory may be sent.
        reason: "" when ok; else one line naming the first broken rule with its numbers.
        checked: interpolated samples checked (0 when refused before sampling).
    """

    ok: bool
    reason: str
    checked: int


class _Samples(NamedTuple):
    """A trajectory as checked: waypoints ``t`` (K,) [s], ``q`` (K, n) [rad], and its dense samples
    ``ts`` (M,) [s], ``qs`` (M, n) [rad] (:func:`~.motion.dense_samples`)."""

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    ts: NDArray[np.float64]
    qs: NDArray[np.float64]


def _shape_problem(trajectory: Trajectory, n: int) -> str:
    t = np.asarray(trajectory.t_s)
    q = np.asarray(trajectory.q)
    if t.ndim != 1 or len(t) < 2:
        return f"t_s must be (K,) times with K ≥ 2, got shape {t.shape}"
    if q.shape != (len(t), n):
        return f"q must be ({len(t)}, {n}) joint angles for {len(t)} times, got shape {q.shape}"
    if not np.issubdtype(t.dtype, np.number) or not np.issubdtype(q.dtype, np.number):
        return "t_s and q must be numbers"
    if not np.all(np.isfinite(t)):
        return f"t_s is not finite at point {int(np.flatnonzero(~np.isfinite(t))[0])}"
    bad = ~np.all(np.isfinite(q), axis=1)
    if np.any(bad):
        return f"q is not finite at point {int(np.flatnonzero(bad)[0])}"
    if abs(float(t[0])) > _T0_TOLERANCE:
        return f"t_s must start at 0, got {float(t[0]):.6g} s"
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0])
        return f"t_s must strictly increase; t[{k + 1}] = {t[k + 1]:.6g} s follows t[{k}] = {t[k]:.6g} s"
    for i, sphere in enumerate(trajectory.allowed):
        try:
            centre, radius = np.asarray(sphere[0], dtype=float), float(sphere[1])
        except (TypeError, ValueError, IndexError):
            return f"allowed sphere {i} must be (centre (3,) [m], radius [m]), got {sphere!r}"
        if (
            centre.shape != (3,)
            or not np.all(np.isfinite(centre))
            or not (checks.is_number(radius) and radius >= 0)
        ):
            return f"allowed sphere {i} must be (centre (3,) [m], radius ≥ 0 [m]), got {sphere!r}"
    return ""


# Carved checkers by map checker, then by the allowed spheres; weak so a dropped map is freed.
_CARVED: weakref.WeakKeyDictionary[CollisionChecker, dict[tuple, CollisionChecker]] = (
    weakref.WeakKeyDictionary()
)


def _carved(
    robot: RobotModel, checker: CollisionChecker, allowed: tuple[tuple[ArrayLike, float], ...]
) -> CollisionChecker:
    key = tuple((tuple(float(x) for x in np.asarray(c, dtype=float).ravel()), float(r)) for c, r in allowed)
    cache = _CARVED.setdefault(checker, {})
    carved = cache.get(key)
    if carved is None:
        carved = CollisionChecker(
            robot, checker.geometry, checker.obstacles.carved(allowed), padding=checker.padding
        )
        if len(cache) >= _CARVED_KEEP:
            cache.pop(next(iter(cache)))
        cache[key] = carved
    return carved


def _require_frames(robot: RobotModel, gripper: Gripper) -> str:
    """The camera frame; SafetyError when the robot lacks it or the gripper's tool frame."""
    if robot.camera_frame is None:
        raise SafetyError(
            f"the safety check needs robot {robot.name}'s camera frame; mount one with with_camera()"
        )
    if not robot.has_frame(gripper.tcp_frame):
        raise SafetyError(
            f"robot {robot.name} has no tool frame {gripper.tcp_frame!r} (gripper {gripper.robot})"
        )
    return robot.camera_frame


def check_trajectory(
    trajectory: Trajectory,
    robot: RobotModel,
    gripper: Gripper,
    q_now: ArrayLike,
    *,
    options: SafetyOptions | None = None,
    table: Plane | None = None,
    checker: CollisionChecker | None = None,
    near: NearView | None = None,
) -> Verdict:
    """Whether ``trajectory`` is safe to send from joints ``q_now`` (n,) [rad] (module docstring).

    Args:
        trajectory: the timed joint trajectory.
        robot: the arm, with its camera frame.
        gripper: its gripper (the tool point is ``gripper.tcp_frame``).
        q_now: the current joints (n,) [rad].
        options: the limits; default :class:`SafetyOptions`.
        table: the table plane; None skips the clearance check.
        checker: the map's obstacles; None skips the collision check.
        near: where the map saw surfaces, for the near-view check; None skips it.

    Returns:
        The verdict: ok, or the first broken rule.

    Raises:
        SafetyError: a robot without camera or tool frame, ``q_now`` not n finite angles, or a
            checker built for other joints.
    """
    opts = options if options is not None else SafetyOptions()
    camera = _require_frames(robot, gripper)
    n = robot.n_joints
    now = np.asarray(q_now, dtype=float)
    if now.shape != (n,) or not np.all(np.isfinite(now)):
        raise SafetyError(
            f"the current joints must be {n} finite angles [rad], got {np.asarray(q_now).tolist()}"
        )
    if checker is not None and checker.robot.joint_names != robot.joint_names:
        raise SafetyError("the collision checker was built for another robot's joints")

    # 1. shape
    problem = _shape_problem(trajectory, n)
    if problem:
        return Verdict(False, problem, 0)
    t = np.asarray(trajectory.t_s, dtype=float)
    q = np.asarray(trajectory.q, dtype=float)
    # 2. start
    problem = _start_problem(robot, q[0], now, opts.start_tolerance)
    if problem:
        return Verdict(False, problem, 0)
    # 3. motion on dense samples, then 4. the map
    samples = _Samples(t, q, *dense_samples(t, q, opts.resolution))
    problem = (
        _limit_problem(robot, samples)
        or _motion_problem(trajectory.kind, robot, gripper, camera, samples, opts, table)
        or _map_problem(trajectory, robot, samples, opts.resolution, checker)
        or (
            _near_problem(robot, samples, opts, near)
            if near is not None and trajectory.kind == "explore"
            else ""
        )
    )
    return Verdict(not problem, problem, len(samples.ts))


def _start_problem(
    robot: RobotModel, q0: NDArray[np.float64], now: NDArray[np.float64], tolerance: float
) -> str:
    gap = np.abs(q0 - now)
    j = int(np.argmax(gap))
    if gap[j] > tolerance:
        return (
            f"first point is {gap[j]:.3g} rad from the current joints ({robot.joint_names[j]}; "
            f"tolerance {tolerance:g})"
        )
    return ""


def _limit_problem(robot: RobotModel, samples: _Samples) -> str:
    """Joint positions on the dense samples, velocities per waypoint segment."""
    t, q, ts, qs = samples
    names, limits = robot.joint_names, robot.limits
    outside = (qs < limits.lower) | (qs > limits.upper)
    if np.any(outside):
        i, j = np.argwhere(outside)[0]
        return (
            f"{names[j]} at {qs[i, j]:.3f} rad at t={ts[i]:.2f} s is outside "
            f"[{limits.lower[j]:.3f}, {limits.upper[j]:.3f}]"
        )
    velocity = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
    bounded = (limits.velocity > 0) & np.isfinite(limits.velocity)
    # A trajectory timed exactly to the limit must not fail by rounding.
    fast = (velocity > limits.velocity * (1 + 1e-9)) & bounded
    if np.any(fast):
        k, j = np.argwhere(fast)[0]
        return f"{names[j]} at {velocity[k, j]:.2f} rad/s at t={t[k]:.2f} s (limit {limits.velocity[j]:.2f} rad/s)"
    return ""


def _motion_problem(
    kind: str,
    robot: RobotModel,
    gripper: Gripper,
    camera: str,
    samples: _Samples,
    opts: SafetyOptions,
    table: Plane | None,
) -> str:
    """The camera's (exploring) or tool's (otherwise) speed, and both frames' height above the table."""
    ts, qs = samples.ts, samples.qs
    explore = kind == "explore"
    speed_frame = camera if explore else gripper.tcp_frame
    paths = {speed_frame: FramePath(robot, speed_frame, qs)}
    dt = np.diff(ts)
    limit = opts.camera_speed if explore else opts.tool_speed
    speed, where = paths[speed_frame].top_speed(dt)
    over = np.flatnonzero(speed > limit * opts.speed_margin)
    if len(over):
        i = int(over[0])
        label = "camera" if explore else gripper.tcp_frame
        return (
            f"{label} at {100 * speed[i]:.1f} cm/s at t={ts[i] + where[i] * dt[i]:.2f} s "
            f"(limit {100 * limit:.1f} cm/s)"
        )
    if table is None:
        return ""
    for frame, label in ((camera, "camera"), (gripper.tcp_frame, gripper.tcp_frame)):
        if frame not in paths:
            paths[frame] = FramePath(robot, frame, qs)
        height, where = paths[frame].lowest(table)
        low = np.flatnonzero(height < opts.table_clearance)
        if len(low):
            i = int(low[0])
            return (
                f"{label} {100 * height[i]:.1f} cm above the table at t={ts[i] + where[i] * dt[i]:.2f} s "
                f"(least {100 * opts.table_clearance:.1f} cm)"
            )
    return ""


def _map_problem(
    trajectory: Trajectory,
    robot: RobotModel,
    samples: _Samples,
    resolution: float,
    checker: CollisionChecker | None,
) -> str:
    """Allowed spheres only where they may be, and no contact with the (carved) obstacles (checked
    on the waypoints, as :func:`~occlugrasp_cli.grasping.collision.trajectory_contacts` samples them)."""
    t, q = samples.t, samples.q
    if trajectory.allowed and trajectory.kind not in NEIGHBOURHOOD_KINDS:
        return (
            f"only an approach or its retreat may enter the target's neighbourhood; this {trajectory.kind} has "
            f"{len(trajectory.allowed)} allowed sphere(s)"
        )
    if checker is None:
        return ""
    use = _carved(robot, checker, trajectory.allowed) if trajectory.allowed else checker
    contacts = trajectory_contacts(use, q, resolution, limit=1)
    if not contacts:
        return ""
    c = contacts[0]
    when = t[c.segment] + c.s * (t[c.segment + 1] - t[c.segment])
    return f"{c.what} at t={when:.2f} s"


def _near_problem(robot: RobotModel, samples: _Samples, opts: SafetyOptions, near: NearView) -> str:
    """Rule 5 at camera poses ``near_step`` apart along the samples (the first and last included)."""
    ts, qs = samples.ts, samples.qs
    T = robot.T_world_camera(qs)
    keep, last = [], None
    for k, p in enumerate(T[:, :3, 3]):
        if last is None or np.linalg.norm(p - last) >= opts.near_step or k == len(T) - 1:
            keep.append(k)
            last = p
    local = near.points
    shares = [float(np.mean(near.blocked(local @ T[k, :3, :3].T + T[k, :3, 3]))) for k in keep]
    # A camera already too close (the map grew around it, or a grasp left it there) may move, but
    # not into more of it: the limit is what it has where it starts, if that is more.
    most = max(opts.near_blocked, shares[0])
    for k, share in zip(keep[1:], shares[1:], strict=True):
        if share > most:
            return (
                f"the camera would come within its {100 * near.min_range:.0f} cm minimum range of seen "
                f"surfaces ({100 * share:.0f} % of its near view on or behind them at t={ts[k]:.2f} s, "
                f"most {100 * most:.0f} %)"
            )
    return ""


class Guard:
    """Every trajectory a loop sends goes through here: check, and only then ``link.execute``.

    Args:
        link: the robot link trajectories go to.
        robot: the arm with its camera frame.
        gripper: its gripper.
        options: the limits; default :class:`SafetyOptions`.

    Attributes:
        refused: every refused trajectory with its verdict, oldest first, for the run's record.
        table: the table plane of the current world (None: no clearance check).
        checker: the current map's obstacles (None: no map check).
        near: where the current map saw surfaces (None: no near-view check).
    """

    def __init__(
        self, link: RobotLink, robot: RobotModel, gripper: Gripper, options: SafetyOptions | None = None
    ) -> None:
        _require_frames(robot, gripper)
        self.link = link
        self.robot = robot
        self.gripper = gripper
        self.options = options if options is not None else SafetyOptions()
        self.table: Plane | None = None
        self.checker: CollisionChecker | None = None
        self.near: NearView | None = None
        self.refused: list[tuple[Trajectory, Verdict]] = []

    def set_world(
        self, table: Plane | None, checker: CollisionChecker | None, near: NearView | None = None
    ) -> None:
        """The table, the current map's obstacles as a checker, and where the map saw surfaces
        (None: no such check)."""
        self.table = table
        self.checker = checker
        self.near = near

    def check(self, trajectory: Trajectory, q_now: ArrayLike) -> Verdict:
        """:func:`check_trajectory` against the current world, from joints ``q_now`` (n,) [rad]."""
        return check_trajectory(
            trajectory,
            self.robot,
            self.gripper,
            q_now,
            options=self.options,
            table=self.table,
            checker=self.checker,
            near=self.near,
        )

    def execute(self, trajectory: Trajectory, q_now: ArrayLike) -> Verdict:
        """Check, and start the trajectory on the link only if it passed; a refusal is recorded in
        :attr:`refused` and never sent. Returns the verdict."""
        verdict = self.check(trajectory, q_now)
        if verdict.ok:
            self.link.execute(trajectory)
        else:
            self.refused.append((trajectory, verdict))
        return verdict
