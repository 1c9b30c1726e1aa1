"""Arm motions for the simulated recorder: hold still, a short camera sweep, or joint waypoints.

Motions are sampled joint trajectories. The sweep moves the camera sideways at the paper's
exploration speed (5 cm/s) with its orientation fixed; waypoint motions interpolate linearly in
joint space, timed so the camera never moves faster than ``speed`` and no joint exceeds its
velocity limit.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import SimError
from ..robot import IKOptions, RobotModel, solve_ik

__all__ = ["CAMERA_SPEED", "MOTIONS", "JointTrajectory", "hold", "load_motion", "sweep", "waypoints"]

CAMERA_SPEED = 0.05  # [m/s] the paper's exploration speed
MOTIONS = ("sweep", "hold")
_RATE_HZ = 100.0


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
    t = np.arange(len(q)) * dt
    qd = np.gradient(q, dt, axis=0) if len(q) > 1 else np.zeros_like(q)
    return JointTrajectory(t, q, qd)


def hold(q0: NDArray[np.float64], duration: float = 1.0) -> JointTrajectory:
    """Stay at ``q0`` for ``duration`` [s]."""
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


def waypoints(robot: RobotModel, points: NDArray[np.float64], speed: float = CAMERA_SPEED) -> JointTrajectory:
    """Linear joint-space motion through ``points`` (W, n) [rad], camera speed ≤ ``speed`` [m/s]."""
    points = np.asarray(points, dtype=float)
    vmax = np.where(robot.limits.velocity > 0, robot.limits.velocity, np.inf)
    samples = [points[0]]
    for a, b in itertools.pairwise(points):
        s = np.linspace(0.0, 1.0, 41)[:, None]
        path = a + s * (b - a)
        if robot.camera_frame is not None:
            p = robot.T_world_camera(path)[:, :3, 3]
            length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        else:
            length = 0.0
        duration = max(length / speed, float(np.max(np.abs(b - a) / vmax)), 1.0 / _RATE_HZ)
        k = max(int(np.ceil(duration * _RATE_HZ)), 1)
        u = np.arange(1, k + 1)[:, None] / k
        samples.extend(a + u * (b - a))
    return _from_samples(np.asarray(samples), 1.0 / _RATE_HZ)


def load_motion(spec: str, robot: RobotModel, q0: NDArray[np.float64]) -> JointTrajectory:
    """``sweep``, ``hold`` or a JSON file ``{"waypoints": [[n angles], ...], "speed": 0.05}``.

    The motion starts at ``q0``: the file's first waypoint is where the arm goes first.
    """
    if spec == "sweep":
        return sweep(robot, q0)
    if spec == "hold":
        return hold(q0)
    path = Path(spec)
    if not path.exists():
        raise SimError(f"motion {spec!r} is neither one of {', '.join(MOTIONS)} nor an existing file")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise SimError(f"{path} is not valid JSON: {err.msg} at line {err.lineno}") from err
    pts = doc.get("waypoints") if isinstance(doc, dict) else None
    n = len(robot.joint_names)
    if not isinstance(pts, list) or not pts or not all(isinstance(p, list) and len(p) == n for p in pts):
        raise SimError(f"{path}: field 'waypoints' must be a non-empty list of {n}-angle lists [rad]")
    try:
        arr = np.asarray(pts, dtype=float)
    except (TypeError, ValueError) as err:
        raise SimError(f"{path}: field 'waypoints' must hold numbers") from err
    for i, p in enumerate(arr):
        bad = robot.limits.violations(p)
        if bad:
            raise SimError(f"{path}: waypoint {i} is outside the joint limits: {bad[0]}")
    speed = doc.get("speed", CAMERA_SPEED)
    if not isinstance(speed, (int, float)) or speed <= 0:
        raise SimError(f"{path}: field 'speed' must be a positive camera speed [m/s], got {speed!r}")
    return waypoints(robot, np.vstack([q0, arr]), float(speed))
