"""Scene geometry: meshes of the parts in the world, inside tests, and the scene's sanity checks."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from ..errors import SimError
from ..transforms import invert

if TYPE_CHECKING:
    from .scene import Part, Scene

__all__ = [
    "check_overlaps",
    "check_reach",
    "check_robot",
    "inside_part",
    "part_mesh",
    "scene_meshes",
    "truth_mesh",
]

# The gripper's tool point: the frame of the hand and how far in front of it fingers close [m].
GRASP_FRAMES = {"panda": ("panda_hand", 0.1034), "pr2": ("r_gripper_palm_link", 0.18)}
_CYLINDER_RESOLUTION = 48


@functools.lru_cache(maxsize=64)
def _mesh_file(path: str) -> o3d.geometry.TriangleMesh:
    mesh = o3d.io.read_triangle_mesh(path)  # type: ignore[arg-type]  # open3d's stubs say PathLike; str works
    if len(mesh.triangles) == 0:
        raise SimError(f"{path} holds no triangles")
    return mesh


def part_mesh(part: Part, T_world_object: NDArray[np.float64]) -> o3d.geometry.TriangleMesh:
    """The part as a triangle mesh in the world frame."""
    if part.shape == "box":
        assert part.size is not None
        mesh = o3d.geometry.TriangleMesh.create_box(*part.size)
        mesh.translate(-0.5 * np.asarray(part.size))
    elif part.shape == "cylinder":
        assert part.radius is not None and part.height is not None
        mesh = o3d.geometry.TriangleMesh.create_cylinder(part.radius, part.height, _CYLINDER_RESOLUTION)
    else:
        assert part.path is not None
        mesh = o3d.geometry.TriangleMesh(_mesh_file(str(part.path)))
        mesh.scale(part.scale, center=np.zeros(3))
    mesh.transform(T_world_object @ part.T_object_part)
    mesh.compute_triangle_normals()
    return mesh


def scene_meshes(scene: Scene) -> list[tuple[str, int, o3d.geometry.TriangleMesh]]:
    """(object name, part index, world mesh) for every part of every object."""
    return [
        (obj.name, i, part_mesh(part, obj.T_world_object))
        for obj in scene.objects
        for i, part in enumerate(obj.parts)
    ]


def truth_mesh(scene: Scene) -> o3d.geometry.TriangleMesh:
    """All scene geometry merged into one world-frame mesh (``truth_mesh.ply``)."""
    out = o3d.geometry.TriangleMesh()
    for _, _, mesh in scene_meshes(scene):
        out += mesh
    out.compute_vertex_normals()
    return out


def inside_part(
    part: Part, T_world_part: NDArray[np.float64], points: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Which world points (N, 3) lie inside the part (boxes and cylinders exactly, meshes by ray parity)."""
    local = (points - T_world_part[:3, 3]) @ T_world_part[:3, :3]
    if part.shape == "box":
        assert part.size is not None
        return np.all(np.abs(local) <= 0.5 * np.asarray(part.size), axis=1)
    if part.shape == "cylinder":
        assert part.radius is not None and part.height is not None
        return (np.hypot(local[:, 0], local[:, 1]) <= part.radius) & (
            np.abs(local[:, 2]) <= 0.5 * part.height
        )
    mesh = part_mesh(part, T_world_part @ invert(part.T_object_part))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    # open3d's stubs make dtype and device of Tensor(np_array) required; they default at run time.
    query = o3d.core.Tensor(points.astype(np.float32))  # type: ignore[call-overload]
    occ = scene.compute_occupancy(query)
    return occ.numpy() > 0.5


