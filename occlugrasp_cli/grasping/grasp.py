"""Plan a grasp: pick a handle, a grasp pose around it, IK, a collision-free path to the pre-grasp
(OMPL) and the straight approach, timed at the paper's grasp speed.

For every detected handle, grasp poses around its axis are ranked (:func:`.poses.grasp_candidates`:
free approach corridor, from the robot's and the camera's side), and IK is tried for the pre-grasp
and for each point of the straight approach until one is reachable; that decides the handle's
``reachable`` score. The best-scored handle (or ``GraspOptions.handle``) is planned: its reachable
candidates are checked against the map obstacles (surface and unknown space occupied, except the
handle's neighbourhood; the table; the arm's recorded positions free), and OMPL plans from the
current joints to the first collision-free pre-grasp. Without ``handle`` the next handles are
tried when the first can't be planned.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane
from ..mapping import TsdfMap
from ..robot import IKOptions, RobotModel, solve_ik
from ..robot.collision import ArmGeometry
from ..session import Intrinsics
from .collision import (
    CameraViews,
    CollisionChecker,
    HiddenSpace,
    Obstacles,
    map_obstacles,
    trajectory_contacts,
)
from .handles import Handle, HandleDetection, HandleOptions, detect_handles
from .paths import PathOptions, plan_path, time_path
from .poses import GraspError, GraspPose, Gripper, between_fingers, grasp_candidates, gripper_for
from .score import HandleScore, free_space_lookup, handle_score

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["GraspOptions", "GraspPlan", "approach_ik", "find_and_plan_grasp", "plan_grasp", "table_plane"]

_GRASP_IK = IKOptions(position_tolerance=2e-3, rotation_tolerance=1e-2, restarts=4, max_iterations=150)
_STEP_IK = IKOptions(position_tolerance=1e-3, rotation_tolerance=5e-3, restarts=0, max_iterations=60)


@dataclass(frozen=True)
class GraspOptions:
    """Settings of :func:`plan_grasp`.

    Attributes:
        handle: id of the handle to grasp (``h0`` …); None takes the best-scored and falls back to
            the next ones.
        approaches: approach directions tried around a handle's axis (two hand orientations each).
        min_free: least share of an approach corridor in observed free space.
        ik_candidates: most candidate poses tried with IK per handle.
        ik_retries: IK solutions from random joints tried for a pose whose first solution's
            approach collides.
        approach_steps: IK points along the straight 10 cm approach (the tool point stays on the
            line within the IK tolerance).
        handle_margin: free space carved around the handle for the fingers: everything within the
            handle's radius plus this [m] of its axis segment (and of its ends).
        cell: obstacle cell [m] (the map is coarsened conservatively to it).
        padding: distance [m] under which the arm counts as touching an obstacle.
        path: the OMPL path search (time budget per search, planner, resolution).
        time_budget: total planning time [s] across candidates and handles before giving up.
    """

    handle: str | None = None
    approaches: int = 16
    min_free: float = 0.8
    ik_candidates: int = 48
    ik_retries: int = 3
    approach_steps: int = 5
    handle_margin: float = 0.045
    cell: float = 0.01
    padding: float = 0.005
    path: PathOptions = field(default_factory=PathOptions)
    time_budget: float = 6.0

    def __post_init__(self) -> None:
        for name, low in (("approaches", 4), ("ik_candidates", 1), ("ik_retries", 0), ("approach_steps", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise GraspError(f"grasp option {name} must be an integer >= {low}, got {value!r}")
        if not 0.0 <= self.min_free <= 1.0:
            raise GraspError(f"grasp option min_free must be in [0, 1], got {self.min_free!r}")
        for name in ("handle_margin", "cell", "padding", "time_budget"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise GraspError(f"grasp option {name} must be a number >= 0, got {value!r}")
        if self.cell <= 0 or self.time_budget <= 0:
            raise GraspError("grasp options cell and time_budget must be > 0")

    def params(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "path"}
        d["path"] = asdict(self.path)
        return d


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """The outcome of :func:`plan_grasp`.

    Attributes:
        found: whether a full trajectory was planned.
        status: one line: "planned" or why not ("no handle: …", "no IK …", "no path …").
        handle: id of the planned handle (or the one that was asked for); None without handles.
        scores: every handle's score parts by id.
        pose: the grasp pose (tool frame at the grasp and the pre-grasp); None when not found.
        q_start: (n,) joints the plan starts from [rad].
        path: (K, n) joints [rad] from ``q_start`` to the pre-grasp, collision-free in the map.
        approach: (A, n) joints [rad] from the pre-grasp to the grasp along the straight approach.
        t_s: (K + A - 1,) times [s] of the whole trajectory (path then approach), tool point at
            most ``Gripper.speed`` fast and every joint within its velocity limit.
        checks: what was verified on the result (map collision re-check, limits, handle between
            the fingers, IK errors).
        attempts: one line per handle tried, with what happened.
        seconds: time per step [s].
        obstacles: the map as the transit was planned against (its ``region`` only); None when
            no path was searched. A caller checking the trajectory may reuse it where it holds.
    """

    found: bool
    status: str
    handle: str | None
    scores: dict[str, HandleScore]
    pose: GraspPose | None
    q_start: NDArray[np.float64]
    path: NDArray[np.float64]
    approach: NDArray[np.float64]
    t_s: NDArray[np.float64]
    checks: dict[str, Any]
    attempts: list[str]
    seconds: dict[str, float]
    obstacles: Obstacles | None = None

    @property
    def trajectory(self) -> NDArray[np.float64]:
        """(K + A - 1, n) the whole joint trajectory [rad], start → pre-grasp → grasp."""
        if len(self.path) == 0:
            return self.path
        return np.vstack([self.path, self.approach[1:]])

    def to_dict(self) -> dict[str, Any]:
        pose = None
        if self.pose is not None:
            pose = {
                "T_world_tcp": self.pose.T_world_tcp.tolist(),
                "T_world_pregrasp": self.pose.T_world_pregrasp.tolist(),
                "approach": self.pose.approach.tolist(),
                "free_fraction": self.pose.free_fraction,
            }
        return {
            "found": self.found,
            "status": self.status,
            "handle": self.handle,
            "grasp": pose,
            "q_start": self.q_start.tolist(),
            "q_pregrasp": self.path[-1].tolist() if self.found else None,
            "q_grasp": self.approach[-1].tolist() if self.found else None,
            "trajectory": {
                "t_s": self.t_s.tolist(),
                "q": self.trajectory.tolist(),
                "pregrasp_index": len(self.path) - 1 if self.found else None,
                "duration_s": float(self.t_s[-1]) if len(self.t_s) else 0.0,
            },
            "checks": self.checks,
            "attempts": self.attempts,
            "seconds": self.seconds,
        }


@dataclass(frozen=True)
class _Reach:
    pose: GraspPose
    approach: NDArray[np.float64]  # (A, n) pre-grasp → grasp
    position_error: float
    rotation_error: float


def approach_ik(
    robot: RobotModel,
    gripper: Gripper,
    pose: GraspPose,
    q_seed: NDArray[np.float64],
    steps: int,
    rng: np.random.Generator,
) -> NDArray[np.float64] | None:
    """Joints (steps + 1, n) [rad] from the pre-grasp to the grasp of ``pose`` along the straight
    approach: IK for the pre-grasp from ``q_seed`` (with restarts), then for each of ``steps``
    points of the line from the previous one. None if a point has no IK or IK jumps branches."""
    res = solve_ik(robot, gripper.tcp_frame, pose.T_world_pregrasp, q_seed, options=_GRASP_IK, rng=rng)
    if not res.found:
        return None
    qs = [res.q]
    T = pose.T_world_pregrasp.copy()
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        T[:3, 3] = (1 - s) * pose.T_world_pregrasp[:3, 3] + s * pose.T_world_tcp[:3, 3]
        step = solve_ik(robot, gripper.tcp_frame, T, qs[-1], options=_STEP_IK, rng=rng)
        # A jump in joint space means IK switched branches: the hand would not move straight.
        if not step.found or np.max(np.abs(step.q - qs[-1])) > 0.5:
            return None
        qs.append(step.q)
    return np.asarray(qs)


def _reach(
    robot: RobotModel,
    gripper: Gripper,
    pose: GraspPose,
    q_seed: NDArray[np.float64],
    steps: int,
    rng: np.random.Generator,
) -> _Reach | None:
    qs = approach_ik(robot, gripper, pose, q_seed, steps, rng)
    if qs is None:
        return None
    T = robot.T_world_frame(qs[-1], gripper.tcp_frame)
    position_error = float(np.linalg.norm(T[:3, 3] - pose.T_world_tcp[:3, 3]))
    cos = (np.trace(T[:3, :3].T @ pose.T_world_tcp[:3, :3]) - 1) / 2
    return _Reach(pose, qs, position_error, float(np.arccos(np.clip(cos, -1.0, 1.0))))


def _reachable(
    robot: RobotModel,
    gripper: Gripper,
    candidates: list[GraspPose],
    q_start: NDArray[np.float64],
    options: GraspOptions,
    rng: np.random.Generator,
) -> bool:
    """Whether IK reaches the pre-grasp and approach of one of the first candidates."""
    return any(
        _reach(robot, gripper, pose, q_start, options.approach_steps, rng) is not None
        for pose in candidates[: options.ik_candidates]
    )


def _handle_neighbourhood(h: Handle, margin: float) -> list[tuple[NDArray[np.float64], float]]:
    """Spheres covering the handle and ``margin`` [m] around it, end caps included: where the
    fingers close, from the side or from above (the handle's hidden back and what lies behind it
    count as free there)."""
    radius = h.radius + margin
    half = 0.5 * h.length
    n = max(2, int(np.ceil(2 * half / (0.5 * radius))) + 1)
    return [(h.centre + s * h.axis, radius) for s in np.linspace(-half, half, n)]


def _empty(
    status: str,
    q_start: NDArray[np.float64],
    n: int,
    *,
    handle: str | None = None,
    scores: dict[str, HandleScore] | None = None,
    attempts: list[str] | None = None,
    seconds: dict[str, float] | None = None,
) -> GraspPlan:
    none = np.zeros((0, n))
    return GraspPlan(
        False,
        status,
        handle,
        scores or {},
        None,
        q_start,
        none,
        none,
        np.zeros(0),
        {},
        attempts or [],
        seconds or {},
    )


def plan_grasp(
    robot: RobotModel,
    tsdf_map: TsdfMap,
    detection: HandleDetection,
    q_start: NDArray[np.float64],
    *,
    surface_points: NDArray[np.float64],
    recorded_joints: NDArray[np.float64] | None = None,
    viewpoint: NDArray[np.float64] | None = None,
    table: Plane | None = None,
    views: HiddenSpace | None = None,
    options: GraspOptions | None = None,
    rng: np.random.Generator | None = None,
    geometry: ArmGeometry | None = None,
    region: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> GraspPlan:
    """Score the detected handles and plan a grasp of the best one (module docstring).

    Args:
        robot: the arm (its gripper must be known: :data:`.poses.GRIPPERS`).
        tsdf_map: the fused map.
        detection: :func:`.handles.detect_handles` on the map's surface.
        q_start: (n,) current joints [rad].
        surface_points: (N, 3) fused surface points [m] (for the observed-surface score).
        recorded_joints: (K, n) joints the arm had while recording [rad]; that space is free.
        viewpoint: (3,) camera position the handles were seen from [m].
        table: the table plane, an obstacle.
        views: the cameras the map was fused from: unknown space counts as occupied only where
            one of them looked (see :func:`.collision.map_obstacles`); None: all unknown space.
        options: :class:`GraspOptions`.
        rng: randomness of IK restarts and OMPL; default ``np.random.default_rng(0)``.
        geometry: the arm's collision shapes (default: from its URDF).
        region: (lo (3,), hi (3,)) [m]: only the map inside this box is an obstacle (see
            :func:`.collision.map_obstacles`); a caller that passes it checks the result against
            the map where the trajectory actually goes.

    Raises:
        GraspError: ``options.handle`` is not one of the detected ids, or the robot has no known gripper.
    """
    options = options or GraspOptions()
    rng = rng if rng is not None else np.random.default_rng(0)
    q_start = np.asarray(q_start, dtype=float)
    n = robot.n_joints
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    ids = [h.id for h in detection.handles]
    if options.handle is not None and options.handle not in ids:
        valid = ", ".join(ids) if ids else "none: no handle was found"
        raise GraspError(f"--handle {options.handle!r} is not a detected handle; valid ids: {valid}")
    gripper = gripper_for(robot.name, robot.has_frame)
    if not detection.found:
        return _empty(f"no handle: {detection.reason}", q_start, n, seconds=seconds)

    is_free = free_space_lookup(tsdf_map)
    base = robot.pin_model.frames[robot.pin_model.getFrameId(robot.base_frame)].placement.translation
    reachable: dict[str, bool] = {}
    candidates: dict[str, list[GraspPose]] = {}
    scores: dict[str, HandleScore] = {}
    for h in detection.handles:
        cands = grasp_candidates(
            h.centre,
            h.axis,
            h.radius,
            h.length,
            gripper,
            is_free=is_free,
            base=base,
            viewpoint=viewpoint,
            n_approaches=options.approaches,
            min_free=options.min_free,
        )
        candidates[h.id] = cands
        too_wide = h.radius > gripper.max_radius
        reachable[h.id] = not too_wide and _reachable(robot, gripper, cands, q_start, options, rng)
        scores[h.id] = handle_score(
            h.centre,
            h.axis,
            h.radius,
            h.length,
            h.inliers,
            gripper=gripper,
            is_free=is_free,
            surface_points=surface_points,
            reachable=reachable[h.id],
        )
    seconds["score"] = time.perf_counter() - t0

    by_id = {h.id: h for h in detection.handles}
    order = [options.handle] if options.handle is not None else sorted(ids, key=lambda i: -scores[i].total)

    t1 = time.perf_counter()
    transit: CollisionChecker | None = None
    attempts: list[str] = []
    for hid in order:
        h = by_id[hid]
        if h.radius > gripper.max_radius:
            attempts.append(f"{hid}: radius {h.radius * 100:.1f} cm is wider than the gripper opens")
            continue
        if not candidates[hid]:
            attempts.append(
                f"{hid}: no approach with {options.min_free:.0%} of its corridor in observed free space"
            )
            continue
        if not reachable[hid]:
            attempts.append(
                f"{hid}: no IK for the pre-grasp and approach of {min(len(candidates[hid]), options.ik_candidates)} poses tried"
            )
            continue
        if time.perf_counter() - t0 > options.time_budget:
            attempts.append(f"{hid}: not tried, the {options.time_budget:g} s budget is spent")
            break
        # The path to the pre-grasp avoids the whole map, the handle included; only the straight
        # approach may enter the handle's neighbourhood (its unseen back, where the fingers go).
        if transit is None:
            obstacles = map_obstacles(
                tsdf_map,
                cell=max(options.cell, float(tsdf_map.voxel_size)),
                free_configurations=recorded_joints,
                robot=geometry or robot,
                table=table,
                views=views,
                region=region,
            )
            transit = CollisionChecker(robot, geometry, obstacles, padding=options.padding)
            geometry = transit.geometry
            if not transit.is_free(q_start):
                attempts.append(f"the start configuration is in collision ({transit.first_contact(q_start)})")
                break
        near = obstacles.carved(_handle_neighbourhood(h, options.handle_margin))
        approach = CollisionChecker(robot, geometry, near, padding=options.padding)
        # Poses where the hand itself would be in the map are dropped before any IK.
        clear = [g for g in candidates[hid] if _hand_clear(obstacles, near, gripper, g)]
        if not clear:
            attempts.append(
                f"{hid}: the hand meets the map at every one of {len(candidates[hid])} grasp poses"
            )
            continue
        plan = _plan_handle(robot, gripper, transit, approach, h, clear, q_start, options, rng, t0, attempts)
        if plan is not None:
            path, reach, status = plan
            seconds["plan"] = time.perf_counter() - t1
            traj = np.vstack([path, reach.approach[1:]])
            t_s = time_path(robot, traj, gripper.tcp_frame, gripper.speed)
            contacts = trajectory_contacts(transit, path, options.path.resolution) + trajectory_contacts(
                approach, reach.approach, options.path.resolution
            )
            checks = {
                "map_collision_free": not contacts,
                "within_joint_limits": bool(all(robot.limits.contains(q) for q in traj)),
                "handle_between_fingers": bool(
                    between_fingers(
                        robot.T_world_frame(reach.approach[-1], gripper.tcp_frame),
                        h.centre,
                        h.axis,
                        h.radius,
                        h.length,
                        gripper,
                    )
                ),
                "ik_position_error_m": reach.position_error,
                "ik_rotation_error_rad": reach.rotation_error,
                "obstacle_cells": int(obstacles.cell_centres().shape[0]),
                "collision_checks": transit.checks + approach.checks,
            }
            attempts.append(f"{hid}: {status}")
            seconds["total"] = time.perf_counter() - t0
            return GraspPlan(
                found=True,
                status="planned",
                handle=hid,
                scores=scores,
                pose=reach.pose,
                q_start=q_start,
                path=path,
                approach=reach.approach,
                t_s=t_s,
                checks=checks,
                attempts=attempts,
                seconds=seconds,
                obstacles=obstacles,
            )
    seconds["plan"] = time.perf_counter() - t1
    seconds["total"] = time.perf_counter() - t0
    why = "; ".join(attempts) if attempts else "nothing to try"
    return _empty(
        f"no grasp: {why}",
        q_start,
        n,
        handle=order[0] if order else None,
        scores=scores,
        attempts=attempts,
        seconds=seconds,
    )


def _hand_clear(obstacles: Obstacles, near: Obstacles, gripper: Gripper, pose: GraspPose) -> bool:
    """Whether the open hand's body stays out of the occupied cells at the grasp, the pre-grasp and
    halfway between: the fingers out of ``near`` (the handle's neighbourhood carved), the palm out
    of ``obstacles`` (the whole map). The carve is for the fingers: what is unseen beyond the
    handle's ends (a spray can's cap above the part detected) is where a palm coming down lands."""
    T = pose.T_world_tcp.copy()
    for s in (0.0, 0.5, 1.0):
        T[:3, 3] = (1 - s) * pose.T_world_tcp[:3, 3] + s * pose.T_world_pregrasp[:3, 3]
        if obstacles.occupied(gripper.body_points(T, parts=slice(0, 1))).any():
            return False
        if near.occupied(gripper.body_points(T, parts=slice(1, None))).any():
            return False
    return True


def _approach_is_free(checker: CollisionChecker, reach: _Reach, resolution: float) -> str | None:
    """None when the straight approach is collision-free, else what it hits."""
    blocked = next((q for q in reach.approach if not checker.is_free(q)), None)
    if blocked is not None:
        return f"approach blocked ({checker.first_contact(blocked)})"
    if not all(checker.segment_is_free(a, b, resolution) for a, b in itertools.pairwise(reach.approach)):
        return "approach blocked between IK points"
    return None


def _plan_handle(
    robot: RobotModel,
    gripper: Gripper,
    transit: CollisionChecker,
    approach: CollisionChecker,
    h: Handle,
    candidates: list[GraspPose],
    q_start: NDArray[np.float64],
    options: GraspOptions,
    rng: np.random.Generator,
    t0: float,
    attempts: list[str],
) -> tuple[NDArray[np.float64], _Reach, str] | None:
    """The first candidate, best first, whose straight approach is free (``approach``: the map with
    the handle's neighbourhood carved) and whose pre-grasp OMPL reaches (``transit``: the whole map).

    IK starts from the current joints; when that solution's approach collides, up to
    ``options.ik_retries`` more start from random joints: the arm's redundancy often has another
    elbow that clears the obstacle.
    """
    reasons: list[str] = []
    for pose in candidates[: options.ik_candidates]:
        seeds = [q_start] + [robot.limits.sample(rng) for _ in range(options.ik_retries)]
        for seed in seeds:
            if time.perf_counter() - t0 > options.time_budget:
                reasons.append(f"the {options.time_budget:g} s budget is spent")
                attempts.append(f"{h.id}: no collision-free grasp: " + "; ".join(dict.fromkeys(reasons)))
                return None
            reach = _reach(robot, gripper, pose, seed, options.approach_steps, rng)
            if reach is None:
                if seed is q_start:
                    break  # IK already restarted from random joints inside solve_ik
                continue
            why = _approach_is_free(approach, reach, options.path.resolution)
            if why is not None:
                reasons.append(why)
                continue
            left = options.time_budget - (time.perf_counter() - t0)
            path_options = replace(options.path, time_budget=max(0.05, min(options.path.time_budget, left)))
            result = plan_path(transit, q_start, reach.approach[0], path_options, rng)
            if result.found:
                return result.path, reach, result.status
            reasons.append(result.status)
    attempts.append(
        f"{h.id}: no collision-free grasp: " + ("; ".join(dict.fromkeys(reasons)) or "no reachable pose")
    )
    return None


def table_plane(points: NDArray[np.float64], rng: np.random.Generator) -> Plane | None:
    """The table of a fused surface (N, 3) [m] as Alg. 1 finds it (on a 1 cm voxel filter), or None."""
    import open3d as o3d

    from ..frontiers import FrontierOptions
    from ..frontiers.extract import find_table

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    pts = np.asarray(cloud.voxel_down_sample(0.01).points)
    if len(pts) < 30:
        return None
    return find_table(pts, FrontierOptions(), rng, np.array([0.0, 0.0, 1.0]))


def find_and_plan_grasp(
    robot: RobotModel,
    tsdf_map: TsdfMap,
    points: NDArray[np.float64],
    normals: NDArray[np.float64] | None,
    T_world_camera: NDArray[np.float64],
    joints: NDArray[np.float64],
    intrinsics: Intrinsics,
    *,
    surface_mesh: o3d.geometry.TriangleMesh | None = None,
    handle_options: HandleOptions | None = None,
    options: GraspOptions | None = None,
    rng: np.random.Generator | None = None,
) -> tuple[HandleDetection, GraspPlan, Plane | None]:
    """The grasp stage on a fused map: detect handles on its surface, find the table, plan a grasp
    from the last recorded joints.

    Args:
        robot: the arm.
        tsdf_map: the fused map.
        points, normals: (N, 3) the map's surface points [m] and unit normals (or None).
        T_world_camera: (F, 4, 4) the fused frames' camera poses [m].
        joints: (F, n) the fused frames' joints [rad]; the last ones are the start.
        intrinsics: the depth camera's.
        surface_mesh: the map's surface mesh (``TsdfMap.mesh()``, the fuse stage's ``mesh.ply``);
            made from the map when not given.
        handle_options, options: detector and planner settings.
        rng: randomness of the detector, RANSAC, IK restarts and OMPL; default seeded 0.

    Returns:
        The detection, the grasp plan and the table plane used as an obstacle.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    # The map's free space tells handles from edges: a handle has free space behind it.
    detection = detect_handles(
        points, normals, handle_options or HandleOptions(), rng, is_free=free_space_lookup(tsdf_map)
    )
    table = table_plane(points, rng)
    plan = plan_grasp(
        robot,
        tsdf_map,
        detection,
        joints[-1],
        surface_points=points,
        recorded_joints=joints,
        viewpoint=T_world_camera[-1][:3, 3],
        table=table,
        views=CameraViews.spread(
            T_world_camera, intrinsics, surface_mesh if surface_mesh is not None else tsdf_map.mesh()
        ),
        options=options,
        rng=rng,
    )
    return detection, plan, table
