"""Scenes: the simulated world, read from JSON (``docs/scenes.md``), perturbed per trial.

A scene is a robot on a table, a wrist camera on a mount, and objects made of boxes, cylinders
and meshes, each with a role: ``support`` (table, shelf), ``occluder``, ``graspable`` (at least
one part is a handle: a cylinder the gripper can close on) and ``clutter``. The world frame is
the robot base frame; poses are xyz [m] + URDF roll-pitch-yaw [rad].
"""

from __future__ import annotations

import json
import math
import os
import stat
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import SimError
from ..session.depth import Intrinsics
from ..transforms import make_transform, rpy_to_matrix
from .fields import Where, entry, number, numbers, pixels

__all__ = [
    "BUILTIN_SCENES",
    "ROLES",
    "SCHEMA",
    "SHAPES",
    "CameraSpec",
    "Handle",
    "Mount",
    "Part",
    "Perturb",
    "Scene",
    "SceneObject",
    "builtin_text",
    "load_scene",
    "parse_scene",
]

SCHEMA = "occlugrasp/scene/1"
SHAPES = ("box", "cylinder", "mesh")
ROLES = ("support", "occluder", "graspable", "clutter")
BUILTIN_SCENES = ("bathroom", "kitchen", "kitchen-pr2", "pantry", "shelf")
NOISE_KINDS = ("kinect", "none")


@dataclass(frozen=True)
class Part:
    """One primitive of an object, placed by ``T_object_part`` (4, 4).

    box: ``size`` (3,) [m], centred on the part origin. cylinder: ``radius``, ``height`` [m], axis
    along the part's z, centred on its origin. mesh: ``path`` to PLY/OBJ/STL scaled by ``scale``.
    """

    shape: str
    T_object_part: NDArray[np.float64]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    height: float | None = None
    path: Path | None = None
    scale: float = 1.0
    handle: bool = False

    def to_dict(self, T_world_object: NDArray[np.float64] | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {"shape": self.shape, "handle": self.handle}
        if self.size is not None:
            d["size"] = list(self.size)
        if self.radius is not None:
            d["radius"], d["height"] = self.radius, self.height
        if self.path is not None:
            d["path"], d["scale"] = str(self.path), self.scale
        d["T_object_part"] = self.T_object_part.tolist()
        if T_world_object is not None:
            d["T_world_part"] = (T_world_object @ self.T_object_part).tolist()
        return d


@dataclass(frozen=True)
class SceneObject:
    """An object: ``name``, ``role``, pose ``xyz`` [m] and ``rpy`` [rad] in the world, and its parts."""

    name: str
    role: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    parts: tuple[Part, ...]

    @property
    def T_world_object(self) -> NDArray[np.float64]:
        return make_transform(self.xyz, rpy_to_matrix(self.rpy))


@dataclass(frozen=True)
class CameraSpec:
    """The simulated depth camera: intrinsics, depth range [m], noise kind, frame rate [Hz], dropout."""

    intrinsics: Intrinsics
    min_range: float = 0.35
    max_range: float = 1.4
    noise: str = "kinect"
    rate_hz: float = 10.0
    dropout: float = 0.0


@dataclass(frozen=True)
class Mount:
    """The camera's fixed pose on a robot link: ``T_parent_camera`` (4, 4); ``frame`` is the optical frame name."""

    parent: str
    T_parent_camera: NDArray[np.float64]
    frame: str = "camera_depth_optical_frame"


@dataclass(frozen=True)
class Perturb:
    """Per-trial perturbation: uniform ±``xyz`` [m] in x and y and ±``yaw`` [rad] of graspable and
    clutter objects; uniform ±``start_joints`` [rad] on every start joint. Supports and occluders
    stay put, as in the paper's trials."""

    xyz: float = 0.0
    yaw: float = 0.0
    start_joints: float = 0.0


@dataclass(frozen=True)
class Handle:
    """A graspable cylinder in the world: ``centre`` (3,) [m], unit ``axis`` (3,), ``radius``, ``length`` [m]."""

    object: str
    part: int
    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    length: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "object": self.object,
            "part": self.part,
            "centre": self.centre.tolist(),
            "axis": self.axis.tolist(),
            "radius": self.radius,
            "length": self.length,
        }


