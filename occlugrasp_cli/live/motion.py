"""A trajectory as a robot executes it (linear in time and joints between waypoints), for the safety
check: dense samples of it, and a frame's continuous path through them (cubic Hermite curves, so
that speed peaks and dips below a plane between samples are found, not only at them)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane, project
from ..robot import RobotModel

__all__ = ["FramePath", "dense_samples"]

_EPS = 1e-5  # fraction of a sample step for the finite-difference tangents
# Where the speed along a step is evaluated (fractions of the step); the chord speed is added.
_SPEED_GRID = np.linspace(0.0, 1.0, 9)


def _frame_positions(robot: RobotModel, q: NDArray[np.float64], frame: str) -> NDArray[np.float64]:
    return robot.T_world_frame(q, frame)[:, :3, 3]


class FramePath:
    """One frame's positions along the dense samples and its tangents at both ends of every step.

    ``p`` (M, 3) [m] at the samples; ``m0``, ``m1`` (M − 1, 3) [m per step] the derivatives of the
    position with respect to the step fraction s ∈ [0, 1] at the start and end of each step.
    """

    def __init__(self, robot: RobotModel, frame: str, Q: NDArray[np.float64]) -> None:
        D = np.diff(Q, axis=0)
        M = len(Q)
        # One FK batch: the samples, a tiny step into each step from its start, and back from its end.
        P = _frame_positions(robot, np.concatenate([Q, Q[:-1] + _EPS * D, Q[1:] - _EPS * D]), frame)
        self.p = P[:M]
        self.m0 = (P[M : 2 * M - 1] - self.p[:-1]) / _EPS
        self.m1 = (self.p[1:] - P[2 * M - 1 :]) / _EPS

    def top_speed(self, dt: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Highest speed [m/s] along every step of ``dt`` (M − 1,) [s], and where (step fraction)."""
        s = _SPEED_GRID[None, :, None]
        p0, p1 = self.p[:-1, None, :], self.p[1:, None, :]
        # Derivative of the cubic Hermite curve through (p0, m0) and (p1, m1).
        dp = (
            (6 * s**2 - 6 * s) * (p0 - p1)
            + (3 * s**2 - 4 * s + 1) * self.m0[:, None]
            + (3 * s**2 - 2 * s) * self.m1[:, None]
        )
        speeds = np.linalg.norm(dp, axis=2)  # (M − 1, G) [m per step]
        chord = np.linalg.norm(self.p[1:] - self.p[:-1], axis=1)
        best = np.argmax(speeds, axis=1)
        top = np.maximum(speeds[np.arange(len(best)), best], chord)
        return top / dt, _SPEED_GRID[best]

    def lowest(self, table: Plane) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Lowest height [m] above the table along every step, and where (step fraction)."""
        n = np.asarray(table.normal, dtype=float)
        h = table.height(self.p)
        h0, h1 = h[:-1], h[1:]
        g0, g1 = project(self.m0, n), project(self.m1, n)
        # The height along a step is a cubic in s; its minimum is at an end or a root of h'(s) = A s² + B s + C.
        A = 6 * (h0 - h1) + 3 * (g0 + g1)
        B = -6 * (h0 - h1) - 4 * g0 - 2 * g1
        C = g0
        disc = B * B - 4 * A * C
        root = np.sqrt(np.maximum(disc, 0.0))
        qq = -0.5 * (B + np.where(B >= 0, root, -root))  # the cancellation-free quadratic formula
        with np.errstate(divide="ignore", invalid="ignore"):
            r1 = qq / A
            r2 = C / qq
        candidates = [np.zeros_like(h0), np.ones_like(h0)]
        for r in (r1, r2):
            candidates.append(np.clip(np.where(np.isfinite(r) & (disc >= 0), r, 0.0), 0.0, 1.0))
        s = np.stack(candidates, axis=1)  # (M − 1, 4)

        def height(s: NDArray[np.float64]) -> NDArray[np.float64]:
            s2, s3 = s * s, s * s * s
            return (
                (2 * s3 - 3 * s2 + 1) * h0[:, None]
                + (s3 - 2 * s2 + s) * g0[:, None]
                + (-2 * s3 + 3 * s2) * h1[:, None]
                + (s3 - s2) * g1[:, None]
            )

        heights = height(s)
        best = np.argmin(heights, axis=1)
        rows = np.arange(len(best))
        return heights[rows, best], s[rows, best]


def dense_samples(
    t_s: NDArray[np.float64], q: NDArray[np.float64], resolution: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Samples (M,) [s], (M, n) [rad] of the linear path, no joint moving more than ``resolution``
    between two: the waypoints and the same points between them as
    :func:`~occlugrasp_cli.grasping.collision.trajectory_contacts` checks."""
    dq = np.diff(q, axis=0)
    steps = np.maximum(1, np.ceil(np.max(np.abs(dq), axis=1) / resolution - 1e-9)).astype(np.intp)
    segment = np.repeat(np.arange(len(dq)), steps)
    first = np.cumsum(steps) - steps
    s = (np.arange(len(segment)) - first[segment] + 1) / steps[segment]
    Q = q[segment] + s[:, None] * dq[segment]
    T = t_s[segment] + s * np.diff(t_s)[segment]
    end = s == 1.0
    # Exactly the waypoints at segment ends: a waypoint on a limit must not drift past it by rounding.
    Q[end] = q[segment[end] + 1]
    T[end] = t_s[segment[end] + 1]
    return np.concatenate([t_s[:1], T]), np.vstack([q[:1], Q])
