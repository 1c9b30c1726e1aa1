"""The state of one run (:mod:`.loop`'s docstring) and its dealings with the robot: taking and fusing
what it reports, the map, sending trajectories through the guard, the gripper, waiting."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane
from ..grasping.grasp import table_plane
from ..grasping.paths import time_path
from ..mapping import ShadowMap, TsdfMap
from ..mapping.fusion import choose_voxel_size, frame_points
from ..robot import ArmGeometry, IKOptions, solve_ik
from .detection import HandleTracker
from .link import ExecutionStatus, RobotLink, Trajectory, new_view
from .options import Progress, RunOptions
from .recording import RunRecorder
from .safety import Guard, NearView
from .summary import Clock
from .workspace import handle_key, workspace_bounds

__all__ = ["FORGET_MARGIN", "SPEED_SHARE", "RunState"]

FORGET_MARGIN = 0.06  # [m] around a grasped handle: the object's body is in there
_WAIT_S = 0.5  # [s] robot time between looks at an execution (frames are fused meanwhile)
_LIFT = 0.10  # [m] straight up after the retreat
_CORRIDOR = 0.25  # [m] around a handle: where a grasp's approach and hand go
_REPLAN_GROWTH = (
    0.10  # a handle that could not be grasped is planned again when this share more is seen near it
)
SPEED_SHARE = 0.97  # of the safety speed limits, what motions are timed to (room for its numerical slack)
_ABOVE_TABLE = 0.005  # [m] where a forgotten box ends above the table (the table's surface stays)
# One local solve from where the retreat ends: the lift is a short straight move from there.
_LIFT_IK = IKOptions(restarts=0, max_iterations=100)
_HIDDEN_SAMPLES = 200  # points drawn from a region's Gaussian to tell how much of it is still unknown


class RunState:
    """The state of one run; :class:`.loop._Run` decides what it does next."""

    def __init__(
        self,
        link: RobotLink,
        options: RunOptions,
        out: Path,
        progress: Progress | None,
        *,
        record: bool = True,
    ) -> None:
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
        self.clock = Clock()
        self.t0_ns = link.now_ns()
        self.recorder = RunRecorder(out / "session" if record else None, self.info, self.t0_ns)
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
        seen = self.unplannable.get(handle_key(handle.centre))
        return seen is not None and self._observed_near(handle.centre) <= seen * (1 + _REPLAN_GROWTH)

    def forget(self, handle: Any) -> None:
        """The grasped object has left: the space around its handle, down to the table, is unknown again."""
        assert self.map is not None and self.shadows is not None
        ends = np.stack([handle.centre + s * 0.5 * handle.length * handle.axis for s in (-1, 1)])
        r = handle.radius + FORGET_MARGIN
        lo, hi = ends.min(axis=0) - r, ends.max(axis=0) + r
        if self.table is not None:
            lo[2] = min(lo[2], -self.table.d + _ABOVE_TABLE)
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
            options=_LIFT_IK,
        )
        path = np.vstack([q_back, ik.q[None]]) if ik.found else q_back
        t = time_path(self.robot, path, self.gripper.tcp_frame, SPEED_SHARE * self.options.safety.tool_speed)
        return self.send(Trajectory(t, path, "retreat", allowed=spheres), "retreat and lift")

    def _end_attempt(self, record: dict[str, Any], outcome: str, why: str) -> str:
        record["outcome"], record["why"] = outcome, why
        if record["t_s"] is None:
            record["t_s"] = self.now_s()
        self.attempts.append(record)
        return outcome

    def explore_trajectory(self, joints: NDArray[np.float64]) -> Trajectory:
        frame = self.robot.camera_frame or self.robot.tip_link
        t = time_path(self.robot, joints, frame, SPEED_SHARE * self.options.safety.camera_speed)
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