@dataclass(frozen=True)
class Scene:
    """A whole simulated world. ``start_joints`` (n,) [rad]; ``source`` is the file it came from."""

    name: str
    robot: str
    start_joints: NDArray[np.float64]
    camera: CameraSpec
    mount: Mount
    objects: tuple[SceneObject, ...]
    perturb: Perturb = field(default_factory=Perturb)
    source: str = ""

    def object(self, name: str) -> SceneObject:
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise SimError(
            f"scene {self.name} has no object {name!r}; objects: {', '.join(o.name for o in self.objects)}"
        )

    def handles(self) -> list[Handle]:
        out = []
        for obj in self.objects:
            T_wo = obj.T_world_object
            for i, part in enumerate(obj.parts):
                if part.handle:
                    T = T_wo @ part.T_object_part
                    assert part.radius is not None and part.height is not None
                    out.append(
                        Handle(obj.name, i, T[:3, 3].copy(), T[:3, 2].copy(), part.radius, part.height)
                    )
        return out

    def perturbed(self, rng: np.random.Generator) -> Scene:
        """A trial of this scene: movable objects and the start joints drawn around their nominal values.

        Draws are redrawn (up to 100 times) while they would put objects inside each other.
        """
        from .geometry import check_overlaps, check_reach, check_supported

        p = self.perturb
        try:  # a hand-written scene may stand objects on occluders: then only reach is checked
            check_supported(self)
            supported = True
        except SimError:
            supported = False
        last: SimError | None = None
        for _ in range(100):
            objects = []
            for obj in self.objects:
                if obj.role in ("graspable", "clutter") and (p.xyz > 0 or p.yaw > 0):
                    dx, dy = rng.uniform(-p.xyz, p.xyz, size=2)
                    dyaw = rng.uniform(-p.yaw, p.yaw)
                    x, y, z = obj.xyz
                    r, pi, ya = obj.rpy
                    obj = replace(obj, xyz=(x + dx, y + dy, z), rpy=(r, pi, ya + dyaw))
                objects.append(obj)
            q = self.start_joints + rng.uniform(-p.start_joints, p.start_joints, size=self.start_joints.shape)
            if p.start_joints > 0:
                from ..robot import builtin_robot

                q = builtin_robot(self.robot).limits.clip(q)
            trial = replace(self, objects=tuple(objects), start_joints=q)
            try:
                check_overlaps(trial)
                if trial.objects != self.objects:
                    # Moved objects stay on what supports them and in reach: checked on the
                    # nominal scene only, a large perturbation put graspables metres off the table.
                    if supported:
                        check_supported(trial)
                    check_reach(trial)
            except SimError as err:
                last = err
                continue
            return trial
        raise SimError(
            f"scene {self.name}: no perturbation without overlapping objects in 100 draws ({last})"
        )

    def to_dict(self) -> dict[str, Any]:
        """The scene as world-frame poses (for ``truth.json``)."""
        c = self.camera
        return {
            "name": self.name,
            "robot": self.robot,
            "start_joints": self.start_joints.tolist(),
            "camera": {
                **{k: getattr(c.intrinsics, k) for k in ("width", "height", "fx", "fy", "cx", "cy")},
                "min_range": c.min_range,
                "max_range": c.max_range,
                "noise": c.noise,
                "rate_hz": c.rate_hz,
                "dropout": c.dropout,
            },
            "mount": {
                "parent": self.mount.parent,
                "frame": self.mount.frame,
                "T_parent_camera": self.mount.T_parent_camera.tolist(),
            },
            "objects": [
                {
                    "name": o.name,
                    "role": o.role,
                    "xyz": list(o.xyz),
                    "rpy": list(o.rpy),
                    "T_world_object": o.T_world_object.tolist(),
                    "parts": [p.to_dict(o.T_world_object) for p in o.parts],
                }
                for o in self.objects
            ],
        }


