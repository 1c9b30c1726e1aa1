"""What a trial of a scene allows, judged from the truth: which graspables the start view shows, and
whether an oracle that knows the whole scene can grasp each one.

:func:`start_view_pixels` renders the trial from the camera at the start joints and counts, per
graspable object, the pixels whose first hit is one of its parts (any part, not only the handle;
every hit, not only those within the depth range: a hidden object is then hidden by the geometry,
not by a range cut or sensor noise that the next frame may not repeat).

:func:`oracle_grasp` looks for a grasp of one graspable's true handle as the loop would make it,
with everything known:

1. grasp poses around the true handle (:func:`~occlugrasp_cli.grasping.grasp_candidates`), the
   approach corridor judged on the true free space (``free_margin`` from every object), and the
   open hand at the pre-grasp, half way and at the grasp outside every object;
2. IK for the pre-grasp and the straight approach (:func:`~occlugrasp_cli.grasping.approach_ik`),
   and the hand's reach ``reach_margin`` beyond the grasp along the approach (a handle at the very
   edge of the arm's reach is a bad test case: the loop grasps from a map, not from the truth);
3. the true handle between the fingers at the grasp, and the approach collision-free against
   the true objects with the arm ``padding`` away from them, the target's handle excepted (the
   open fingers straddle it, as :class:`~occlugrasp_cli.sim.judge.GraspJudge` allows);
4. an OMPL path (:func:`~occlugrasp_cli.grasping.plan_path`) from the start joints to the
   pre-grasp, ``padding`` away from every true object, the target included.

The objects are the judge's own collision shapes (boxes and cylinders exactly), so the oracle
checks what the judge will judge. The first candidate that passes every step is the answer.
Removing objects only frees space, so a grasp found with every object present stays valid after
others are taken away (the loop returns the arm to the start joints after each grasp).
"""

from __future__ import annotations

import functools
import itertools
import time
from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from .. import checks
from ..errors import SimError
from ..grasping import (
    CollisionChecker,
    GraspPose,
    Gripper,
    Obstacles,
    PathOptions,
    approach_ik,
    between_fingers,
    grasp_candidates,
    gripper_for,
    plan_path,
)
from ..robot import ArmGeometry, IKOptions, RobotModel, builtin_robot, solve_ik
from .geometry import part_mesh, scene_meshes

# The judge's collision shapes: the oracle must check exactly what the judge judges.
from .judge import _object_obstacles
from .render import DepthRenderer, NoiseModel
from .scene import Handle, Scene
from .world import check_seed

__all__ = [
    "OracleGrasp",
    "OracleOptions",
    "ViewPixels",
    "oracle_grasp",
    "seeded_trial",
    "start_view_pixels",
]

# IK of the pose beyond the grasp (the reach margin), as tight as the grasp's own pre-grasp IK.
_REACH_IK = IKOptions(position_tolerance=2e-3, rotation_tolerance=1e-2, restarts=2, max_iterations=150)


def seeded_trial(scene: Scene, seed: int) -> Scene:
    """Trial ``seed`` of ``scene``: the draw of ``sim:NAME?seed=N`` and ``sim record --seed N``."""
    return scene.perturbed(np.random.default_rng(check_seed(seed, "trial seed")))


class ViewPixels(NamedTuple):
    """Pixels of one graspable object in a view.

    Attributes:
        seen: pixels whose first hit is one of the object's parts, the whole scene present.
        alone: pixels the object would cover were it alone in the scene (0: out of the view, so
            ``seen == 0`` says nothing about occluders; -1: not counted).
    """

    seen: int
    alone: int


def _robot(scene: Scene) -> RobotModel:
    return builtin_robot(scene.robot).with_camera(
        scene.mount.parent, scene.mount.T_parent_camera, name=scene.mount.frame
    )


@functools.lru_cache(maxsize=4)
def _geometry(robot_name: str) -> ArmGeometry:
    # The arm's shapes hang on its links; the camera frame a scene adds comes after them, so the
    # shapes of the bare arm serve every mount (CollisionChecker relies on the same).
    return ArmGeometry.from_robot(builtin_robot(robot_name))


