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

import contextlib
import itertools
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane
from ..mapping import TsdfMap
from ..robot import RobotModel
from ..robot.collision import ArmGeometry
from ..session import Intrinsics
from .checker import CollisionChecker, trajectory_contacts
from .handles import Handle, HandleDetection, HandleOptions, detect_handles
from .obstacles import Obstacles, map_obstacles
from .paths import plan_path, time_path
from .plan import GraspOptions, GraspPlan
from .poses import GraspError, GraspPose, Gripper, between_fingers, grasp_candidates, gripper_for
from .reach import Reach, approach_ik, hand_clear, handle_neighbourhood
from .score import HandleScore, free_space_lookup, handle_score
from .table import table_plane
from .views import CameraViews, HiddenSpace

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["GraspOptions", "GraspPlan", "find_and_plan_grasp", "plan_grasp", "table_plane"]

_handle_neighbourhood = handle_neighbourhood  # the name live/loop.py imports from here
_LEAST_PATH_BUDGET = 0.05  # [s] OMPL time a pre-grasp gets even when the grasp's budget is almost spent


@dataclass
class _Search:
    """One run of :func:`plan_grasp`: what its steps share, and the attempts they report."""

    robot: RobotModel
    gripper: Gripper
    q_start: NDArray[np.float64]
    options: GraspOptions
    rng: np.random.Generator
    t0: float  # when the run started [s, perf_counter]: the time budget counts from it
    attempts: list[str] = field(default_factory=list)
    clock: dict[str, float] = field(default_factory=dict)  # [s] per step (GraspPlan.seconds)
    # Reaches found with no restart, by (id of the pose, seed bytes): the poses live as long as the run.
    known: dict[tuple[int, bytes], Reach | None] = field(default_factory=dict)

    @contextlib.contextmanager
    def timed(self, step: str) -> Iterator[None]:
        """Add the time the block takes to ``clock[step]``."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.clock[step] = self.clock.get(step, 0.0) + time.perf_counter() - t

    def spent(self) -> bool:
        """Whether the run is over its time budget."""
        return time.perf_counter() - self.t0 > self.options.time_budget

    def reach(self, pose: GraspPose, q_seed: NDArray[np.float64]) -> Reach | None:
        """IK for ``pose``'s pre-grasp from ``q_seed`` and along its approach, or None.

        An answer found without drawing from ``rng`` (no restart) is what the same call gives
        again: it is kept, and the planning of a handle reuses what its scoring found."""
        key = (id(pose), np.asarray(q_seed, dtype=float).tobytes())
        if key in self.known:
            return self.known[key]
        o = self.options
        state = self.rng.bit_generator.state
        qs = approach_ik(
            self.robot,
            self.gripper,
            pose,
            q_seed,
            o.approach_steps,
            self.rng,
            pregrasp_ik=o.pregrasp_ik,
            step_ik=o.step_ik,
        )
        found = None if qs is None else Reach.of(self.robot, self.gripper, pose, qs)
        if self.rng.bit_generator.state == state:
            self.known[key] = found
        return found


class _Found(NamedTuple):
    """A planned handle: the transit ``path`` (K, n) [rad], its ``reach`` and OMPL's ``status``,
    with the checkers and map obstacles it was planned against."""

    handle: Handle
    path: NDArray[np.float64]
    reach: Reach
    status: str
    transit: CollisionChecker
    approach: CollisionChecker
    obstacles: Obstacles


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
            one of them looked (see :func:`.obstacles.map_obstacles`); None: all unknown space.
        options: :class:`GraspOptions`.
        rng: randomness of IK restarts and OMPL; default ``np.random.default_rng(0)``.
        geometry: the arm's collision shapes (default: from its URDF).
        region: (lo (3,), hi (3,)) [m]: only the map inside this box is an obstacle (see
            :func:`.obstacles.map_obstacles`); a caller that passes it checks the result against
            the map where the trajectory actually goes.

    Raises:
        GraspError: ``options.handle`` is not one of the detected ids, or the robot has no known gripper.
    """
    options = options or GraspOptions()
    q_start = np.asarray(q_start, dtype=float)
    rng = rng if rng is not None else np.random.default_rng(0)
    _check_handle(options.handle, detection)
    search = _Search(
        robot, gripper_for(robot.name, robot.has_frame), q_start, options, rng, time.perf_counter()
    )
    if not detection.found:
        return GraspPlan.empty(f"no handle: {detection.reason}", q_start, robot.n_joints)
    with search.timed("score"):
        candidates, reachable, scores = _score_handles(search, tsdf_map, detection, surface_points, viewpoint)
    by_id = {h.id: h for h in detection.handles}
    order = [options.handle] if options.handle is not None else sorted(by_id, key=lambda i: -scores[i].total)

    def whole_map() -> Obstacles:  # built once a handle gets that far
        cell = max(options.cell, float(tsdf_map.voxel_size))
        arm = geometry or robot
        return map_obstacles(
            tsdf_map,
            cell=cell,
            free_configurations=recorded_joints,
            robot=arm,
            table=table,
            views=views,
            region=region,
            octree=False,  # made by Obstacles.split with the first handle's carving
        )

    with search.timed("plan"):
        found = _plan_first(search, [by_id[i] for i in order], candidates, reachable, whole_map, geometry)
    if found is None:
        return _not_planned(search, order, scores)
    return _planned(search, found, scores)