# -- parsing -------------------------------------------------------------------------------

MAX_MESH_BYTES = 256 << 20  # a scene part's mesh file; a whole scanned room is less
MAX_PERTURB_XYZ = 0.25  # [m] a trial's objects move around their place, not off the table
# The largest perturbation of each kind: a trial moves objects around their place on the table.
_PERTURB_MAX = {"xyz": (MAX_PERTURB_XYZ, "m"), "yaw": (math.pi, "rad"), "start_joints": (0.5, "rad")}


def _mesh_path(d: dict[str, Any], w: Where, base: Path | None) -> Path:
    """A mesh part's file: PLY, OBJ or STL, a regular file of at most MAX_MESH_BYTES."""
    rel = entry(d, "path", w, "a mesh")
    if not isinstance(rel, str):
        raise w.fail(f"field 'path' must be a file name, got {json.dumps(rel)}")
    path = (base / rel) if base is not None else Path(rel)
    if path.suffix.lower() not in (".ply", ".obj", ".stl"):
        raise w.fail(f"field 'path': {rel} is not a PLY, OBJ or STL file")
    if not path.exists():
        raise w.fail(f"field 'path': {path} does not exist (paths are relative to the scene file)")
    # Read later by open3d, which would block on a FIFO or read /dev/zero forever.
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise w.fail(f"field 'path': {path} is not a regular file")
    if st.st_size > MAX_MESH_BYTES:
        raise w.fail(
            f"field 'path': {path} is {st.st_size >> 20} MiB; a mesh part is at most {MAX_MESH_BYTES >> 20} MiB"
        )
    return path


def _part(d: dict[str, Any], w: Where, base: Path | None, relative: bool) -> Part:
    shape = entry(d, "shape", w)
    if shape not in SHAPES:
        raise w.fail(f"unknown shape {json.dumps(shape)}; valid shapes: {', '.join(SHAPES)}")
    if relative:
        xyz = numbers(d.get("xyz", [0, 0, 0]), 3, "xyz", w)
        rpy = numbers(d.get("rpy", [0, 0, 0]), 3, "rpy", w)
        T = make_transform(xyz, rpy_to_matrix(rpy))
    else:
        T = np.eye(4)
    handle = d.get("handle", False)
    if not isinstance(handle, bool):
        raise w.fail(f"field 'handle' must be true or false, got {json.dumps(handle)}")
    if shape == "box":
        size = numbers(entry(d, "size", w, "a box"), 3, "size", w, gt=0)
        part = Part("box", T, size=size, handle=handle)  # type: ignore[arg-type]
    elif shape == "cylinder":
        radius = number(entry(d, "radius", w, "a cylinder"), "radius", w, gt=0)
        height = number(entry(d, "height", w, "a cylinder"), "height", w, gt=0)
        part = Part("cylinder", T, radius=radius, height=height, handle=handle)
    else:
        path = _mesh_path(d, w, base)
        scale = number(d.get("scale", 1.0), "scale", w, gt=0)
        part = Part("mesh", T, path=path, scale=scale, handle=handle)
    if handle and shape != "cylinder":
        raise w.fail(f"a handle must be a cylinder (the gripper closes across its axis), not a {shape}")
    return part