def start_view_pixels(
    scene: Scene, q: NDArray[np.float64] | None = None, *, alone: bool = True
) -> dict[str, ViewPixels]:
    """Pixels of every graspable object seen from the camera at joints ``q`` (n,) [rad] (default:
    the scene's start joints), exact ray casts, no noise and no range limits (module docstring).

    ``alone=False`` skips the render per graspable that counts :attr:`ViewPixels.alone` (then -1).
    """
    robot = _robot(scene)
    q = scene.start_joints if q is None else np.asarray(q, dtype=float)
    T = robot.T_world_camera(q)
    meshes = scene_meshes(scene)
    owner = [name for name, _, _ in meshes]
    noise = NoiseModel(kind="none")
    hits = DepthRenderer([m for _, _, m in meshes], scene.camera.intrinsics, noise).cast(T).geometry
    counts = np.bincount(hits[hits >= 0], minlength=len(meshes))
    out: dict[str, ViewPixels] = {}
    for obj in scene.objects:
        if obj.role != "graspable":
            continue
        own = [k for k, name in enumerate(owner) if name == obj.name]
        n_alone = -1
        if alone:
            cast = DepthRenderer([meshes[k][2] for k in own], scene.camera.intrinsics, noise).cast(T)
            n_alone = int(np.count_nonzero(cast.geometry >= 0))
        out[obj.name] = ViewPixels(int(counts[own].sum()), n_alone)
    return out


@dataclass(frozen=True)
class OracleOptions:
    """Settings of :func:`oracle_grasp`.

    Attributes:
        approaches: approach directions around the handle's axis (two hand orientations each, side
            grasps level and tilted down, and half as many grasps from above).
        padding: distance [m] the arm keeps from every true object (the judge counts contact at 0;
            the loop plans on a map of 1 cm cells).
        free_margin: distance [m] from every true object of a free approach-corridor probe.
        reach_margin: how far [m] beyond the grasp, along the approach, the hand must reach too.
        approach_steps: IK points along the straight approach.
        ik_retries: IK solutions from random joints tried for a candidate whose first solution
            fails (as the loop's grasp planner does).
        max_candidates: most candidate poses tried with IK, best-scored first.
        path: the OMPL search from the start joints to the pre-grasp (time budget per candidate).
        check_step: largest joint step [rad] between checked states of the approach.
    """

    approaches: int = 8
    padding: float = 0.01
    free_margin: float = 0.01
    reach_margin: float = 0.03
    approach_steps: int = 5
    ik_retries: int = 3
    max_candidates: int = 48
    path: PathOptions = field(default_factory=lambda: PathOptions(time_budget=0.5))
    check_step: float = 0.01

    def __post_init__(self) -> None:
        for name, low in (("approaches", 4), ("approach_steps", 1), ("ik_retries", 0), ("max_candidates", 1)):
            checks.integer(getattr(self, name), f"oracle option {name}", SimError, ge=low)
        for name in ("padding", "free_margin", "reach_margin"):
            checks.number(getattr(self, name), f"oracle option {name}", SimError, ge=0, unit="m")
        checks.number(self.check_step, "oracle option check_step", SimError, gt=0, le=0.1, unit="rad")


@dataclass(frozen=True, eq=False)
class OracleGrasp:
    """The oracle's answer for one graspable object.

    Attributes:
        object: the graspable's name.
        found: whether a grasp exists (every step of the module docstring passed).
        reason: one line: the grasp found, or how the candidates failed (counted by the step
            that refused them, with the first collision or path failure).
        pose: the grasp pose (tool frame at the grasp and the pre-grasp) when found.
        handle: the true handle grasped when found.
        path: (K, n) joints [rad] from the start to the pre-grasp; (0, n) when not found.
        approach: (A, n) joints [rad] from the pre-grasp to the grasp; (0, n) when not found.
        candidates: candidate poses with a free corridor; tried: those tried with IK.
        seconds: time taken [s].
    """

    object: str
    found: bool
    reason: str
    pose: GraspPose | None
    handle: Handle | None
    path: NDArray[np.float64]
    approach: NDArray[np.float64]
    candidates: int
    tried: int
    seconds: float


@functools.lru_cache(maxsize=4)
def _body_points(gripper: Gripper) -> NDArray[np.float64]:
    """(K, 3) points [m] inside the open hand, in the tool frame (:meth:`Gripper.body_points`),
    2 cm apart: a screen before IK, not the collision check (that comes after IK)."""
    return gripper.body_points(np.eye(4), step=0.02)


FreeSpace = Callable[[NDArray[np.float64], float], NDArray[np.bool_]]


