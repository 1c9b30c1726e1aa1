"""Inverse kinematics: damped least squares on pinocchio's frame Jacobian, with random restarts.

:func:`solve_ik` finds joint angles that put one frame of the arm (a link, or the camera frame
added by :meth:`RobotModel.with_camera`) at a target pose. Three tasks:

- full pose (6-D): the error is the SE(3) log of ``T_frame⁻¹ · T_target`` in the frame's own
  axes (LOCAL), its Jacobian ``Jlog6 · J_local``;
- ``position_only`` (3-D): the world-frame position difference, Jacobian ``R · J_local[:3]``
  (the LOCAL_WORLD_ALIGNED linear rows);
- ``axis_only`` (5-D): the position as above plus the rotation taking the frame's z axis onto the
  target's z axis, expressed in the frame's own x and y axes (the LOCAL angular rows 0 and 1);
  rotation about z (roll) is free.

Each attempt runs Levenberg–Marquardt: a step ``dq = Aᵀ (A Aᵀ + λ I)⁻¹ e`` is taken (no joint
moves more than 0.6 rad; joints pressed against a limit are held still and the step solved again
without them), the joints are clamped ``margin`` inside their limits, and the step is kept only
if the squared error went down (then λ shrinks by 0.3, down to ``damping / 1000``); otherwise λ
grows tenfold and the step is tried again. An attempt ends when it meets the tolerances, after
``max_iterations`` tried steps, or when it is stuck (λ above 1e8, or ten kept steps in a row that
each lowered the squared error by less than 1 %).

The first attempt starts at ``q0``; each restart draws ``seed_candidates`` uniform random
configurations inside the limits from ``rng`` and starts from the one whose frame is nearest the
target. The first attempt that converges is returned, otherwise the best one; a failure is a
result with ``found=False``, not an exception.

:func:`look_at` (re-exported from :mod:`occlugrasp_cli.robot.camera_pose`) builds a ROS optical
camera pose looking from a point at another one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli import checks
from occlugrasp_cli.errors import InternalError, RobotError
from occlugrasp_cli.geometry import METRES_PER_RADIAN
from occlugrasp_cli.robot.camera_pose import look_at
from occlugrasp_cli.robot.model import RobotModel

__all__ = ["IKOptions", "IKResult", "look_at", "solve_ik"]

# Damping bounds of one attempt: past _MAX_DAMPING no step lowers the error (a local minimum, or
# the joints pressed against their limits) and the attempt gives up.
_MAX_DAMPING = 1e8
_DAMPING_DOWN = 0.3
_DAMPING_UP = 10.0
# After kept steps λ may shrink to IKOptions.damping times this (Gauss–Newton near singularities).
_MIN_DAMPING_FACTOR = 1e-3
# An attempt also gives up after _SLOW_STEPS accepted steps in a row that each lowered the squared
# error by less than _SLOW_DECREASE (a fraction): crawling along a joint limit, not converging.
_SLOW_STEPS = 10
_SLOW_DECREASE = 0.01
# Largest change of any joint in one step [rad]; longer steps are scaled down (same direction).
_MAX_STEP = 0.6
# Frame types in the order a name is resolved when frames share it (as RobotModel does).
_FRAME_TYPES = (
    pin.FrameType.OP_FRAME,
    pin.FrameType.BODY,
    pin.FrameType.JOINT,
    pin.FrameType.FIXED_JOINT,
    pin.FrameType.SENSOR,
)


@dataclass(frozen=True)
class IKOptions:
    """Settings of :func:`solve_ik`.

    Attributes:
        position_tolerance: largest position error of a solution [m].
        rotation_tolerance: largest rotation error of a solution [rad] (the angle between the z
            axes with ``axis_only``; unused with ``position_only``).
        max_iterations: most iterations of one attempt; every tried step counts, kept or not.
        damping: initial damping λ of the least-squares step (``A Aᵀ + λ I``, in the task's
            squared units [m²] and [rad²]); it adapts during an attempt, down to damping / 1000.
        restarts: attempts from random configurations after the first one from ``q0``.
        position_only: reach the target position; ignore the orientation (3-D task).
        axis_only: reach the position and point the frame's z axis along the target's z axis;
            rotation about that axis is free (a camera that must look at a point).
        margin: distance kept from every finite joint limit [rad].
        seed_candidates: uniform random configurations drawn for each restart; the one whose
            frame is nearest the target (position, plus 0.2 m per radian of orientation error)
            starts the attempt. 1 gives plain uniform restarts.
    """

    position_tolerance: float = 1e-4
    rotation_tolerance: float = 1e-3
    max_iterations: int = 200
    damping: float = 1e-3
    restarts: int = 8
    position_only: bool = False
    axis_only: bool = False
    margin: float = 1e-4
    seed_candidates: int = 32

    def __post_init__(self) -> None:
        for name in ("position_tolerance", "rotation_tolerance", "damping"):
            checks.number(getattr(self, name), f"IK option {name}", RobotError, gt=0)
        for name, low in (("max_iterations", 1), ("restarts", 0), ("seed_candidates", 1)):
            checks.integer(getattr(self, name), f"IK option {name}", RobotError, ge=low)
        checks.number(self.margin, "IK option margin", RobotError, ge=0, unit="rad")
        if self.position_only and self.axis_only:
            raise RobotError("IK options position_only and axis_only exclude each other; choose at most one")

    @property
    def mode(self) -> str:
        """The task: "pose" (6-D), "position" (3-D) or "axis" (position + z axis, 5-D)."""
        if self.position_only:
            return "position"
        return "axis" if self.axis_only else "pose"


_DEFAULT_OPTIONS = IKOptions()


@dataclass(frozen=True, eq=False)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        found: whether ``q`` meets both tolerances.
        q: (n,) joint angles [rad] of the best attempt, inside the limits (by at least the margin;
            continuous joints in [-π, π)); read-only. Given even when ``found`` is False.
        position_error: distance between the frame at ``q`` and the target position [m].
        rotation_error: angle between the frame's and the target's orientation [rad]; the angle
            between their z axes with ``axis_only``; 0 with ``position_only``.
        iterations: iterations of all attempts together.
        status: one line for people. Starts with "converged" when found, e.g. "converged after
            14 iterations (start 1 of 9: q0)"; otherwise "no solution within 9 starts (best:
            3.2 cm, 4.1 deg; ...)" with why the best attempt stopped, and a note when the target
            is provably out of the arm's reach.
    """

    found: bool
    q: NDArray[np.float64]
    position_error: float
    rotation_error: float
    iterations: int
    status: str