def parse_scene(doc: Any, source: str = "", base: Path | None = None) -> Scene:
    """Validate a scene document (the parsed JSON) and build the :class:`Scene`.

    Raises :class:`SimError` naming the object and the field at fault.
    """
    w = Where(source)
    if not isinstance(doc, dict):
        raise w.fail("a scene must be a JSON object")
    schema = entry(doc, "schema", w)
    if schema != SCHEMA:
        raise w.fail(f"field 'schema' must be {json.dumps(SCHEMA)}, got {json.dumps(schema)}")
    name = entry(doc, "name", w)
    if not isinstance(name, str) or not name:
        raise w.fail("field 'name' must be a non-empty string")
    robot = entry(doc, "robot", w)
    from ..robot import BUILTIN_ROBOTS

    if robot not in BUILTIN_ROBOTS:
        raise w.fail(f"unknown robot {json.dumps(robot)}; valid robots: {', '.join(BUILTIN_ROBOTS)}")
    start = entry(doc, "start_joints", w)
    if not isinstance(start, list):
        raise w.fail("field 'start_joints' must be a list of joint angles [rad]")
    scene = Scene(
        name=name,
        robot=robot,
        start_joints=np.array(numbers(start, len(start), "start_joints", w)),
        camera=_camera(entry(doc, "camera", w), w),
        mount=_mount(entry(doc, "mount", w), w),
        objects=_objects(entry(doc, "objects", w), w, base),
        perturb=_perturb(doc.get("perturb", {}), w),
        source=source,
    )
    from .geometry import check_overlaps, check_reach, check_robot

    check_robot(scene)
    check_overlaps(scene)
    check_reach(scene)
    return scene


def _camera(cam: Any, w: Where) -> CameraSpec:
    """The ``camera`` field: intrinsics within the pixel limit, range, noise, rate and dropout."""
    width, height = (pixels(entry(cam, k, w, "camera"), f"camera.{k}", w) for k in ("width", "height"))
    from ..limits import CAMERA_HZ, CAMERA_PIXELS

    # The renderer allocates rays for every pixel: refuse a giant image before it does.
    where = w.source or "the scene"
    CAMERA_PIXELS.check(width * height, f"{where}: a {width}×{height} camera", hint="use a smaller camera")
    intr = Intrinsics(
        width,
        height,
        number(entry(cam, "fx", w, "camera"), "camera.fx", w, gt=0),
        number(entry(cam, "fy", w, "camera"), "camera.fy", w, gt=0),
        number(entry(cam, "cx", w, "camera"), "camera.cx", w),
        number(entry(cam, "cy", w, "camera"), "camera.cy", w),
    )
    noise = cam.get("noise", "kinect")
    if noise not in NOISE_KINDS:
        raise w.fail(f"unknown camera.noise {json.dumps(noise)}; valid: {', '.join(NOISE_KINDS)}")
    camera = CameraSpec(
        intr,
        min_range=number(cam.get("min_range", 0.35), "camera.min_range", w, gt=0),
        max_range=number(cam.get("max_range", 1.4), "camera.max_range", w, gt=0),
        noise=noise,
        rate_hz=number(cam.get("rate_hz", 10), "camera.rate_hz", w, gt=0),
        dropout=number(cam.get("dropout", 0.0), "camera.dropout", w, ge=0),
    )
    CAMERA_HZ.check(camera.rate_hz, f"{where}: the camera", hint="lower camera.rate_hz")
    if camera.min_range >= camera.max_range:
        raise w.fail(f"camera.min_range {camera.min_range} must be below camera.max_range {camera.max_range}")
    return camera


def _mount(m: Any, w: Where) -> Mount:
    """The ``mount`` field: the camera's parent link and pose on it."""
    parent = entry(m, "parent", w, "mount")
    if not isinstance(parent, str):
        raise w.fail("field 'mount.parent' must be a link name")
    quat = np.array(numbers(entry(m, "quat_xyzw", w, "mount"), 4, "mount.quat_xyzw", w))
    if not np.linalg.norm(quat) > 1e-9:  # checked before it is normalized
        raise w.fail("field 'mount.quat_xyzw' must not be zero")
    T_pc = make_transform(numbers(entry(m, "xyz", w, "mount"), 3, "mount.xyz", w), quat)
    return Mount(parent, T_pc, str(m.get("frame", "camera_depth_optical_frame")))