def _free_space(scene: Scene, skip: Collection[tuple[str, int]] = ()) -> FreeSpace:
    """(probe points (K, 3) [m], margin [m]) → whether each point is more than the margin from
    every part of ``scene`` but the (object name, part index) pairs in ``skip``.

    Boxes and cylinders by their exact signed distance; mesh parts by open3d's (slower, and only
    as good as the mesh is closed).
    """
    # (T_part_world, ("box", half size) or ("cylinder", (radius, half height)), bounding-sphere
    # centre [m], its radius [m]): parts far from all the probes are skipped.
    parts: list[tuple[NDArray[Any], str, NDArray[Any], NDArray[Any], float]] = []
    meshes = o3d.t.geometry.RaycastingScene()
    n_meshes = 0
    for obj in scene.objects:
        for i, part in enumerate(obj.parts):
            if (obj.name, i) in skip:
                continue
            T = obj.T_world_object @ part.T_object_part
            if part.shape == "box":
                assert part.size is not None
                half = 0.5 * np.asarray(part.size)
                parts.append((np.linalg.inv(T), "box", half, T[:3, 3], float(np.linalg.norm(half))))
            elif part.shape == "cylinder":
                assert part.radius is not None and part.height is not None
                dims = np.array([part.radius, 0.5 * part.height])
                parts.append((np.linalg.inv(T), "cylinder", dims, T[:3, 3], float(np.linalg.norm(dims))))
            else:
                meshes.add_triangles(
                    o3d.t.geometry.TriangleMesh.from_legacy(part_mesh(part, obj.T_world_object))
                )
                n_meshes += 1

    def is_free(points: NDArray[np.float64], margin: float) -> NDArray[np.bool_]:
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        free = np.ones(len(p), dtype=bool)
        if len(p) == 0:
            return free
        lo, hi = p.min(axis=0), p.max(axis=0)
        for T_inv, shape, dims, centre, radius in parts:
            if np.linalg.norm(np.clip(centre, lo, hi) - centre) > radius + margin:
                continue  # the part's bounding sphere is beyond every probe
            local = p @ T_inv[:3, :3].T + T_inv[:3, 3]
            if shape == "box":
                d = np.abs(local) - dims
            else:
                d = np.stack([np.hypot(local[:, 0], local[:, 1]) - dims[0], np.abs(local[:, 2]) - dims[1]], 1)
            sd = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
            free &= sd > margin
        if n_meshes:
            # open3d's stubs make dtype and device of Tensor(np_array) required; they default at run time.
            q = o3d.core.Tensor(p.astype(np.float32))  # type: ignore[call-overload]
            free &= meshes.compute_signed_distance(q).numpy() > margin
        return free

    return is_free


def _approach_contact(checker: CollisionChecker, qs: NDArray[np.float64], step: float) -> str | None:
    """What the arm touches along the approach joints (A, n) [rad], checked every ``step``; None if free."""
    for a, b in itertools.pairwise(qs):
        if not checker.segment_is_free(a, b, step):
            k = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
            for s in np.linspace(0.0, 1.0, k + 1):
                what = checker.first_contact(a + s * (b - a))
                if what is not None:
                    return what
            return "a collision"  # pragma: no cover - the segment check said so
    return None


def oracle_grasp(
    scene: Scene,
    target: str,
    rng: np.random.Generator,
    *,
    removed: Collection[str] = (),
    q_start: NDArray[np.float64] | None = None,
    options: OracleOptions | None = None,
) -> OracleGrasp:
    """A grasp of ``target``'s true handle with the true ``scene`` known (module docstring).

    Args:
        scene: one trial (already perturbed, e.g. :func:`seeded_trial`).
        target: a graspable object of the scene.
        rng: IK restarts and OMPL's seed.
        removed: objects taken out of the scene first (already grasped).
        q_start: (n,) joints [rad] the path starts from; default the scene's start joints.
        options: the search; default :class:`OracleOptions`.

    Raises:
        SimError: ``target`` is not a present graspable object of the scene.
    """
    t0 = time.perf_counter()
    opts = options if options is not None else OracleOptions()
    obj = scene.object(target)
    if obj.role != "graspable" or target in removed:
        raise SimError(f"scene {scene.name}: {target!r} is not a graspable object still in the scene")
    present = replace(scene, objects=tuple(o for o in scene.objects if o.name not in removed))
    robot = _robot(scene)
    gripper = gripper_for(robot.name, robot.has_frame)
    q0 = scene.start_joints if q_start is None else np.asarray(q_start, dtype=float)
    transit, approach_checker = _checkers(present, target, robot, opts.padding)
    free = _free_space(present)
    # The open fingers straddle the target's handle: the hand's screen leaves it out.
    free_of_others = _free_space(
        present, {(h.object, h.part) for h in present.handles() if h.object == target}
    )
    refused: Counter[str] = Counter()
    first: dict[str, str] = {}
    candidates = tried = 0
    for handle in (h for h in present.handles() if h.object == target):
        poses = grasp_candidates(
            handle.centre,
            handle.axis,
            handle.radius,
            handle.length,
            gripper,
            is_free=lambda p: free(p, opts.free_margin),
            n_approaches=opts.approaches,
        )
        candidates += len(poses)
        for pose in poses[: opts.max_candidates - tried]:
            tried += 1
            why, detail, path, qs = _try(
                robot, gripper, pose, handle, q0, transit, approach_checker, free_of_others, opts, rng
            )
            if why is None:
                kind = "from above" if pose.approach[2] < -0.9 else "from the side"
                return OracleGrasp(
                    target,
                    True,
                    f"grasp {kind} (candidate {tried} of {candidates}), path of {len(path)} waypoints",
                    pose,
                    handle,
                    path,
                    qs,
                    candidates,
                    tried,
                    time.perf_counter() - t0,
                )
            refused[why] += 1
            first.setdefault(why, detail)
    empty = np.zeros((0, robot.n_joints))
    reason = _refusal(refused, first, tried, candidates)
    return OracleGrasp(
        target, False, reason, None, None, empty, empty, candidates, tried, time.perf_counter() - t0
    )


