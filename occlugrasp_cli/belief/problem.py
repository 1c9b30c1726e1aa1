"""The exploration problem: dynamics, limits, belief rollout and cost, vectorized over trajectories.

A trajectory is T joint-space controls U = (u₀ … u_{T−1}) applied from the start joints x₀:
x_{t+1} = x_t + u_t (paper Sec. IV-B; the joint state is known exactly). Its cost is

    c(U) = α_u Σₜ ‖uₜ‖² + β Σₜ Σₘ tr(Σᵐ_{t+1}) + w·(clearance penalties)

with Σᵐ propagated by the gated EKF (:mod:`.ekf`, information form) and δ from
:mod:`.visibility` at a given sigmoid slope α. One evaluator, :meth:`ExplorationProblem.cost`,
takes a whole batch U (N, T, n) and returns (N,) costs; the sampling planner calls it once for
all its samples and the SQP calls it once per finite-difference gradient (2·T·n perturbed copies,
:meth:`ExplorationProblem.cost_and_gradient`).

Time step and limits (the paper's exploration speed is 5 cm/s):

- one step lasts ``step_duration`` = 2 s, so the camera may travel ``camera_speed ·
  step_duration`` = 10 cm per step (50 cm over T = 5). This is a hard constraint on the camera
  centre's displacement ‖p(x_{t+1}) − p(x_t)‖, enforced by :meth:`ExplorationProblem.project`.
- per-step control box |u_j| ≤ f·v_j·Δt: a share f (``velocity_fraction``, 10 %) of the arm's
  URDF velocity limit v_j over one step (Panda: 0.435 rad per step for joints 1–4). Exploring at
  5 cm/s is slow; the box keeps joints from whirling while the camera centre stays put (the
  camera-step constraint does not see rotations about the camera centre). A box from the lever
  arm of each joint alone (10 cm / ‖∂p/∂q_j‖) was tried and dropped: coordinated motions, such
  as raising the camera while keeping it pointed at a region, need single joints to turn more
  than that while the camera still moves less than its step.
- joint limits ``joint_margin`` inside the URDF limits (the original clamped 1e-4 inside).
- the camera centre stays ``table_clearance`` above the table plane and ``box_clearance``
  outside every occluder box (hard constraints, checked by :meth:`ExplorationProblem.violation`);
  the cost carries a smooth penalty w·max(0, clearance + buffer − distance)² that starts
  ``clearance_buffer`` before the constraint, so an optimizer is pushed back before it gets there.

Σᴿ = 0, A = I and Q = 0 (static regions, known joints): see :mod:`.ekf`.

What the cost rewards: with the physical depth noise (σ ≈ 1–2 mm at 1 m) one clear view collapses
a region's covariance (trace 0.05 m² → ~1e-5 m²), so β Σₜ tr(Σᵐₜ₊₁) is close to β·tr(Σᵐ₀) times
the number of steps before the region is first seen — seeing early matters most, then seeing it
near the image centre and close. At a gentle slope α every pose "sees" a little (δ ≈ ½ gives
information δ²/σ² ≫ 1/tr Σ₀), so costs at small α are all small; costs are compared at the final
slope (``final_slope`` = 81 /m: a region counts as seen when sd + ρ ≲ 5 cm).

Occluders: by default (``occluders="boxes"``) every face of every occluder box hides what is
behind it, except that a box containing a region's mean hides it by its frontier face only (see
:meth:`Occluders.from_frontiers`). With the frontier faces alone (the paper's Π, option
``"frontiers"``) the optimizer learnt to look *under* a box's top face from the side — a view the
box's front blocks in reality: executed in the simulator, those kitchen plans saw 0 handle pixels
where the box model's plans saw 20 000–30 000.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.belief.camera import CameraModel, camera_poses
from occlugrasp_cli.belief.ekf import information_increment, trace_of_inverse
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.belief.visibility import (
    OCCLUDER_MODES,
    CentringTerm,
    Occluders,
    centring_term,
    shadow_signed_distance,
    smooth_max,
    visibility,
)
from occlugrasp_cli.frontiers import FrontierSet, OrientedBox, Plane
from occlugrasp_cli.robot import RobotModel

__all__ = ["FD_STEP", "BeliefOptions", "Evaluation", "ExplorationProblem", "central_difference"]

FD_STEP = 2.0**-14  # central-difference step [rad] (the original's)
_PROJECT_ITERATIONS = 6


def _number(value: object, what: str, *, positive: bool = False, allow_zero: bool = True) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and positive:
        ok = value > 0 or (allow_zero and value == 0)
    if not ok:
        bound = "> 0" if positive and not allow_zero else ">= 0" if positive else "finite"
        raise BeliefError(f"{what} must be a number {bound}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class BeliefOptions:
    """Weights, limits and model choices of the exploration cost.

    Attributes:
        control_weight: α_u on Σ‖uₜ‖² [1/rad²] (original: 1e-4).
        trace_weight: β on Σ tr(Σᵐₜ₊₁) [1/m²] (original: 100).
        step_duration: Δt of one control step [s].
        camera_speed: largest camera speed [m/s] (paper: 5 cm/s); the camera centre moves at
            most camera_speed·step_duration per step.
        velocity_fraction: share f of each joint's URDF velocity limit the plan may use; the
            control box is f·v_j·step_duration.
        joint_margin: distance kept inside each joint limit [rad].
        table_clearance: least height of the camera centre above the table plane [m].
        box_clearance: least distance of the camera centre outside each occluder box [m].
        clearance_buffer: the penalty starts this much before each clearance constraint [m].
        penalty_weight: w of the squared clearance penalties [1/m²].
        occluders: ``"boxes"`` (all faces of each occluder box) or ``"frontiers"`` (frontier
            faces only, the paper's Π); see :meth:`Occluders.from_frontiers`.
        centring: the ρ term.
        smoothing: width of the log-sum-exp that replaces every max in the signed distance [m]
            (see :mod:`.visibility`); 0 for the exact max-of-planes value.
        final_slope: α at which costs are reported and compared [1/m] (the last stage of the
            SQP's continuation 1, 3, 9, 27, 81).
    """

    control_weight: float = 1e-4
    trace_weight: float = 100.0
    step_duration: float = 2.0
    camera_speed: float = 0.05
    velocity_fraction: float = 0.1
    joint_margin: float = 1e-4
    table_clearance: float = 0.05
    box_clearance: float = 0.03
    clearance_buffer: float = 0.02
    penalty_weight: float = 1e4
    occluders: str = "boxes"
    centring: CentringTerm = field(default_factory=CentringTerm)
    smoothing: float = 0.01
    final_slope: float = 81.0

    def __post_init__(self) -> None:
        for name in (
            "control_weight",
            "trace_weight",
            "joint_margin",
            "clearance_buffer",
            "penalty_weight",
            "smoothing",
        ):
            _number(getattr(self, name), f"belief option {name}", positive=True)
        for name in ("step_duration", "camera_speed", "final_slope"):
            _number(getattr(self, name), f"belief option {name}", positive=True, allow_zero=False)
        for name in ("table_clearance", "box_clearance"):
            _number(getattr(self, name), f"belief option {name}")
        fraction = _number(self.velocity_fraction, "belief option velocity_fraction", positive=True)
        if not 0 < fraction <= 1:
            raise BeliefError(f"belief option velocity_fraction must be in (0, 1], got {fraction}")
        if self.occluders not in OCCLUDER_MODES:
            raise BeliefError(
                f"occluder mode {self.occluders!r} is unknown; valid: {', '.join(OCCLUDER_MODES)}"
            )
        if not isinstance(self.centring, CentringTerm):
            raise BeliefError("belief option centring must be a CentringTerm")

    @property
    def step_length(self) -> float:
        """Largest camera displacement per step [m]."""
        return self.camera_speed * self.step_duration


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Everything the cost of a batch of N trajectories is made of (T steps, M regions, n joints).

    Attributes:
        cost: (N,) total cost.
        control_cost: (N,) α_u Σ‖uₜ‖².
        trace_cost: (N,) β Σₜ Σₘ tr(Σᵐₜ₊₁).
        penalty: (N,) clearance penalties.
        joints: (N, T + 1, n) x₀ … x_T [rad].
        camera_poses: (N, T + 1, 4, 4) T_world_camera [m].
        trace: (N, T + 1, M) tr(Σᵐₜ) [m²], t = 0 … T.
        covariance: (N, T + 1, M, 3, 3) Σᵐₜ [m²].
        signed_distance: (N, T, M) sd_visible of each region mean at x₁ … x_T [m].
        rho: (N, T, M) centring term [m].
        visibility: (N, T, M) δ at the evaluation slope.
        violation: (N,) largest violation of any hard constraint (0 when feasible) [m or rad].
        slope: the α used [1/m].
    """

    cost: NDArray[np.float64]
    control_cost: NDArray[np.float64]
    trace_cost: NDArray[np.float64]
    penalty: NDArray[np.float64]
    joints: NDArray[np.float64]
    camera_poses: NDArray[np.float64]
    trace: NDArray[np.float64]
    covariance: NDArray[np.float64]
    signed_distance: NDArray[np.float64]
    rho: NDArray[np.float64]
    visibility: NDArray[np.float64]
    violation: NDArray[np.float64]
    slope: float


ROW_STEPS = 10_000  # sequences × steps evaluated at once: 2000 × 5, the sampler's measured chunk


def rows_per_chunk(horizon: int) -> int:
    """How many control sequences of ``horizon`` steps to evaluate in one batched call."""
    return max(1, ROW_STEPS // max(int(horizon), 1))


def central_difference(
    f: Callable[[NDArray[np.float64]], NDArray[np.float64]], x: ArrayLike, step: float = FD_STEP
) -> tuple[float, NDArray[np.float64]]:
    """f(x) and its central-difference gradient, with every evaluation in one batched call.

    Args:
        f: maps a batch (B, k) of points to their values (B,).
        x: (k,) the point.
        step: h; ∂f/∂xᵢ ≈ (f(x + h·eᵢ) − f(x − h·eᵢ)) / 2h (error O(h²)).

    Returns:
        (f(x), gradient (k,)); f is called once with the 2k + 1 rows x, x + h·eᵢ, x − h·eᵢ.
    """
    x0 = np.asarray(x, dtype=float).ravel()
    k = len(x0)
    batch = np.repeat(x0[None], 2 * k + 1, axis=0)
    idx = np.arange(k)
    batch[1 + idx, idx] += step
    batch[1 + k + idx, idx] -= step
    values = np.asarray(f(batch), dtype=float)
    return float(values[0]), (values[1 : 1 + k] - values[1 + k :]) / (2 * step)


def _box_signed_distance(
    points: NDArray[np.float64], boxes: tuple[NDArray[np.float64], ...]
) -> NDArray[np.float64]:
    """Exact signed distance (..., K) [m] of points (..., 3) to K oriented boxes (centres, axes, halves)."""
    centres, axes, halves = boxes
    local = np.einsum("kxa,...kx->...ka", axes, points[..., None, :] - centres)
    q = np.abs(local) - halves
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


class ExplorationProblem:
    """One planning problem: robot, start joints, regions, occluders, table, horizon, options.

    Build it with :meth:`from_frontiers` (or the constructor for synthetic problems). Immutable.

    Attributes:
        robot: the arm with its camera frame.
        start: (n,) x₀ [rad].
        horizon: T.
        means: (M, 3) region means [m].
        covariances: (M, 3, 3) initial region covariances Σᵐ₀ [m²].
        occluders: the occluding faces.
        table: the table plane, or None (no height constraint).
        boxes: occluder boxes the camera must stay out of.
        camera: camera model.
        options: weights and limits.
        control_bound: (n,) per-step bound on |u_j| [rad].
        joint_lower, joint_upper: (n,) bounds on x₁ … x_T [rad].
        step_length: largest camera displacement per step [m].
    """

    def __init__(
        self,
        robot: RobotModel,
        start_joints: ArrayLike,
        means: ArrayLike,
        covariances: ArrayLike,
        *,
        horizon: int,
        occluders: Occluders | None = None,
        table: Plane | None = None,
        boxes: Sequence[OrientedBox] = (),
        camera: CameraModel | None = None,
        options: BeliefOptions | None = None,
    ) -> None:
        """See the class attributes.

        Raises:
            BeliefError: no camera frame, a start state of the wrong shape, not finite or outside
                the joint limits (naming the joints), regions of the wrong shape or a covariance
                that is not symmetric positive definite, or a horizon < 1.
        """
        if robot.camera_frame is None:
            raise BeliefError(f"robot {robot.name} has no camera frame; mount one with with_camera()")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise BeliefError(f"horizon must be an integer >= 1 (steps), got {horizon!r}")
        from ..limits import HORIZON

        # Memory is bounded by chunking (ROW_STEPS), but time grows with T² per gradient.
        HORIZON.check(int(horizon), f"--horizon {int(horizon)}", option="--horizon")
        n = robot.n_joints
        x0 = np.array(start_joints, dtype=float)
        if x0.shape != (n,) or not np.all(np.isfinite(x0)):
            raise BeliefError(f"start joints must be {n} finite angles [rad], got shape {x0.shape}")
        bad = robot.limits.violations(x0)
        if bad:
            raise BeliefError("start joints outside the joint limits: " + "; ".join(bad))
        mu = np.array(means, dtype=float).reshape(-1, 3)
        cov = np.array(covariances, dtype=float).reshape(-1, 3, 3)
        if len(mu) != len(cov):
            raise BeliefError(f"{len(mu)} region means for {len(cov)} covariances")
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))):
            raise BeliefError("region means and covariances must be finite")
        if len(cov) and (
            not np.allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-12) or np.min(np.linalg.eigvalsh(cov)) <= 0
        ):
            raise BeliefError("region covariances must be symmetric positive definite")
        self.robot = robot
        self.horizon = int(horizon)
        self.options = options or BeliefOptions()
        self.camera = camera or CameraModel()
        self.occluders = occluders if occluders is not None else Occluders.from_corners(np.zeros((0, 4, 3)))
        self._active = self.occluders.active(mu)  # (M, F) faces that can hide each region
        self.table = table
        self.boxes = tuple(boxes)
        self.start = x0
        self.means = mu
        self.covariances = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        self._information0 = np.linalg.inv(self.covariances)
        opts = self.options

        limits = robot.limits
        margin = opts.joint_margin
        self.joint_lower = np.minimum(limits.lower + margin, x0)
        self.joint_upper = np.maximum(limits.upper - margin, x0)
        self.step_length = opts.step_length
        self.start_pose = robot.T_world_camera(x0)
        velocity = np.where(np.isfinite(limits.velocity), limits.velocity, 1.0)
        self.control_bound = opts.velocity_fraction * velocity * opts.step_duration
        self._normals, self._offsets = self.camera.frustum_planes
        if self.boxes:
            self._boxes = (
                np.array([b.centre for b in self.boxes], dtype=float),
                np.array([b.axes for b in self.boxes], dtype=float),
                0.5 * np.array([b.extent for b in self.boxes], dtype=float),
            )
        else:
            self._boxes = None
        for a in (
            self.start,
            self.means,
            self.covariances,
            self.joint_lower,
            self.joint_upper,
            self.control_bound,
            self.start_pose,
        ):
            a.setflags(write=False)

    @classmethod
    def from_frontiers(
        cls,
        robot: RobotModel,
        frontiers: FrontierSet,
        start_joints: ArrayLike,
        *,
        horizon: int = 5,
        regions: int = 2,
        camera: CameraModel | None = None,
        options: BeliefOptions | None = None,
    ) -> ExplorationProblem:
        """The problem of exploring the ``regions`` largest occluded regions of a frontier set.

        Args:
            robot: the arm with its camera frame.
            frontiers: extracted at the camera pose of ``start_joints``.
            start_joints: (n,) x₀ [rad].
            horizon: T steps.
            regions: M, how many regions to keep (the frontier set's first M, largest trace first);
                fewer when the set has fewer.
            camera: camera model; default Carmine intrinsics, 0.35–1.4 m.
            options: cost weights and limits.
        """
        if isinstance(regions, bool) or not isinstance(regions, (int, np.integer)) or regions < 1:
            raise BeliefError(f"regions must be an integer >= 1, got {regions!r}")
        options = options or BeliefOptions()
        kept = frontiers.regions[: int(regions)]
        return cls(
            robot,
            start_joints,
            np.array([r.mean for r in kept], dtype=float).reshape(-1, 3),
            np.array([r.covariance for r in kept], dtype=float).reshape(-1, 3, 3),
            horizon=horizon,
            occluders=Occluders.from_frontiers(frontiers, options.occluders),
            table=frontiers.table,
            boxes=frontiers.boxes,
            camera=camera,
            options=options,
        )

    # ---------------------------------------------------------------- sizes

    @property
    def n_joints(self) -> int:
        """n."""
        return self.robot.n_joints

    @property
    def n_regions(self) -> int:
        """M."""
        return len(self.means)

    @property
    def shape(self) -> tuple[int, int]:
        """(T, n), the shape of one control sequence."""
        return self.horizon, self.n_joints

    # ---------------------------------------------------------------- dynamics

    def _controls(self, U: ArrayLike) -> NDArray[np.float64]:
        u = np.asarray(U, dtype=float)
        if u.ndim == 2:
            u = u[None]
        if u.ndim != 3 or u.shape[1:] != self.shape:
            raise BeliefError(
                f"controls must have shape (N, {self.horizon}, {self.n_joints}), got {np.shape(U)}"
            )
        return u

    def rollout(self, U: ArrayLike) -> NDArray[np.float64]:
        """Joints (N, T + 1, n) [rad] reached by controls U (N, T, n) or (T, n) [rad] from x₀."""
        u = self._controls(U)
        X = np.empty((len(u), self.horizon + 1, self.n_joints))
        X[:, 0] = self.start
        np.cumsum(u, axis=1, out=X[:, 1:])
        X[:, 1:] += self.start
        return X

    def controls_from_joints(self, joints: ArrayLike) -> NDArray[np.float64]:
        """Controls (T, n) [rad] that visit ``joints`` (T, n) (x₁ … x_T) or (T + 1, n) (x₀ … x_T) from x₀."""
        q = np.asarray(joints, dtype=float)
        if q.shape == (self.horizon + 1, self.n_joints):
            q = q[1:]
        if q.shape != self.shape:
            raise BeliefError(f"joints must have shape ({self.horizon}(+1), {self.n_joints}), got {q.shape}")
        return np.diff(np.vstack([self.start, q]), axis=0)

    def project(self, U: ArrayLike) -> NDArray[np.float64]:
        """The nearest-by-scaling feasible controls (N, T, n): box, joint limits and camera step.

        Step by step, for all N at once: u_t is clipped to the control box, x_{t+1} to the joint
        limits, and if the camera would then move more than the step length, u_t is scaled down
        until the camera moves 99.9–100 % of it (regula falsi on the scale, a few FK calls; a
        scale that is not found keeps the best feasible one, at worst u_t = 0). Scaling keeps the
        box and the joint limits, which are convex.
        Clearance constraints (table, boxes) are not projected; :meth:`violation` reports them.
        """
        u = np.clip(self._controls(U), -self.control_bound, self.control_bound)
        N = len(u)
        # Fast path: already feasible (typical for SQP steps), checked with one FK call.
        X = self.rollout(u)
        inside = np.all(X[:, 1:] >= self.joint_lower - 1e-12) and np.all(X[:, 1:] <= self.joint_upper + 1e-12)
        if inside:
            p = self.robot.T_world_camera(X.reshape(-1, self.n_joints))[:, :3, 3].reshape(N, -1, 3)
            if np.all(np.linalg.norm(np.diff(p, axis=1), axis=-1) <= self.step_length):
                return u
        out = np.empty_like(u)
        x = np.repeat(self.start[None], N, axis=0)
        p_prev = np.repeat(self.start_pose[None, :3, 3], N, axis=0)
        limit = self.step_length
        for t in range(self.horizon):
            x_new = np.clip(x + u[:, t], self.joint_lower, self.joint_upper)
            step = x_new - x
            p = self.robot.T_world_camera(x_new)[:, :3, 3]
            length = np.linalg.norm(p - p_prev, axis=1)
            over = np.flatnonzero(length > limit)
            if len(over):
                scale = self._scale_to_step(x[over], step[over], p_prev[over], length[over])
                step[over] *= scale[:, None]
                x_new[over] = x[over] + step[over]
                p[over] = self.robot.T_world_camera(x_new[over])[:, :3, 3]
            out[:, t] = step
            x = x_new
            p_prev = p
        return out

    def _scale_to_step(
        self,
        x: NDArray[np.float64],
        step: NDArray[np.float64],
        p_prev: NDArray[np.float64],
        length: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Scales s (K,) in [0, 1) with camera displacement ‖p(x + s·step) − p_prev‖ in
        [(1 − 1e-3)·ℓ, ℓ] (ℓ the step length), by regula falsi (Illinois) on s from the bracket
        [0, 1]; always on the feasible side (0 when nothing better is found)."""
        limit = self.step_length
        lo_s, lo_f = np.zeros(len(x)), np.full(len(x), -limit)  # f(s) = displacement − ℓ
        hi_s, hi_f = np.ones(len(x)), length - limit
        side = np.zeros(len(x))  # which end moved last (Illinois: halve the other one's f)
        for _ in range(_PROJECT_ITERATIONS):
            todo = lo_f < -1e-3 * limit
            if not np.any(todo):
                break
            s = lo_s - lo_f * (hi_s - lo_s) / (hi_f - lo_f)
            s = np.where(todo, np.clip(s, lo_s + 1e-12, hi_s - 1e-12), lo_s)
            p = self.robot.T_world_camera(x + s[:, None] * step)[:, :3, 3]
            f = np.linalg.norm(p - p_prev, axis=1) - limit
            below = todo & (f <= 0)
            above = todo & (f > 0)
            hi_f = np.where(below & (side < 0), 0.5 * hi_f, hi_f)
            lo_f = np.where(above & (side > 0), 0.5 * lo_f, lo_f)
            lo_s, lo_f = np.where(below, s, lo_s), np.where(below, f, lo_f)
            hi_s, hi_f = np.where(above, s, hi_s), np.where(above, f, hi_f)
            side = np.where(below, -1.0, np.where(above, 1.0, side))
        return lo_s

    # ---------------------------------------------------------------- cost

    def evaluate(self, U: ArrayLike, slope: float | None = None, *, detail: bool = True) -> Evaluation:
        """The cost of controls U (N, T, n) or (T, n) [rad] and what it is made of.

        Args:
            U: controls [rad].
            slope: α [1/m]; default ``options.final_slope``; ``inf`` for binary visibility.
            detail: also compute the covariances (N, T + 1, M, 3, 3) (an inverse per entry);
                False leaves ``covariance`` empty.
        """
        return self._evaluate(self._controls(U), self.options.final_slope if slope is None else slope, detail)

    def cost(self, U: ArrayLike, slope: float | None = None) -> NDArray[np.float64]:
        """Costs (N,) of controls U (N, T, n) [rad] at slope α (default ``options.final_slope``).

        Evaluated in chunks of :func:`rows_per_chunk` sequences: the intermediates grow with
        N·T·M·faces, and a gradient at a long horizon has 2·T·n + 1 rows (T = 50: > 8 GB at once).
        """
        u = self._controls(U)
        slope = self.options.final_slope if slope is None else slope
        step = rows_per_chunk(self.horizon)
        if len(u) <= step:
            return self._evaluate(u, slope, False, costs_only=True).cost
        return np.concatenate(
            [
                self._evaluate(u[s : s + step], slope, False, costs_only=True).cost
                for s in range(0, len(u), step)
            ]
        )

    def cost_and_gradient(
        self, U: ArrayLike, slope: float | None = None, step: float = FD_STEP
    ) -> tuple[float, NDArray[np.float64]]:
        """Cost and its central-difference gradient (T, n) at one control sequence U (T, n) [rad].

        All 2·T·n perturbed copies and U itself are evaluated in one batched call
        (:func:`central_difference`).
        """
        u = self._controls(U)
        if len(u) != 1:
            raise BeliefError("cost_and_gradient takes one control sequence (T, n)")
        f0, grad = central_difference(lambda Z: self.cost(Z.reshape(-1, *self.shape), slope), u.ravel(), step)
        return f0, grad.reshape(self.shape)

    def gradient(
        self, U: ArrayLike, slope: float | None = None, step: float = FD_STEP
    ) -> NDArray[np.float64]:
        """Central-difference gradient (T, n) of the cost at U (T, n) [rad]; see :meth:`cost_and_gradient`."""
        return self.cost_and_gradient(U, slope, step)[1]

    def _evaluate(
        self, u: NDArray[np.float64], slope: float, detail: bool, costs_only: bool = False
    ) -> Evaluation:
        opts = self.options
        N, T, M = len(u), self.horizon, self.n_regions
        X = self.rollout(u)
        poses = camera_poses(self.robot, X[:, 1:])  # (N, T, 4, 4)
        R, o = poses[..., :3, :3], poses[..., :3, 3]
        control_cost = opts.control_weight * np.einsum("ntj,ntj->n", u, u)

        if M:
            rel = self.means[None, None] - o[:, :, None]  # (N, T, M, 3)
            pc = np.einsum("ntji,ntmj->ntmi", R, rel)  # region means in the camera frames
            width = opts.smoothing
            sd = smooth_max(pc @ self._normals.T + self._offsets, width)  # (N, T, M)
            if self.occluders.n_faces:
                shadow = shadow_signed_distance(
                    self.means, o.reshape(-1, 3), self.occluders, self._active, width
                )
                hidden = -shadow.reshape(N, T, M, -1)
                sd = smooth_max(np.concatenate([sd[..., None], hidden], axis=-1), width)
            rho = centring_term(self.camera, pc, opts.centring)
            delta = visibility(sd, rho, slope)
            i = self.camera.intrinsics
            var = self.camera.noise.variances(pc[..., 2], i.fx, i.fy)
            info = information_increment(R[:, :, None], var, delta)  # (N, T, M, 3, 3)
            info = self._information0 + np.cumsum(info, axis=1)
            trace = trace_of_inverse(info)  # (N, T, M)
            trace_cost = opts.trace_weight * trace.sum(axis=(1, 2))
        else:
            sd = rho = delta = trace = np.zeros((N, T, 0))
            info = np.zeros((N, T, 0, 3, 3))
            trace_cost = np.zeros(N)

        height, box_distance = self._clearances(o)
        penalty = np.zeros(N)
        reach = opts.clearance_buffer
        if height is not None:
            penalty += np.sum(np.maximum(opts.table_clearance + reach - height, 0.0) ** 2, axis=1)
        if box_distance is not None:
            penalty += np.sum(np.maximum(opts.box_clearance + reach - box_distance, 0.0) ** 2, axis=(1, 2))
        penalty *= opts.penalty_weight
        cost = control_cost + trace_cost + penalty
        if costs_only:
            empty = np.zeros((0,))
            return Evaluation(
                cost,
                control_cost,
                trace_cost,
                penalty,
                X,
                poses,
                empty,
                empty,
                empty,
                empty,
                empty,
                empty,
                slope,
            )

        all_poses = np.concatenate([np.broadcast_to(self.start_pose, (N, 1, 4, 4)), poses], axis=1)
        trace0 = np.broadcast_to(np.trace(self.covariances, axis1=1, axis2=2), (N, 1, M))
        full_trace = np.concatenate([trace0, trace], axis=1)
        if detail and M:
            cov = np.linalg.inv(info)
            cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
            cov = np.concatenate([np.broadcast_to(self.covariances, (N, 1, M, 3, 3)), cov], axis=1)
        else:
            cov = np.zeros((N, 0, M, 3, 3))
        violation = self._violation(u, X, all_poses[..., :3, 3], height, box_distance)
        return Evaluation(
            cost=cost,
            control_cost=control_cost,
            trace_cost=trace_cost,
            penalty=penalty,
            joints=X,
            camera_poses=all_poses,
            trace=full_trace,
            covariance=cov,
            signed_distance=sd,
            rho=rho,
            visibility=delta,
            violation=violation,
            slope=float(slope),
        )

    # ---------------------------------------------------------------- constraints

    def _clearances(
        self, o: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """Camera height above the table (N, T) and distance outside each box (N, T, K) [m]."""
        height = None if self.table is None else o @ self.table.normal + self.table.d
        box_distance = None if self._boxes is None else _box_signed_distance(o, self._boxes)
        return height, box_distance

    def _violation(
        self,
        u: NDArray[np.float64],
        X: NDArray[np.float64],
        positions: NDArray[np.float64],
        height: NDArray[np.float64] | None,
        box_distance: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        opts = self.options
        parts = [
            np.max(np.abs(u) - self.control_bound, axis=(1, 2)),
            np.max(X[:, 1:] - self.joint_upper, axis=(1, 2)),
            np.max(self.joint_lower - X[:, 1:], axis=(1, 2)),
            np.max(np.linalg.norm(np.diff(positions, axis=1), axis=-1) - self.step_length, axis=1),
        ]
        if height is not None:
            parts.append(np.max(opts.table_clearance - height, axis=1))
        if box_distance is not None and box_distance.size:
            parts.append(np.max(opts.box_clearance - box_distance, axis=(1, 2)))
        return np.maximum(np.max(np.stack(parts), axis=0), 0.0)

    def violation(self, U: ArrayLike) -> NDArray[np.float64]:
        """Largest violation (N,) of any hard constraint by controls U (N, T, n) [m or rad]; 0 = feasible.

        Checked: control box, joint limits, camera step length, table and box clearances.
        """
        u = self._controls(U)
        X = self.rollout(u)
        poses = camera_poses(self.robot, X)
        o = poses[..., :3, 3]
        height, box_distance = self._clearances(o[:, 1:])
        return self._violation(u, X, o, height, box_distance)

    def feasible(self, U: ArrayLike, tolerance: float = 1e-9) -> NDArray[np.bool_]:
        """(N,) whether each control sequence meets every hard constraint (within ``tolerance``)."""
        return self.violation(U) <= tolerance

    def camera_position_jacobians(self, X: ArrayLike, step: float = 1e-5) -> NDArray[np.float64]:
        """∂p_camera/∂q (K, 3, n) [m/rad] at joints X (K, n), by central differences in one FK call."""
        q = np.asarray(X, dtype=float).reshape(-1, self.n_joints)
        K, n = q.shape
        batch = np.repeat(q[:, None], 2 * n, axis=1)
        idx = np.arange(n)
        batch[:, idx, idx] += step
        batch[:, n + idx, idx] -= step
        p = self.robot.T_world_camera(batch.reshape(-1, n))[:, :3, 3].reshape(K, 2 * n, 3)
        return np.swapaxes((p[:, :n] - p[:, n:]) / (2 * step), 1, 2)
