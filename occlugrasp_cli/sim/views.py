"""Views that see the handles: camera poses the arm can reach from which a graspable's handle shows.

:func:`handle_views` searches, for each graspable object, camera positions on a partial sphere
around its handle (distance, elevation, and azimuth over the half facing the robot base), the
camera looking at the handle centre. A candidate is kept when

- the camera is outside every object and at least ``clearance`` from the scene meshes;
- IK (camera position + viewing axis, roll free) reaches it within the joint limits, and the
  arm (its links' origins and the segments between them, the hand and the camera) keeps
  ``clearance`` from the meshes;
- the depth image at that pose shows at least ``min_pixels`` handle pixels within the depth
  range, and at least ``min_fraction`` of the pixels the handle would cover were nothing in front
  of it (so the handle's front side shows, not only a rim above an occluder).

Candidates are screened on a quarter-resolution render before IK; the kept view is checked at
full resolution. :class:`Clearance` measures distances of the arm and camera to the scene
meshes along joint paths (used for the transits of the ``reveal`` motion too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from .. import checks
from ..errors import SimError
from ..robot import IKOptions, RobotModel, look_at, solve_ik
from ..session.depth import Intrinsics
from .geometry import inside_part, scene_meshes
from .render import DepthRenderer, NoiseModel
from .scene import Scene
from .world import SimWorld

__all__ = ["Clearance", "HandleView", "ViewOptions", "handle_views"]

_SCREEN_FACTOR = 4  # screening renders at 1/4 of the camera's width and height
_PREFER_WITHIN = 0.5  # views with ≥ this share of the most handle pixels count as equally good
_IK_STEPS = 6  # IK steps from the start camera pose to a candidate view
_IK_STEP = IKOptions(
    axis_only=True, position_tolerance=2e-3, rotation_tolerance=1e-2, restarts=0, margin=1e-3
)


@dataclass(frozen=True)
class ViewOptions:
    """Settings of :func:`handle_views` (and the clearance the ``reveal`` motion keeps).

    Attributes:
        distances: camera distances from the handle centre [m].
        elevations_deg: camera elevations above the handle centre's horizontal plane [deg].
        azimuths: number of azimuths over the half circle facing the robot base (the camera is
            between the base and the handle, up to ±80° off the line from the handle to the base).
        min_pixels: fewest handle pixels (full resolution, within the depth range) of a view.
        min_fraction: least share of the handle's unoccluded pixels that must show.
        clearance: least distance of the camera and the arm's skeleton to any scene mesh [m].
        ik_tries: most candidates (the most visible first) tried by IK per handle.
        enough: stop trying candidates of a handle once this many valid views are found.
    """

    distances: tuple[float, ...] = (0.4, 0.45, 0.5, 0.6, 0.7)
    elevations_deg: tuple[float, ...] = (15.0, 25.0, 35.0, 45.0, 50.0, 55.0, 65.0)
    azimuths: int = 13
    min_pixels: int = 400
    min_fraction: float = 0.25
    clearance: float = 0.05
    ik_tries: int = 400
    enough: int = 8

    def __post_init__(self) -> None:
        if not self.distances:
            raise SimError("view distances must name at least one distance [m]")
        for d in self.distances:
            checks.number(d, "view distances: each", SimError, gt=0, unit="m")
        if not self.elevations_deg:
            raise SimError("view elevations_deg must name at least one elevation [deg]")
        for e in self.elevations_deg:
            checks.number(e, "view elevations_deg: each", SimError, gt=-90, lt=90, unit="deg")
        for name in ("azimuths", "min_pixels", "ik_tries", "enough"):
            checks.integer(getattr(self, name), f"view option {name}", SimError, ge=1)
        checks.number(self.min_fraction, "view option min_fraction", SimError, ge=0, le=1)
        checks.number(self.clearance, "view option clearance", SimError, ge=0, lt=0.5, unit="m")


@dataclass(frozen=True)
class HandleView:
    """A reachable camera pose that sees one graspable's handle.

    Attributes:
        handle: name of the graspable object.
        q: (n,) joint angles [rad] of the view.
        T_world_camera: (4, 4) the camera pose at ``q`` [m].
        pixels: handle pixels within the depth range in the (noise-free) depth image.
        fraction: ``pixels`` over the pixels the handle covers with nothing in front of it.
    """

    handle: str
    q: NDArray[np.float64]
    T_world_camera: NDArray[np.float64]
    pixels: int
    fraction: float = field(default=1.0)


def _arm_frames(robot: RobotModel) -> list[str]:
    """The links that the arm joints move (arm, hand, fingers), in the model's order, then the camera."""
    qa = robot.clip(np.zeros(robot.n_joints))
    qb = robot.clip(np.full(robot.n_joints, 0.7))
    frames = [
        f
        for f in robot.link_names
        if np.linalg.norm(robot.T_world_frame(qa, f)[:3, 3] - robot.T_world_frame(qb, f)[:3, 3]) > 1e-6
    ]
    if robot.camera_frame is not None:
        frames.append(robot.camera_frame)
    return frames