def _seconds(search: _Search) -> dict[str, float]:
    """The time per step of the run so far [s] (:attr:`GraspPlan.seconds`), the total last."""
    return {**search.clock, "total": time.perf_counter() - search.t0}


def _not_planned(search: _Search, order: list[str], scores: dict[str, HandleScore]) -> GraspPlan:
    """The plan when no handle in ``order`` could be grasped: why, handle by handle."""
    why = "; ".join(search.attempts) if search.attempts else "nothing to try"
    return GraspPlan.empty(
        f"no grasp: {why}",
        search.q_start,
        search.robot.n_joints,
        handle=order[0] if order else None,
        scores=scores,
        attempts=search.attempts,
        seconds=_seconds(search),
    )


def _planned(search: _Search, found: _Found, scores: dict[str, HandleScore]) -> GraspPlan:
    """The plan of a handle grasped, checked (:func:`_verified`) and timed."""
    with search.timed("verify"):
        t_s, checks = _verified(search, found)
    search.attempts.append(f"{found.handle.id}: {found.status}")
    return GraspPlan(
        found=True,
        status="planned",
        handle=found.handle.id,
        scores=scores,
        pose=found.reach.pose,
        q_start=search.q_start,
        path=found.path,
        approach=found.reach.approach,
        t_s=t_s,
        checks=checks,
        attempts=search.attempts,
        seconds=_seconds(search),
        obstacles=found.obstacles,
    )


def _check_handle(handle: str | None, detection: HandleDetection) -> None:
    """Refuse a ``handle`` asked for that is not one of the detected ids."""
    ids = [h.id for h in detection.handles]
    if handle is not None and handle not in ids:
        valid = ", ".join(ids) if ids else "none: no handle was found"
        raise GraspError(f"--handle {handle!r} is not a detected handle; valid ids: {valid}")


def _score_handles(
    search: _Search,
    tsdf_map: TsdfMap,
    detection: HandleDetection,
    surface_points: NDArray[np.float64],
    viewpoint: NDArray[np.float64] | None,
) -> tuple[dict[str, list[GraspPose]], dict[str, bool], dict[str, HandleScore]]:
    """Per handle id: its grasp poses (best first), whether IK reaches one of them, its score."""
    robot, gripper, options = search.robot, search.gripper, search.options
    is_free = free_space_lookup(tsdf_map)
    base = robot.pin_model.frames[robot.pin_model.getFrameId(robot.base_frame)].placement.translation
    candidates: dict[str, list[GraspPose]] = {}
    reachable: dict[str, bool] = {}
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
        reachable[h.id] = not too_wide and any(
            search.reach(pose, search.q_start) is not None for pose in cands[: options.ik_candidates]
        )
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
    return candidates, reachable, scores


def _skip(search: _Search, h: Handle, candidates: list[GraspPose], reachable: bool) -> str | None:
    """Why handle ``h`` can't be grasped before any collision check, or None."""
    options = search.options
    if h.radius > search.gripper.max_radius:
        return f"radius {h.radius * 100:.1f} cm is wider than the gripper opens"
    if not candidates:
        return f"no approach with {options.min_free:.0%} of its corridor in observed free space"
    if not reachable:
        tried = min(len(candidates), options.ik_candidates)
        return f"no IK for the pre-grasp and approach of {tried} poses tried"
    return None