def _objects(objs: Any, w: Where, base: Path | None) -> tuple[SceneObject, ...]:
    """The ``objects`` field: named objects within the limits, each with its parts."""
    if not isinstance(objs, list) or not objs:
        raise w.fail("field 'objects' must be a non-empty list")
    from ..limits import SCENE_OBJECTS, SCENE_PARTS

    # Overlap and reach checks are quadratic in the parts: refuse a huge scene before them.
    SCENE_OBJECTS.check(len(objs), w.source or "the scene", hint="use fewer objects")
    n_parts = sum(
        len(o["parts"]) if isinstance(o, dict) and isinstance(o.get("parts"), list) else 1 for o in objs
    )
    SCENE_PARTS.check(n_parts, w.source or "the scene", hint="use fewer parts")
    objects: list[SceneObject] = []
    seen: set[str] = set()
    for i, o in enumerate(objs):
        w.obj = None
        oname = entry(o, "name", w, f"objects[{i}]")
        if not isinstance(oname, str) or not oname:
            raise w.fail(f"objects[{i}]: field 'name' must be a non-empty string")
        w.obj = oname
        if oname in seen:
            raise w.fail("two objects have this name")
        seen.add(oname)
        objects.append(_object(o, oname, w, base))
    w.obj = None
    return tuple(objects)


def _object(o: dict[str, Any], oname: str, w: Where, base: Path | None) -> SceneObject:
    role = entry(o, "role", w)
    if role not in ROLES:
        raise w.fail(f"unknown role {json.dumps(role)}; valid roles: {', '.join(ROLES)}")
    xyz = numbers(entry(o, "xyz", w), 3, "xyz", w)
    rpy = numbers(o.get("rpy", [0, 0, 0]), 3, "rpy", w)
    if "parts" in o:
        if "shape" in o:
            raise w.fail("give either 'shape' or 'parts', not both")
        plist = o["parts"]
        if not isinstance(plist, list) or not plist:
            raise w.fail("field 'parts' must be a non-empty list")
        parts = tuple(_part(p, w, base, relative=True) for p in plist)
    elif "shape" in o:
        parts = (_part(o, w, base, relative=False),)
    else:
        raise w.fail("missing field 'shape' (or 'parts')")
    if role == "graspable" and not any(p.handle for p in parts):
        raise w.fail('a graspable object needs a part with "handle": true (a cylinder)')
    return SceneObject(oname, role, xyz, rpy, parts)  # type: ignore[arg-type]


def _perturb(pd: Any, w: Where) -> Perturb:
    """The ``perturb`` field: each kind between 0 and its largest value."""
    if not isinstance(pd, dict):
        raise w.fail("field 'perturb' must be an object")
    values = {key: number(pd.get(key, 0.0), f"perturb.{key}", w, ge=0) for key in _PERTURB_MAX}
    for key, (top, unit) in _PERTURB_MAX.items():
        if values[key] > top:
            raise w.fail(
                f"field 'perturb.{key}' is {values[key]:g} {unit}; valid: 0 to {top:g} {unit} "
                "(a trial moves objects around their place on the table, not elsewhere)"
            )
    return Perturb(**values)


def builtin_text(name: str) -> str:
    """The JSON text of the built-in scene ``name`` (one of :data:`BUILTIN_SCENES`)."""
    return resources.files("occlugrasp_cli.sim").joinpath("scenes").joinpath(f"{name}.json").read_text()


def load_scene(spec: str | Path) -> Scene:
    """A built-in scene by name (``occlugrasp sim scenes``), or a scene JSON file by path."""
    spec_s = str(spec)
    if spec_s in BUILTIN_SCENES:
        return parse_scene(json.loads(builtin_text(spec_s)), source=f"built-in scene {spec_s}", base=None)
    path = Path(spec)
    if not path.exists():
        raise SimError(
            f"scene {spec_s!r} is neither a built-in scene ({', '.join(BUILTIN_SCENES)}) nor an existing file"
        )
    from ..files import read_json

    doc = read_json(path, "scene file", SimError)
    return parse_scene(doc, source=str(path), base=path.parent)