def _interior_samples(part: Part, T_world_part: NDArray[np.float64], margin: float) -> NDArray[np.float64]:
    """A grid of world points inside the part, at least ``margin`` [m] from its surface (maybe empty)."""
    n = 7
    if part.shape == "box":
        assert part.size is not None
        half = np.maximum(0.5 * np.asarray(part.size) - margin, 0.0)
        axes = [np.linspace(-h, h, n) for h in half]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    elif part.shape == "cylinder":
        assert part.radius is not None and part.height is not None
        r, h = max(part.radius - margin, 0.0), max(0.5 * part.height - margin, 0.0)
        a = np.linspace(-r, r, n)
        g = np.stack(np.meshgrid(a, a, np.linspace(-h, h, n), indexing="ij"), -1).reshape(-1, 3)
        g = g[np.hypot(g[:, 0], g[:, 1]) <= r + 1e-12]
    else:
        mesh = part_mesh(part, T_world_part @ invert(part.T_object_part))
        lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
        axes = [np.linspace(a + margin, b - margin, n) for a, b in zip(lo, hi, strict=True)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        return g[inside_part(part, T_world_part, g)]
    return g @ T_world_part[:3, :3].T + T_world_part[:3, 3]


def _bounding_radius(part: Part) -> float:
    """Radius [m] of a sphere around the part's origin that holds it (inf for a mesh: not bounded here)."""
    if part.shape == "box":
        assert part.size is not None
        return 0.5 * float(np.linalg.norm(part.size))
    if part.shape == "cylinder":
        assert part.radius is not None and part.height is not None
        return float(np.hypot(part.radius, 0.5 * part.height))
    return float("inf")


def check_overlaps(scene: Scene, margin: float = 0.003) -> None:
    """Refuse objects inside each other (touching, as a can on a table, is fine: ``margin`` [m])."""
    placed = [
        (obj.name, part, obj.T_world_object @ part.T_object_part)
        for obj in scene.objects
        for part in obj.parts
    ]
    samples = [_interior_samples(p, T, margin) for _, p, T in placed]
    # Every pair is tested (quadratic: 1000 parts took 33 s); a bounding-sphere test first skips
    # the pairs that can't touch, which is nearly all of them in a large scene.
    centres = np.array([T[:3, 3] for _, _, T in placed]).reshape(-1, 3)
    radii = np.array([_bounding_radius(p) for _, p, _ in placed])
    for i, (name_i, _, _) in enumerate(placed):
        if len(samples[i]) == 0:
            continue
        near = np.linalg.norm(centres - centres[i], axis=1) <= radii + radii[i]
        for j in np.flatnonzero(near):
            name_j, part_j, T_j = placed[j]
            if name_i == name_j:
                continue
            if np.any(inside_part(part_j, T_j, samples[i])):
                raise SimError(
                    f"{scene.source or scene.name}: objects '{name_i}' and '{name_j}' are inside each other"
                )


def _robot(scene: Scene):  # -> RobotModel
    from ..robot import builtin_robot

    return builtin_robot(scene.robot)


def check_robot(scene: Scene) -> None:
    """The start joints fit the robot and its limits; the mount's parent is one of its links."""
    robot = _robot(scene)
    where = scene.source or scene.name
    if len(scene.start_joints) != len(robot.joint_names):
        raise SimError(
            f"{where}: field 'start_joints' has {len(scene.start_joints)} angles; {scene.robot} has "
            f"{len(robot.joint_names)} joints ({', '.join(robot.joint_names)})"
        )
    bad = robot.limits.violations(scene.start_joints)
    if bad:
        raise SimError(f"{where}: field 'start_joints' is outside the joint limits: {bad[0]}")
    if not robot.has_link(scene.mount.parent):
        raise SimError(
            f"{where}: field 'mount.parent': {scene.mount.parent!r} is not a link of {scene.robot} "
            f"(e.g. {', '.join(robot.link_names[-6:])})"
        )


def check_supported(scene: Scene) -> None:
    """Every graspable and clutter object stands over a support (its centre inside a support part's
    footprint, boxes and cylinders; meshes are not checked). A scene without supports passes."""
    supports = [
        (obj.name, part, obj.T_world_object @ part.T_object_part)
        for obj in scene.objects
        if obj.role == "support"
        for part in obj.parts
        if part.shape in ("box", "cylinder")
    ]
    if not supports:
        return
    for obj in scene.objects:
        if obj.role not in ("graspable", "clutter"):
            continue
        c = np.asarray(obj.xyz, dtype=float)
        over = False
        for _, part, T in supports:
            local = (c - T[:3, 3]) @ T[:3, :3]
            if part.shape == "box":
                assert part.size is not None
                over = bool(np.all(np.abs(local[:2]) <= 0.5 * np.asarray(part.size[:2])))
            else:
                assert part.radius is not None
                over = bool(np.hypot(local[0], local[1]) <= part.radius)
            if over:
                break
        if not over:
            raise SimError(
                f"{scene.source or scene.name}: object '{obj.name}' at ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) m "
                f"stands over no support ({', '.join(sorted({n for n, _, _ in supports}))})"
            )


def check_reach(scene: Scene) -> None:
    """Every handle can be reached: the hand's tool point gets to its centre, approaching from the base side."""
    from ..robot import IKOptions, solve_ik

    robot = _robot(scene)
    frame, offset = GRASP_FRAMES[scene.robot]
    rng = np.random.default_rng(0)
    for handle in scene.handles():
        c = handle.centre
        toward = np.array([c[0], c[1], 0.0])
        toward = toward / (np.linalg.norm(toward) or 1.0)
        target = np.eye(4)
        target[:3, 3] = c - offset * toward
        result = solve_ik(
            robot,
            frame,
            target,
            scene.start_joints,
            options=IKOptions(position_only=True, position_tolerance=5e-3, restarts=12),
            rng=rng,
        )
        if not result.found:
            raise SimError(
                f"{scene.source or scene.name}: object '{handle.object}': its handle at "
                f"({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) m is out of the {scene.robot}'s reach "
                f"(closest the hand gets: {result.position_error * 100:.1f} cm)"
            )