def _checkers(
    present: Scene, target: str, robot: RobotModel, padding: float
) -> tuple[CollisionChecker, CollisionChecker]:
    """The judge's shapes as checkers: everything (transit), and all but ``target``'s handle (approach)."""
    geometry = _geometry(present.robot)
    everything = [p for o in present.objects for p in _object_obstacles(present, o.name, True)]
    but_handle = [p for o in present.objects for p in _object_obstacles(present, o.name, o.name != target)]
    return (
        CollisionChecker(robot, geometry, Obstacles(tuple(everything)), padding=padding),
        CollisionChecker(robot, geometry, Obstacles(tuple(but_handle)), padding=padding),
    )


def _refusal(refused: Counter[str], first: dict[str, str], tried: int, candidates: int) -> str:
    """Why no candidate made a grasp: each reason's count, with its first detail."""
    if candidates == 0:
        return "no grasp pose has a free approach corridor"
    parts = [f"{k} {why}" + (f" ({first[why]})" if first[why] else "") for why, k in refused.items()]
    return f"no grasp among {tried} of {candidates} candidates: " + "; ".join(parts)


def _try(
    robot: RobotModel,
    gripper: Gripper,
    pose: GraspPose,
    handle: Handle,
    q0: NDArray[np.float64],
    transit: CollisionChecker,
    approach_checker: CollisionChecker,
    free: FreeSpace,
    opts: OracleOptions,
    rng: np.random.Generator,
) -> tuple[str | None, str, NDArray[np.float64], NDArray[np.float64]]:
    """One candidate: (None, "", path, approach) if it passes, else (the step that refused it, detail, …).

    IK starts from ``q0``; when that solution fails a later step, up to ``opts.ik_retries`` more
    start from random joints, as :func:`~occlugrasp_cli.grasping.plan_grasp` does (another elbow
    often clears an obstacle).
    """
    none = np.zeros((0, robot.n_joints))
    # The open hand's palm and fingers (boxes inside its real shape) closer than the padding to an
    # object (the target's handle aside) at the pre-grasp, half way or at the grasp: no IK can
    # help (the loop's planner screens its candidates the same way).
    local = _body_points(gripper)
    R = pose.T_world_tcp[:3, :3]
    ends = np.stack(
        [
            pose.T_world_pregrasp[:3, 3],
            0.5 * (pose.T_world_pregrasp[:3, 3] + pose.T_world_tcp[:3, 3]),
            pose.T_world_tcp[:3, 3],
        ]
    )
    if not np.all(free((local @ R.T)[None] + ends[:, None], opts.padding)):
        return "hand inside an object", "", none, none
    why, detail = "no IK", ""
    for k in range(1 + opts.ik_retries):
        seed = q0 if k == 0 else robot.limits.sample(rng)
        qs = approach_ik(robot, gripper, pose, seed, opts.approach_steps, rng)
        if qs is None:
            if k == 0:
                break  # solve_ik already restarted from random joints
            continue
        # Cheap checks first: collisions and the fingers, then the reach margin (IK), the path.
        what = _approach_contact(approach_checker, qs, opts.check_step)
        if what is not None:
            why, detail = "approach collides", what
            continue
        T = robot.T_world_frame(qs[-1], gripper.tcp_frame)
        if not between_fingers(T, handle.centre, handle.axis, handle.radius, handle.length, gripper):
            why, detail = "handle not between the fingers", ""
            continue
        if opts.reach_margin > 0:
            beyond = pose.T_world_tcp.copy()
            beyond[:3, 3] += opts.reach_margin * pose.approach
            if not solve_ik(robot, gripper.tcp_frame, beyond, qs[-1], options=_REACH_IK, rng=rng).found:
                why, detail = "beyond the reach margin", ""
                continue
        result = plan_path(transit, q0, qs[0], opts.path, rng)
        if not result.found:
            why, detail = "no path", result.status
            continue
        return None, "", result.path, qs
    return why, detail, none, none