def _plan_first(
    search: _Search,
    handles: list[Handle],
    candidates: dict[str, list[GraspPose]],
    reachable: dict[str, bool],
    whole_map: Callable[[], Obstacles],
    geometry: ArmGeometry | None,
) -> _Found | None:
    """The first of ``handles`` with a collision-free grasp; the others' attempts are noted."""
    robot, options = search.robot, search.options
    transit: CollisionChecker | None = None
    for h in handles:
        why = _skip(search, h, candidates[h.id], reachable[h.id])
        if why is not None:
            search.attempts.append(f"{h.id}: {why}")
            continue
        if search.spent():
            search.attempts.append(f"{h.id}: not tried, the {options.time_budget:g} s budget is spent")
            break
        # The path to the pre-grasp avoids the whole map, the handle included; only the straight
        # approach may enter the handle's neighbourhood (its unseen back, where the fingers go).
        spheres = handle_neighbourhood(h, options.handle_margin)
        if transit is None:
            with search.timed("obstacles"):
                bare = whole_map()
                for step, took in bare.steps.items():
                    search.clock[f"obstacles.{step}"] = took
                with search.timed("obstacles.octree"):  # the whole map's and the carved one's
                    obstacles, near = bare.split(spheres)
                transit = CollisionChecker(robot, geometry, obstacles, padding=options.padding)
            geometry = transit.geometry
            if not transit.is_free(search.q_start):
                contact = transit.first_contact(search.q_start)
                search.attempts.append(f"the start configuration is in collision ({contact})")
                break
        else:
            with search.timed("carve"):
                near = obstacles.carved(spheres)
        approach = CollisionChecker(robot, geometry, near, padding=options.padding)
        # Poses where the hand itself would be in the map are dropped before any IK.
        with search.timed("hand"):
            clear = [g for g in candidates[h.id] if hand_clear(obstacles, near, search.gripper, g)]
        if not clear:
            search.attempts.append(
                f"{h.id}: the hand meets the map at every one of {len(candidates[h.id])} grasp poses"
            )
            continue
        planned = _plan_handle(search, transit, approach, h, clear)
        if planned is not None:
            path, reach, status = planned
            return _Found(h, path, reach, status, transit, approach, obstacles)
    return None


def _approach_is_free(checker: CollisionChecker, reach: Reach, resolution: float) -> str | None:
    """None when the straight approach is collision-free, else what it hits."""
    blocked = next((q for q in reach.approach if not checker.is_free(q)), None)
    if blocked is not None:
        return f"approach blocked ({checker.first_contact(blocked)})"
    if not all(checker.segment_is_free(a, b, resolution) for a, b in itertools.pairwise(reach.approach)):
        return "approach blocked between IK points"
    return None


def _plan_handle(
    search: _Search,
    transit: CollisionChecker,
    approach: CollisionChecker,
    h: Handle,
    candidates: list[GraspPose],
) -> tuple[NDArray[np.float64], Reach, str] | None:
    """The first candidate, best first, whose straight approach is free (``approach``: the map with
    the handle's neighbourhood carved) and whose pre-grasp OMPL reaches (``transit``: the whole map).

    IK starts from the current joints; when that solution's approach collides, up to
    ``options.ik_retries`` more start from random joints: the arm's redundancy often has another
    elbow that clears the obstacle.
    """
    robot, options, rng, q_start = search.robot, search.options, search.rng, search.q_start
    reasons: list[str] = []
    for pose in candidates[: options.ik_candidates]:
        seeds = [q_start] + [robot.limits.sample(rng) for _ in range(options.ik_retries)]
        for seed in seeds:
            if search.spent():
                reasons.append(f"the {options.time_budget:g} s budget is spent")
                search.attempts.append(
                    f"{h.id}: no collision-free grasp: " + "; ".join(dict.fromkeys(reasons))
                )
                return None
            with search.timed("ik"):
                reach = search.reach(pose, seed)
            if reach is None:
                if seed is q_start:
                    break  # IK already restarted from random joints inside solve_ik
                continue
            with search.timed("approach"):
                why = _approach_is_free(approach, reach, options.path.resolution)
            if why is not None:
                reasons.append(why)
                continue
            left = options.time_budget - (time.perf_counter() - search.t0)
            budget = max(_LEAST_PATH_BUDGET, min(options.path.time_budget, left))
            with search.timed("path"):
                result = plan_path(
                    transit, q_start, reach.approach[0], replace(options.path, time_budget=budget), rng
                )
            if result.found:
                return result.path, reach, result.status
            reasons.append(result.status)
    search.attempts.append(
        f"{h.id}: no collision-free grasp: " + ("; ".join(dict.fromkeys(reasons)) or "no reachable pose")
    )
    return None


def _verified(search: _Search, found: _Found) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """The whole trajectory's times (K + A - 1,) [s] and what was checked on it (:attr:`GraspPlan.checks`)."""
    robot, gripper, h, reach = search.robot, search.gripper, found.handle, found.reach
    resolution = search.options.path.resolution
    traj = np.vstack([found.path, reach.approach[1:]])
    t_s = time_path(robot, traj, gripper.tcp_frame, gripper.speed)
    contacts = trajectory_contacts(found.transit, found.path, resolution) + trajectory_contacts(
        found.approach, reach.approach, resolution
    )
    T_world_tcp = robot.T_world_frame(reach.approach[-1], gripper.tcp_frame)
    checks = {
        "map_collision_free": not contacts,
        "within_joint_limits": bool(all(robot.limits.contains(q) for q in traj)),
        "handle_between_fingers": bool(
            between_fingers(T_world_tcp, h.centre, h.axis, h.radius, h.length, gripper)
        ),
        "ik_position_error_m": reach.position_error,
        "ik_rotation_error_rad": reach.rotation_error,
        "obstacle_cells": int(found.obstacles.cell_centres().shape[0]),
        "collision_checks": found.transit.checks + found.approach.checks,
    }
    return t_s, checks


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