class Clearance:
    """Distances [m] from the camera and the arm to the meshes of a scene.

    The arm is sampled as points along the chain of link origins from its third link through the
    wrist, hand and fingers (``segment_points`` per segment), plus the camera: a skeleton, not the
    links' surfaces (a Panda link is about 6 cm thick). A point inside an object has distance 0.
    """

    def __init__(self, scene: Scene, robot: RobotModel, segment_points: int = 4) -> None:
        self.robot = robot
        self.frames = _arm_frames(robot)
        self._segment_points = segment_points
        self._raycast = o3d.t.geometry.RaycastingScene()
        for _, _, mesh in scene_meshes(scene):
            self._raycast.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        self._parts = [(p, obj.T_world_object @ p.T_object_part) for obj in scene.objects for p in obj.parts]

    def point_distance(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N,) distance of world points (N, 3) to the nearest mesh [m], 0 inside an object."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        # open3d's stubs make dtype and device of Tensor(np_array) required; they default at run time.
        query = o3d.core.Tensor(pts.astype(np.float32))  # type: ignore[call-overload]
        d = self._raycast.compute_distance(query).numpy().astype(float)
        for part, T in self._parts:
            d[inside_part(part, T, pts)] = 0.0
        return d

    def arm_points(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """(K, P, 3) arm and camera sample points [m] at joints ``q`` (K, n)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        origins = np.stack([self.robot.T_world_frame(q, f)[..., :3, 3] for f in self.frames[:-1]], axis=1)
        s = np.linspace(0.0, 1.0, self._segment_points, endpoint=False)[None, None, :, None]
        a, b = origins[:, :-1, None, :], origins[:, 1:, None, :]
        along = (a + s * (b - a)).reshape(len(q), -1, 3)
        last = self.robot.T_world_frame(q, self.frames[-1])[..., :3, 3]
        return np.concatenate([along, origins[:, -1:], last[:, None]], axis=1)

    def distance(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """(K,) least distance [m] of the arm and camera to the meshes at each of joints ``q`` (K, n)."""
        pts = self.arm_points(q)
        return self.point_distance(pts.reshape(-1, 3)).reshape(pts.shape[:2]).min(axis=1)

    def path_distance(self, a: NDArray[np.float64], b: NDArray[np.float64], step: float = 0.005) -> float:
        """Least distance [m] along the straight joint path ``a`` → ``b`` (n,), sampled every ``step`` [rad]."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        k = max(int(math.ceil(float(np.max(np.abs(b - a))) / step)), 1)
        s = np.linspace(0.0, 1.0, k + 1)[:, None]
        return float(self.distance(a + s * (b - a)).min())


class _Screen:
    """Quarter-resolution renders for screening candidates: handle pixels seen, and unoccluded."""

    def __init__(self, scene: Scene, intrinsics: Intrinsics, noise: NoiseModel) -> None:
        self.meshes = scene_meshes(scene)
        self.scene_renderer = DepthRenderer([m for _, _, m in self.meshes], intrinsics, noise)
        self.intrinsics, self.noise = intrinsics, noise
        self._alone: dict[str, DepthRenderer] = {}

    def handle_indices(self, name: str, scene: Scene) -> list[int]:
        return [k for k, (n, i, _) in enumerate(self.meshes) if n == name and scene.object(n).parts[i].handle]

    def alone(self, name: str, scene: Scene) -> DepthRenderer:
        if name not in self._alone:
            ms = [self.meshes[k][2] for k in self.handle_indices(name, scene)]
            self._alone[name] = DepthRenderer(ms, self.intrinsics, self.noise)
        return self._alone[name]


def _scaled(intr: Intrinsics, f: int) -> Intrinsics:
    # Pixel centres: u_small = (u + 0.5) / f - 0.5.
    return Intrinsics(
        max(intr.width // f, 1),
        max(intr.height // f, 1),
        intr.fx / f,
        intr.fy / f,
        (intr.cx + 0.5) / f - 0.5,
        (intr.cy + 0.5) / f - 0.5,
    )


def _candidates(
    centre: NDArray[np.float64], options: ViewOptions, rng: np.random.Generator
) -> NDArray[np.float64]:
    """(C, 3) camera positions around ``centre`` [m] on the side facing the robot base."""
    toward_base = math.atan2(-centre[1], -centre[0]) if np.hypot(centre[0], centre[1]) > 1e-9 else 0.0
    offsets = np.radians(np.linspace(-80.0, 80.0, options.azimuths)) if options.azimuths > 1 else np.zeros(1)
    # A small jitter keeps the grid off exact symmetries (e.g. a camera exactly level with an edge).
    jitter = rng.uniform(
        -0.5, 0.5, size=(len(options.distances), len(options.elevations_deg), len(offsets), 2)
    )
    out = []
    for i, d in enumerate(options.distances):
        for j, el in enumerate(options.elevations_deg):
            for k, off in enumerate(offsets):
                e = math.radians(el + 2.0 * jitter[i, j, k, 0])
                a = toward_base + off + math.radians(2.0 * jitter[i, j, k, 1])
                out.append(
                    centre + d * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
                )
    return np.asarray(out)


def _ik_from(
    robot: RobotModel, T_target: NDArray[np.float64], seed: NDArray[np.float64], q_near: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Camera IK toward ``T_target`` in steps from the camera pose at ``seed``, then pulled toward ``q_near``."""
    assert robot.camera_frame is not None
    T0 = robot.T_world_camera(seed)
    q = np.asarray(seed, dtype=float)
    found = False
    for s in np.linspace(0.0, 1.0, _IK_STEPS + 1)[1:]:
        T = np.eye(4)
        T[:3, 3] = (1 - s) * T0[:3, 3] + s * T_target[:3, 3]
        z = (1 - s) * T0[:3, 2] + s * T_target[:3, 2]
        if np.linalg.norm(z) < 1e-6:  # opposite viewing directions: no blend; jump
            z = T_target[:3, 2]
        T[:3, :3] = look_at(np.zeros(3), z / np.linalg.norm(z))[:3, :3]
        res = solve_ik(robot, robot.camera_frame, T, q, options=_IK_STEP)
        # An intermediate pose the arm can't hold is skipped (the next starts from the last held
        # one); the last step decides.
        if res.found or s == 1.0:
            found, q = res.found, np.array(res.q)
    if not found:
        return None
    # Pull the solution along the redundant directions toward q_near: re-solve from seeds part-way
    # back and keep a solution nearer to it (damped least squares alone drifts in the null space).
    frac = 0.5
    for _ in range(12):
        res = solve_ik(robot, robot.camera_frame, T_target, q + frac * (q_near - q), options=_IK_STEP)
        if res.found and np.linalg.norm(res.q - q_near) < np.linalg.norm(q - q_near) - 1e-3:
            q = np.array(res.q)
        elif frac > 0.1:
            frac *= 0.5
        else:
            break
    return q


def _ik_near(
    robot: RobotModel, T_target: NDArray[np.float64], q_near: NDArray[np.float64], rng: np.random.Generator
) -> NDArray[np.float64] | None:
    """Joints (n,) putting the camera at ``T_target``'s position looking along its z, near ``q_near``; None if not found.

    The target is approached in steps from the camera pose at ``q_near`` (each solve starting at
    the last), so the arm follows the camera instead of jumping to a far branch of the redundant
    solutions (free roll, the seventh joint); a second start has the first joint turned toward
    the target (the arm's natural branch when the camera goes far sideways), and random restarts
    are the last resort. The solution nearest ``q_near`` wins.
    """
    assert robot.camera_frame is not None
    q_near = np.asarray(q_near, dtype=float)
    turned = q_near.copy()
    turned[0] = math.atan2(T_target[1, 3], T_target[0, 3])
    turned = robot.clip(turned, 1e-3)
    sols = [q for q in (_ik_from(robot, T_target, s, q_near) for s in (q_near, turned)) if q is not None]
    if not sols:
        res = solve_ik(
            robot, robot.camera_frame, T_target, q_near, options=replace(_IK_STEP, restarts=4), rng=rng
        )
        if not res.found:
            return None
        sols = [np.array(res.q)]
    return min(sols, key=lambda q: float(np.linalg.norm(q - q_near)))


def _preference(T_world_camera: NDArray[np.float64], target: NDArray[np.float64]) -> tuple[int, int]:
    """Sort key of a view of ``target`` (smaller first): the steepest in 10° bands, then the one
    most on the robot's side (in 30° bands of azimuth away from the target → base line): from
    there the camera sees the space the arm will reach through, not only the handle."""
    d = T_world_camera[:3, 3] - target
    elevation = np.degrees(np.arctan2(d[2], np.linalg.norm(d[:2])))
    toward_base = -target[:2] / (np.linalg.norm(target[:2]) or 1.0)
    cos = float(d[:2] @ toward_base) / (np.linalg.norm(d[:2]) or 1.0)
    azimuth = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return -int(elevation // 10), int(azimuth // 30)


def handle_views(
    world: SimWorld | Scene,
    robot: RobotModel | None = None,
    q0: NDArray[np.float64] | None = None,
    rng: np.random.Generator | None = None,
    options: ViewOptions | None = None,
) -> list[HandleView]:
    """One view per graspable object of the world, in the scene's object order.

    Args:
        world: the simulated world, or a trial scene (a :class:`SimWorld` is made of it).
        robot: the arm with the scene's camera mounted; default the world's.
        q0: (n,) joint angles the views should be close to [rad]; default the scene's start joints.
        rng: jitter of the candidate grid and IK restarts; default ``np.random.default_rng(0)``.
        options: the search; default ``ViewOptions()``.

    Returns:
        For each graspable, among its valid views with at least half the most handle pixels,
        the steepest (in 10° bands: from above the camera also sees the free space a grasp needs
        around the handle), then the one most on the robot's side (30° bands of azimuth), then the
        one nearest ``q0`` in joint space (shorter transits).

    Raises:
        SimError: a graspable has no valid view (naming it, with how many candidates got how far).
    """
    world = world if isinstance(world, SimWorld) else SimWorld(world)
    robot = world.robot if robot is None else robot
    if robot.camera_frame is None:
        raise SimError("handle views need the robot's camera frame")
    scene = world.scene
    q0 = scene.start_joints if q0 is None else np.asarray(q0, dtype=float)
    rng = np.random.default_rng(0) if rng is None else rng
    options = ViewOptions() if options is None else options
    cam = scene.camera
    noise = NoiseModel(kind="none", min_range=cam.min_range, max_range=cam.max_range)
    screen = _Screen(scene, _scaled(cam.intrinsics, _SCREEN_FACTOR), noise)
    full = _Screen(scene, cam.intrinsics, noise)
    clearance = Clearance(scene, robot)

    names: list[str] = []
    for h in scene.handles():
        if h.object not in names:
            names.append(h.object)
    views = []
    for name in names:
        centre = np.mean([h.centre for h in scene.handles() if h.object == name], axis=0)
        scored, note = _screened(name, centre, scene, screen, clearance, options, rng)
        found: list[HandleView] = []
        for _, T in scored[: options.ik_tries]:
            view = _view(name, T, scene, robot, full, clearance, q0, rng, options)
            if view is not None:
                found.append(view)
                if len(found) >= options.enough:
                    break
        if not found:
            raise SimError(
                f"scene {scene.name}: no camera view of the handle of '{name}' (the arm can't reach a "
                f"pose clear of the objects that shows ≥ {options.min_pixels} px and "
                f"≥ {options.min_fraction:.0%} of it; {note})"
            )
        most = max(v.pixels for v in found)
        good = [v for v in found if v.pixels >= _PREFER_WITHIN * most]
        views.append(
            min(
                good,
                key=lambda v: (
                    *_preference(v.T_world_camera, centre),
                    float(np.linalg.norm(v.q - q0)),
                    -v.pixels,
                ),
            )
        )
    return views


def _screened(
    name: str,
    centre: NDArray[np.float64],
    scene: Scene,
    screen: _Screen,
    clearance: Clearance,
    options: ViewOptions,
    rng: np.random.Generator,
) -> tuple[list[tuple[int, NDArray[np.float64]]], str]:
    """Candidate camera poses looking at ``centre`` that the low-resolution screen shows enough of
    handle ``name`` from, best first, as (screen pixels, T_world_camera); and a note of how many."""
    screen_min = options.min_pixels / _SCREEN_FACTOR**2
    cands = _candidates(centre, options, rng)
    cands = cands[clearance.point_distance(cands) >= options.clearance]
    idx = screen.handle_indices(name, scene)
    scored = []
    for p in cands:
        T = look_at(p, centre)
        seen = int(screen.scene_renderer.visible_counts(T)[idx].sum())
        alone = int(screen.alone(name, scene).visible_counts(T).sum())
        if alone and seen >= 0.7 * screen_min and seen >= 0.9 * options.min_fraction * alone:
            scored.append((seen, T))
    # Steep views first (10° bands), then the most handle pixels: from above, the camera also
    # sees the space around the handle that a grasp needs, not only the handle itself.
    scored.sort(key=lambda s: (*_preference(s[1], centre), -s[0]))  # stable: ties keep the grid order
    note = f"{len(cands)} candidate positions clear of the objects, {len(scored)} seeing the handle"
    return scored, note


def _view(
    name: str,
    T: NDArray[np.float64],
    scene: Scene,
    robot: RobotModel,
    full: _Screen,
    clearance: Clearance,
    q0: NDArray[np.float64],
    rng: np.random.Generator,
    options: ViewOptions,
) -> HandleView | None:
    """The view of handle ``name`` the arm reaches near camera pose ``T``, if it is clear of the
    objects and shows enough of the handle at full resolution."""
    q = _ik_near(robot, T, q0, rng)
    if q is None or clearance.distance(q[None])[0] < options.clearance:
        return None
    T_wc = robot.T_world_camera(q)
    pixels = int(full.scene_renderer.visible_counts(T_wc)[full.handle_indices(name, scene)].sum())
    alone = int(full.alone(name, scene).visible_counts(T_wc).sum())
    fraction = pixels / alone if alone else 0.0
    if pixels < options.min_pixels or fraction < options.min_fraction:
        return None
    return HandleView(name, q, T_wc, pixels, fraction)