@dataclass
class _Attempt:
    q: NDArray[np.float64]
    position_error: float
    rotation_error: float
    iterations: int
    converged: bool
    reason: str  # why it stopped when not converged


class _Solver:
    """One IK problem: robot, frame, target and options, evaluated at joint angles."""

    def __init__(
        self, robot: RobotModel, frame: str, frame_id: int, T_target: NDArray[np.float64], options: IKOptions
    ):
        self.robot = robot
        self.frame = frame
        self.n = robot.n_joints
        self.model = robot.pin_model
        self.data = self.model.createData()  # own scratch space: solve_ik may run in threads
        self.frame_id = frame_id
        self.options = options
        self.mode = options.mode
        self.p_target = T_target[:3, 3].copy()
        self.R_target = T_target[:3, :3].copy()
        self.z_target = self.R_target[:, 2].copy()
        self.M_target = pin.SE3(self.R_target, self.p_target)
        self.continuous = robot.limits.continuous
        self.has_continuous = bool(self.continuous.any())
        self.min_damping = options.damping * _MIN_DAMPING_FACTOR
        # What clamp() keeps q within [rad]: the limits less the margin (the middle of a joint
        # range narrower than two margins, as JointLimits.clip does); ±inf for continuous joints.
        lower, upper = robot.limits.lower, robot.limits.upper
        middle = 0.5 * (np.where(self.continuous, 0.0, lower) + np.where(self.continuous, 0.0, upper))
        self.low = np.minimum(lower + options.margin, middle)
        self.high = np.maximum(upper - options.margin, middle)
        # Where restarts are drawn [rad]: the same, continuous joints in [-π, π].
        self.sample_low = np.where(self.continuous, -np.pi, self.low)
        self.sample_high = np.where(self.continuous, np.pi, self.high)
        self.eye = np.eye({"pose": 6, "position": 3, "axis": 5}[self.mode])

    def clamp(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Angles (n,) [rad] clamped margin inside the limits, continuous joints wrapped to [-π, π)."""
        out = np.clip(q, self.low, self.high)
        if self.has_continuous:
            out[self.continuous] = np.remainder(out[self.continuous] + np.pi, 2 * np.pi) - np.pi
        return out

    def evaluate(
        self, q: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
        """Task error e (k,), its Jacobian A (k, n) (de = A dq, sign included), position error [m]
        and rotation error [rad] at joint angles q (n,) [rad]."""
        model, data, fid = self.model, self.data, self.frame_id
        pin.computeJointJacobians(model, data, self.robot.to_pin_q(q))
        pin.updateFramePlacement(model, data, fid)
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL)  # (6, n); nv == n: one column per angle
        placement = data.oMf[fid]
        R = placement.rotation.copy()
        dp = self.p_target - placement.translation
        position_error = float(np.linalg.norm(dp))
        if self.mode == "position":
            return dp, R @ J[:3], position_error, 0.0
        if self.mode == "pose":
            M_frame_target = pin.SE3(R, placement.translation.copy()).actInv(self.M_target)
            e = pin.log6(M_frame_target).vector
            A = pin.Jlog6(M_frame_target.inverse()) @ J
            rotation_error = float(np.linalg.norm(pin.log3(M_frame_target.rotation)))
            return e, A, position_error, rotation_error
        # axis: the rotation w (world) taking the frame's z onto the target's z, in local x, y.
        z = R[:, 2]
        cross = np.cross(z, self.z_target)
        sin = float(np.linalg.norm(cross))
        cos = float(np.dot(z, self.z_target))
        angle = math.atan2(sin, cos)
        # Parallel (angle 0) or opposite (angle π) z axes: turn about any perpendicular axis.
        w = cross * (angle / sin) if sin > 1e-12 else R[:, 0] * angle
        e = np.empty(5)
        e[:3] = dp
        e[3:] = (R.T @ w)[:2]
        A = np.empty((5, J.shape[1]))
        A[:3] = R @ J[:3]
        A[3:] = J[3:5]
        return e, A, position_error, angle

    def converged(self, position_error: float, rotation_error: float) -> bool:
        return (
            position_error <= self.options.position_tolerance
            and rotation_error <= self.options.rotation_tolerance
        )

    def attempt(self, q_start: NDArray[np.float64]) -> _Attempt:
        """Levenberg–Marquardt from q_start (n,) [rad]; at most max_iterations tried steps."""
        options = self.options
        q = self.clamp(q_start)
        e, A, position_error, rotation_error = self.evaluate(q)
        cost = float(e @ e)
        damping = options.damping
        iterations = 0
        slow = 0  # accepted steps in a row that hardly lowered the error
        while not self.converged(position_error, rotation_error):
            if iterations >= options.max_iterations:
                return _Attempt(q, position_error, rotation_error, iterations, False, "max iterations")
            if damping > _MAX_DAMPING or slow >= _SLOW_STEPS:
                reason = "stuck in a local minimum or at joint limits"
                return _Attempt(q, position_error, rotation_error, iterations, False, reason)
            iterations += 1
            step = self.step(q, e, A, damping)
            longest = float(np.max(np.abs(step)))
            if longest > _MAX_STEP:
                step *= _MAX_STEP / longest
            q_new = self.clamp(q + step)
            e_new, A_new, position_new, rotation_new = self.evaluate(q_new)
            cost_new = float(e_new @ e_new)
            if cost_new < cost:
                slow = slow + 1 if cost_new > (1.0 - _SLOW_DECREASE) * cost else 0
                q, e, A, cost = q_new, e_new, A_new, cost_new
                position_error, rotation_error = position_new, rotation_new
                damping = max(damping * _DAMPING_DOWN, self.min_damping)
            else:
                damping *= _DAMPING_UP
        return _Attempt(q, position_error, rotation_error, iterations, True, "")

    def step(
        self, q: NDArray[np.float64], e: NDArray[np.float64], A: NDArray[np.float64], damping: float
    ) -> NDArray[np.float64]:
        """Damped least-squares step (n,) [rad] at q (n,) for error e (k,) and Jacobian A (k, n).

        Joints at a limit that the step would push further out are held still (their Jacobian
        columns dropped) and the step is solved again, so the other joints make up for them.
        """
        at_low = q <= self.low + 1e-12
        at_high = q >= self.high - 1e-12
        step = A.T @ np.linalg.solve(A @ A.T + damping * self.eye, e)
        if not (at_low.any() or at_high.any()):
            return step
        free = np.ones(len(q), dtype=bool)
        for _ in range(len(q)):
            blocked = free & ((at_low & (step < 0)) | (at_high & (step > 0)))
            if not blocked.any():
                break
            free &= ~blocked
            A_free = A * free
            step = A_free.T @ np.linalg.solve(A_free @ A_free.T + damping * self.eye, e)
        return step

    def seed(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """Start (n,) [rad] of a restart: of ``seed_candidates`` uniform draws inside the limits
        (less the margin; continuous joints in ±π), the one whose frame is nearest the target."""
        candidates = rng.uniform(self.sample_low, self.sample_high, (self.options.seed_candidates, self.n))
        if len(candidates) == 1:
            return candidates[0]
        T = self.robot.T_world_frame(candidates, self.frame)
        score = np.linalg.norm(T[:, :3, 3] - self.p_target, axis=1)
        if self.mode == "pose":
            cos = 0.5 * (np.einsum("nij,ij->n", T[:, :3, :3], self.R_target) - 1.0)
            score += METRES_PER_RADIAN * np.arccos(np.clip(cos, -1.0, 1.0))
        elif self.mode == "axis":
            cos = T[:, :3, 2] @ self.z_target
            score += METRES_PER_RADIAN * np.arccos(np.clip(cos, -1.0, 1.0))
        return candidates[int(np.argmin(score))]


def _frame_id(robot: RobotModel, frame: str) -> int:
    """Pinocchio frame id of ``frame`` (camera frame first, then links, then joints)."""
    model = robot.pin_model
    for frame_type in _FRAME_TYPES:
        if model.existFrame(frame, frame_type):
            return int(model.getFrameId(frame, frame_type))
    raise InternalError(f"frame {frame!r} is known to the robot but not to its pinocchio model")


def _reach(robot: RobotModel, frame_id: int) -> tuple[str, NDArray[np.float64], float]:
    """The first arm joint moving ``frame_id``, its (fixed) origin in the world [m], and an upper
    bound on the distance from that origin to the frame [m] (the sum of the link offsets)."""
    model = robot.pin_model
    chain = []
    joint = int(model.frames[frame_id].parentJoint)
    while joint > 0:
        chain.append(joint)
        joint = int(model.parents[joint])
    chain.reverse()
    first = chain[0]  # the frame moves with the arm (solve_ik checked), so the chain isn't empty
    origin = model.jointPlacements[first].translation.copy()  # its parent is the world
    reach = sum(float(np.linalg.norm(model.jointPlacements[j].translation)) for j in chain[1:])
    reach += float(np.linalg.norm(model.frames[frame_id].placement.translation))
    return str(model.names[first]), origin, reach


def _checked_target(T: ArrayLike) -> NDArray[np.float64]:
    """The target as a new (4, 4) float array; RobotError unless it is a finite rigid transform."""
    matrix = np.array(T, dtype=float)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise RobotError(f"IK target must be a finite 4x4 transform, got shape {matrix.shape}")
    R = matrix[:3, :3]
    deviation = float(np.abs(R.T @ R - np.eye(3)).max())
    last_row_ok = float(np.abs(matrix[3] - (0.0, 0.0, 0.0, 1.0)).max()) <= 1e-9
    if deviation > 1e-6 or not last_row_ok or np.linalg.det(R) < 0:
        raise RobotError("IK target is not a rigid transform (a rotation, last row 0 0 0 1)")
    if deviation > 1e-12:  # re-orthonormalize so pinocchio's log gets an exact rotation
        U, _, Vt = np.linalg.svd(R)
        matrix[:3, :3] = U @ Vt
    matrix[3] = (0.0, 0.0, 0.0, 1.0)
    return matrix


def _length(metres: float) -> str:
    if metres >= 1.0:
        return f"{metres:.2f} m"
    if metres >= 0.01:
        return f"{100 * metres:.1f} cm"
    return f"{1000 * metres:.2g} mm"


def _angle(radians: float) -> str:
    degrees = math.degrees(radians)
    return f"{degrees:.1f} deg" if degrees >= 0.1 else f"{degrees:.2g} deg"


def solve_ik(
    robot: RobotModel,
    frame: str,
    T_world_target: ArrayLike,
    q0: ArrayLike,
    *,
    options: IKOptions = _DEFAULT_OPTIONS,
    rng: np.random.Generator | None = None,
) -> IKResult:
    """Joint angles that put ``frame`` at ``T_world_target``.

    Args:
        robot: the arm.
        frame: a link on the arm (or after its tip, e.g. a hand), or the camera frame.
        T_world_target: (4, 4) target pose of the frame in the world [m]; with ``position_only``
            only its translation matters, with ``axis_only`` its translation and z axis.
        q0: (n,) joint angles to start from [rad]; clamped into the limits first.
        options: tolerances, iterations, restarts and the task; default ``IKOptions()``.
        rng: source of the restart configurations; default ``np.random.default_rng(0)``, so the
            same call gives the same answer.

    Returns:
        The first attempt that converged, or the best one (least position error plus
        ``position_tolerance / rotation_tolerance`` times the rotation error).

    Raises:
        RobotError: unknown frame, a frame the arm joints don't move, q0 of the wrong shape or not
            finite, or a target that is not a finite rigid transform.
    """
    q_start, T_target, frame_id = _checked_problem(robot, frame, q0, T_world_target)
    solver = _Solver(robot, frame, frame_id, T_target, options)
    scale = options.position_tolerance / options.rotation_tolerance  # [m/rad]
    starts = options.restarts + 1
    best: _Attempt | None = None
    iterations = 0
    for k in range(starts):
        if k == 0:
            attempt = solver.attempt(q_start)
        else:
            if rng is None:  # made only when needed: building a generator costs as much as a solve
                rng = np.random.default_rng(0)
            attempt = solver.attempt(solver.seed(rng))
        iterations += attempt.iterations
        if attempt.converged:
            where = "q0" if k == 0 else "random"
            status = f"converged after {iterations} iterations (start {k + 1} of {starts}: {where})"
            return _result(attempt, iterations, status)
        score = attempt.position_error + scale * attempt.rotation_error
        if best is None or score < best.position_error + scale * best.rotation_error:
            best = attempt
    assert best is not None
    return _result(best, iterations, _failure(robot, frame, frame_id, T_target, options, best))


def _checked_problem(
    robot: RobotModel, frame: str, q0: ArrayLike, T_world_target: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """The start (n,) [rad], the checked target (4, 4) and the frame's pinocchio id; RobotError
    for a bad one (see :func:`solve_ik`)."""
    n = robot.n_joints
    q_start = np.asarray(q0, dtype=float)
    if q_start.shape != (n,) or not np.all(np.isfinite(q_start)):
        raise RobotError(f"IK q0 must be {n} finite joint angles [rad], got shape {q_start.shape}")
    if not robot.has_frame(frame):
        robot.T_world_frame(q_start, frame)  # raises the robot's "unknown frame" error
        raise RobotError(f"unknown frame {frame!r}")  # pragma: no cover - the line above raises
    T_target = _checked_target(T_world_target)
    if robot.pin_model.nv != n:  # pragma: no cover - RobotModel keeps revolute/continuous joints only
        raise InternalError(f"pinocchio model has {robot.pin_model.nv} velocities for {n} joints")
    frame_id = _frame_id(robot, frame)
    if robot.pin_model.frames[frame_id].parentJoint == 0:
        raise RobotError(f"frame {frame!r} does not move with the arm joints; IK needs a frame on the arm")
    return q_start, T_target, frame_id


def _failure(
    robot: RobotModel,
    frame: str,
    frame_id: int,
    T_target: NDArray[np.float64],
    options: IKOptions,
    best: _Attempt,
) -> str:
    """The status line of a failed solve: the best errors, why it stopped, and whether the target
    is provably out of reach."""
    starts = options.restarts + 1
    errors = _length(best.position_error)
    if options.mode != "position":
        errors += f", {_angle(best.rotation_error)}"
    status = f"no solution within {starts} start{'s' if starts > 1 else ''} (best: {errors}; {best.reason})"
    first_joint, origin, reach = _reach(robot, frame_id)
    distance = float(np.linalg.norm(T_target[:3, 3] - origin))
    if distance > reach + options.position_tolerance:
        status += (
            f": the target is {_length(distance)} from {first_joint}, beyond the arm's reach of "
            f"at most {_length(reach)} to {frame}"
        )
    return status


def _result(attempt: _Attempt, iterations: int, status: str) -> IKResult:
    """The result of ``attempt`` (its q frozen), after ``iterations`` of all attempts."""
    return IKResult(
        found=attempt.converged,
        q=_frozen(attempt.q),
        position_error=attempt.position_error,
        rotation_error=attempt.rotation_error,
        iterations=iterations,
        status=status,
    )


def _frozen(q: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(q, dtype=float)
    out.setflags(write=False)
    return out
