"""The exploration problem: dynamics, limits, belief rollout and cost, vectorized over trajectories.

A trajectory is T joint-space controls U = (u₀ … u_{T−1}) applied from the start joints x₀:
x_{t+1} = x_t + u_t (paper Sec. IV-B; the joint state is known exactly). Its cost is

    c(U) = α_u Σₜ ‖uₜ‖² + β Σₜ Σₘ tr(Σᵐ_{t+1}) + w·(clearance penalties)

with Σᵐ propagated by the gated EKF (:mod:`.ekf`, information form) and δ from
:mod:`.visibility` at a given sigmoid slope α. One evaluator, :meth:`ExplorationProblem.cost`,
takes a whole batch U (N, T, n) and returns (N,) costs; the sampling planner calls it once for
all its samples and the SQP calls it once per finite-difference gradient (2·T·n perturbed copies,
:meth:`ExplorationProblem.cost_and_gradient`).

Σᴿ = 0, A = I and Q = 0 (static regions, known joints): see :mod:`.ekf`.

What the cost rewards: with the physical depth noise (σ ≈ 1–2 mm at 1 m) one clear view collapses
a region's covariance (trace 0.05 m² → ~1e-5 m²), so β Σₜ tr(Σᵐₜ₊₁) is close to β·tr(Σᵐ₀) times
the number of steps before the region is first seen — seeing early matters most, then seeing it
near the image centre and close. At a gentle slope α every pose "sees" a little (δ ≈ ½ gives
information δ²/σ² ≫ 1/tr Σ₀), so costs at small α are all small; costs are compared at the final
slope (``final_slope`` = 81 /m: a region counts as seen when sd + ρ ≲ 5 cm).

The time step, the limits and the occluder modes: :mod:`.options`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli import checks
from occlugrasp_cli.belief.camera import CameraModel, camera_poses
from occlugrasp_cli.belief.differences import FD_STEP, central_difference
from occlugrasp_cli.belief.ekf import information_increment, trace_of_inverse
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.belief.evaluation import ROW_STEPS, Evaluation, rows_per_chunk
from occlugrasp_cli.belief.gradient import per_step_gradient
from occlugrasp_cli.belief.inputs import checked_regions, checked_start_joints
from occlugrasp_cli.belief.options import BeliefOptions
from occlugrasp_cli.belief.projection import project_controls, rollout
from occlugrasp_cli.belief.visibility import (
    Occluders,
    ShadowTerms,
    box_arrays,
    box_signed_distance,
    centring_term,
    shared_shadow_signed_distance,
    smooth_max,
    visibility,
)
from occlugrasp_cli.frontiers import FrontierSet, OrientedBox, Plane
from occlugrasp_cli.robot import RobotModel

__all__ = [
    "FD_STEP",
    "ROW_STEPS",
    "BeliefOptions",
    "Evaluation",
    "ExplorationProblem",
    "central_difference",
    "rows_per_chunk",
]

_UNLIMITED_VELOCITY = 1.0  # [rad/s] taken for a joint whose URDF gives no velocity limit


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
        checks.integer(horizon, "horizon (steps)", BeliefError, ge=1)
        from ..limits import HORIZON

        # Memory is bounded by chunking (ROW_STEPS), but time grows with T² per gradient.
        HORIZON.check(int(horizon), f"--horizon {int(horizon)}", option="--horizon")
        x0 = checked_start_joints(robot, start_joints)
        mu, cov = checked_regions(means, covariances)
        self.robot = robot
        self.horizon = int(horizon)
        self.options = options or BeliefOptions()
        self.camera = camera or CameraModel()
        self.occluders = occluders if occluders is not None else Occluders.from_corners(np.zeros((0, 4, 3)))
        self._active = self.occluders.active(mu)  # (M, F) faces that can hide each region
        self._shadow = ShadowTerms.for_points(mu, self.occluders, self._active)  # camera-free parts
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
        velocity = np.where(np.isfinite(limits.velocity), limits.velocity, _UNLIMITED_VELOCITY)
        self.control_bound = opts.velocity_fraction * velocity * opts.step_duration
        self._normals, self._offsets = self.camera.frustum_planes
        self._boxes = box_arrays(self.boxes) if self.boxes else None
        self._pose_cache: tuple[tuple[bytes, float], tuple[NDArray[np.float64], ...]] | None = None
        frozen = (self.start, self.means, self.covariances, self.joint_lower, self.joint_upper)
        for a in (*frozen, self.control_bound, self.start_pose):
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
        checks.integer(regions, "regions", BeliefError, ge=1)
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
        return rollout(self.start, self._controls(U))

    def controls_from_joints(self, joints: ArrayLike) -> NDArray[np.float64]:
        """Controls (T, n) [rad] that visit ``joints`` (T, n) (x₁ … x_T) or (T + 1, n) (x₀ … x_T) from x₀."""
        q = np.asarray(joints, dtype=float)
        if q.shape == (self.horizon + 1, self.n_joints):
            q = q[1:]
        if q.shape != self.shape:
            raise BeliefError(f"joints must have shape ({self.horizon}(+1), {self.n_joints}), got {q.shape}")
        return np.diff(np.vstack([self.start, q]), axis=0)

    def project(self, U: ArrayLike) -> NDArray[np.float64]:
        """The nearest-by-scaling feasible controls (N, T, n): clipped to the control box, then
        kept within the joint limits and the camera step (:func:`.projection.project_controls`).
        Clearance constraints (table, boxes) are not projected; :meth:`violation` reports them.
        """
        u = np.clip(self._controls(U), -self.control_bound, self.control_bound)
        return project_controls(
            self.robot, u, self.start, (self.joint_lower, self.joint_upper), self.step_length
        )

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
        self, U: ArrayLike, slope: float | None = None, step: float = FD_STEP, *, per_step: bool = True
    ) -> tuple[float, NDArray[np.float64]]:
        """Cost and its central-difference gradient (T, n) at one control sequence U (T, n) [rad].

        ``per_step`` (default): the cost is a sum of per-pose terms (the information each camera
        pose adds, its clearance penalties) chained through the running information sums, so the
        differences are taken in the joints x₁ … x_T — each perturbed joint vector changes one
        pose: 2·T·n + T poses instead of (2·T·n + 1)·T — and carried to the controls by the chain
        rule (x_t = x₀ + Σ_{s<t} u_s: ∂c/∂u_s = Σ_{t>s} ∂c/∂x_t); the control term's gradient is
        exact. This agrees with the plain central differences to O(h²) (:mod:`.differences`); the
        poses' slope-free terms are kept for the last controls (:mod:`.gradient`).
        Otherwise all 2·T·n perturbed copies and U itself are evaluated in one batched call
        (:func:`central_difference`).
        """
        u = self._controls(U)
        if len(u) != 1:
            raise BeliefError("cost_and_gradient takes one control sequence (T, n)")
        slope = self.options.final_slope if slope is None else slope
        if per_step and self.n_regions:
            return per_step_gradient(self, u[0], slope, step)
        f0, grad = central_difference(lambda Z: self.cost(Z.reshape(-1, *self.shape), slope), u.ravel(), step)
        return f0, grad.reshape(self.shape)

    def gradient(
        self, U: ArrayLike, slope: float | None = None, step: float = FD_STEP, *, per_step: bool = True
    ) -> NDArray[np.float64]:
        """Central-difference gradient (T, n) of the cost at U (T, n) [rad]; see :meth:`cost_and_gradient`."""
        return self.cost_and_gradient(U, slope, step, per_step=per_step)[1]

    def _evaluate(
        self, u: NDArray[np.float64], slope: float, detail: bool, costs_only: bool = False
    ) -> Evaluation:
        opts = self.options
        N, M = len(u), self.n_regions
        X = self.rollout(u)
        poses = camera_poses(self.robot, X[:, 1:])  # (N, T, 4, 4)
        R, o = poses[..., :3, :3], poses[..., :3, 3]
        control_cost = opts.control_weight * np.einsum("ntj,ntj->n", u, u)
        sd, rho, delta, info, trace = self._belief(R, o, slope)
        trace_cost = opts.trace_weight * trace.sum(axis=(1, 2)) if M else np.zeros(N)
        height, box_distance = self._clearances(o)
        penalty = self._penalty(N, height, box_distance)
        cost = control_cost + trace_cost + penalty
        if costs_only:  # what a cost needs, nothing more
            empty = np.zeros((0,))
            trace = covariance = sd = rho = delta = violation = empty
        else:
            poses = np.concatenate([np.broadcast_to(self.start_pose, (N, 1, 4, 4)), poses], axis=1)
            trace0 = np.broadcast_to(np.trace(self.covariances, axis1=1, axis2=2), (N, 1, M))
            trace = np.concatenate([trace0, trace], axis=1)
            covariance = self._covariances(info) if detail and M else np.zeros((N, 0, M, 3, 3))
            violation = self._violation(u, X, poses[..., :3, 3], height, box_distance)
        return Evaluation(
            cost=cost,
            control_cost=control_cost,
            trace_cost=trace_cost,
            penalty=penalty,
            joints=X,
            camera_poses=poses,
            trace=trace,
            covariance=covariance,
            signed_distance=sd,
            rho=rho,
            visibility=delta,
            violation=violation,
            slope=float(slope),
        )

    def _belief(
        self, R: NDArray[np.float64], o: NDArray[np.float64], slope: float
    ) -> tuple[NDArray[np.float64], ...]:
        """What the cameras at R (N, T, 3, 3), o (N, T, 3) [m] see of the regions at slope α:
        sd, ρ, δ (N, T, M), the information Σᵐₜ₊₁⁻¹ (N, T, M, 3, 3) and its traces tr(Σᵐₜ₊₁) (N, T, M)."""
        sd, rho, delta, info = self._increments(R, o, slope)
        if not self.n_regions:
            return sd, rho, delta, info, sd
        info = self._information0 + np.cumsum(info, axis=1)
        return sd, rho, delta, info, trace_of_inverse(info)

    def _increments(
        self, R: NDArray[np.float64], o: NDArray[np.float64], slope: float
    ) -> tuple[NDArray[np.float64], ...]:
        """sd, ρ, δ (N, T, M) and the information each pose adds (N, T, M, 3, 3) (see :meth:`_belief`)."""
        N, T, M = R.shape[0], R.shape[1], self.n_regions
        if not M:
            nothing = np.zeros((N, T, 0))
            return nothing, nothing, nothing, np.zeros((N, T, 0, 3, 3))
        sd, rho, var = self._geometry(R, o)
        delta = visibility(sd, rho, slope)
        return sd, rho, delta, information_increment(R[:, :, None], var, delta)  # (N, T, M, 3, 3)

    def _geometry(self, R: NDArray[np.float64], o: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """What does not depend on the slope: sd, ρ (N, T, M) [m] and the noise variances
        (N, T, M, 3) [m²] of the regions seen from cameras R (N, T, 3, 3), o (N, T, 3) (M ≥ 1)."""
        N, T, opts = R.shape[0], R.shape[1], self.options
        rel = self.means[None, None] - o[:, :, None]  # (N, T, M, 3)
        pc = np.einsum("ntji,ntmj->ntmi", R, rel)  # region means in the camera frames
        width = opts.smoothing
        sd = smooth_max(pc @ self._normals.T + self._offsets, width)  # (N, T, M)
        if self.occluders.n_faces:
            shadow = shared_shadow_signed_distance(self._shadow, o.reshape(-1, 3), width)
            hidden = -shadow.reshape(N, T, self.n_regions, -1)
            sd = smooth_max(np.concatenate([sd[..., None], hidden], axis=-1), width)
        rho = centring_term(self.camera, pc, opts.centring)
        i = self.camera.intrinsics
        return sd, rho, self.camera.noise.variances(pc[..., 2], i.fx, i.fy)

    def _penalty(
        self, N: int, height: NDArray[np.float64] | None, box_distance: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        """(N,) the clearance penalties of camera heights (N, T) and box distances (N, T, K) [m]."""
        opts = self.options
        reach = opts.clearance_buffer
        penalty = np.zeros(N)
        if height is not None:
            penalty += np.sum(np.maximum(opts.table_clearance + reach - height, 0.0) ** 2, axis=1)
        if box_distance is not None:
            penalty += np.sum(np.maximum(opts.box_clearance + reach - box_distance, 0.0) ** 2, axis=(1, 2))
        penalty *= opts.penalty_weight
        return penalty

    def _penalty_per_pose(
        self, P: int, height: NDArray[np.float64] | None, box_distance: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        """(1, P) the clearance penalty of each pose: heights (1, P), box distances (1, P, K) [m]."""
        opts = self.options
        reach = opts.clearance_buffer
        penalty = np.zeros((1, P))
        if height is not None:
            penalty += np.maximum(opts.table_clearance + reach - height, 0.0) ** 2
        if box_distance is not None:
            penalty += np.sum(np.maximum(opts.box_clearance + reach - box_distance, 0.0) ** 2, axis=2)
        return opts.penalty_weight * penalty

    def _covariances(self, info: NDArray[np.float64]) -> NDArray[np.float64]:
        """Σᵐₜ (N, T + 1, M, 3, 3) [m²] from Σ₀ and the information (N, T, M, 3, 3) after each step."""
        cov = np.linalg.inv(info)
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
        N, M = len(info), self.n_regions
        return np.concatenate([np.broadcast_to(self.covariances, (N, 1, M, 3, 3)), cov], axis=1)

    # ---------------------------------------------------------------- constraints

    def _clearances(
        self, o: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """Camera height above the table (N, T) and distance outside each box (N, T, K) [m]."""
        height = None if self.table is None else o @ self.table.normal + self.table.d
        box_distance = None if self._boxes is None else box_signed_distance(o, self._boxes)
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

    def camera_positions_and_jacobians(
        self, X: ArrayLike, step: float = 1e-5
    ) -> tuple[NDArray[np.float64], ...]:
        """Camera positions (K, 3) [m] and ∂p_camera/∂q (K, 3, n) [m/rad] (central differences) at
        joints X (K, n), in one FK call (the same bits as separate calls: FK is row by row)."""
        q = np.asarray(X, dtype=float).reshape(-1, self.n_joints)
        (K, n), idx = q.shape, np.arange(q.shape[1])
        batch = np.repeat(q[:, None], 2 * n + 1, axis=1)
        batch[:, idx, idx] += step
        batch[:, n + idx, idx] -= step
        p = self.robot.T_world_camera(batch.reshape(-1, n))[:, :3, 3].reshape(K, 2 * n + 1, 3)
        return p[:, 2 * n], np.swapaxes((p[:, :n] - p[:, n : 2 * n]) / (2 * step), 1, 2)
