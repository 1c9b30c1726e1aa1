"""Scenes: the simulated world, read from JSON (``docs/scenes.md``), perturbed per trial.

A scene is a robot on a table, a wrist camera on a mount, and objects made of boxes, cylinders
and meshes, each with a role: ``support`` (table, shelf), ``occluder``, ``graspable`` (at least
one part is a handle: a cylinder the gripper can close on) and ``clutter``. The world frame is
the robot base frame; poses are xyz [m] + URDF roll-pitch-yaw [rad].
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import SimError
from ..session.depth import Intrinsics
from ..transforms import make_transform, rpy_to_matrix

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
    "load_scene",
    "parse_scene",
]

SCHEMA = "occlugrasp/scene/1"
SHAPES = ("box", "cylinder", "mesh")
ROLES = ("support", "occluder", "graspable", "clutter")
BUILTIN_SCENES = ("bathroom", "kitchen", "pantry", "shelf")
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


class _Where:
    """Error context: the file and the object being parsed."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.obj: str | None = None

    def fail(self, msg: str) -> SimError:
        where = f"object '{self.obj}': " if self.obj else ""
        prefix = f"{self.source}: " if self.source else ""
        return SimError(f"{prefix}{where}{msg}")


def _get(d: dict[str, Any], key: str, w: _Where, what: str = "") -> Any:
    if not isinstance(d, dict):
        raise w.fail(f"{what or 'entry'} must be a JSON object")
    if key not in d:
        raise w.fail(f"missing field '{key}'" + (f" in {what}" if what else ""))
    return d[key]


MAX_MESH_BYTES = 256 << 20  # a scene part's mesh file; a whole scanned room is less
MAX_PERTURB_XYZ = 0.25  # [m] a trial's objects move around their place, not off the table


def _show(value: Any, width: int = 60) -> str:
    """``value`` as JSON for a message, cut to ``width`` characters (a bad field may be huge)."""
    try:
        text = json.dumps(value)
    except (ValueError, RecursionError):
        text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


def _finite(value: Any) -> bool:
    """A JSON number that is a finite float (not a bool; an integer too large for a float is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer of more than ~308 digits
        return False


def _numbers(value: Any, n: int, field_name: str, w: _Where, positive: bool = False) -> tuple[float, ...]:
    ok = isinstance(value, list) and len(value) == n and all(_finite(v) for v in value)
    if not ok:
        raise w.fail(f"field '{field_name}' must be {n} numbers, got {_show(value)}")
    if positive and any(v <= 0 for v in value):
        raise w.fail(f"field '{field_name}' must be positive, got {_show(value)}")
    return tuple(float(v) for v in value)


def _number(value: Any, field_name: str, w: _Where, positive: bool = False, nonneg: bool = False) -> float:
    if not _finite(value):
        raise w.fail(f"field '{field_name}' must be a number, got {_show(value)}")
    if positive and value <= 0:
        raise w.fail(f"field '{field_name}' must be positive, got {value}")
    if nonneg and value < 0:
        raise w.fail(f"field '{field_name}' must be ≥ 0, got {value}")
    return float(value)


def _pixels(value: Any, field_name: str, w: _Where) -> int:
    """An image size: a whole number of pixels >= 1 (``640`` or ``640.0``, not ``640.5``)."""
    if not _finite(value) or value < 1 or value != int(value):
        raise w.fail(f"field '{field_name}' must be a whole number of pixels >= 1, got {_show(value)}")
    return int(value)


def _part(d: dict[str, Any], w: _Where, base: Path | None, relative: bool) -> Part:
    shape = _get(d, "shape", w)
    if shape not in SHAPES:
        raise w.fail(f"unknown shape {json.dumps(shape)}; valid shapes: {', '.join(SHAPES)}")
    if relative:
        xyz = _numbers(d.get("xyz", [0, 0, 0]), 3, "xyz", w)
        rpy = _numbers(d.get("rpy", [0, 0, 0]), 3, "rpy", w)
        T = make_transform(xyz, rpy_to_matrix(rpy))
    else:
        T = np.eye(4)
    handle = d.get("handle", False)
    if not isinstance(handle, bool):
        raise w.fail(f"field 'handle' must be true or false, got {json.dumps(handle)}")
    if shape == "box":
        size = _numbers(_get(d, "size", w, "a box"), 3, "size", w, positive=True)
        part = Part("box", T, size=size, handle=handle)  # type: ignore[arg-type]
    elif shape == "cylinder":
        radius = _number(_get(d, "radius", w, "a cylinder"), "radius", w, positive=True)
        height = _number(_get(d, "height", w, "a cylinder"), "height", w, positive=True)
        part = Part("cylinder", T, radius=radius, height=height, handle=handle)
    else:
        rel = _get(d, "path", w, "a mesh")
        if not isinstance(rel, str):
            raise w.fail(f"field 'path' must be a file name, got {json.dumps(rel)}")
        path = (base / rel) if base is not None else Path(rel)
        if path.suffix.lower() not in (".ply", ".obj", ".stl"):
            raise w.fail(f"field 'path': {rel} is not a PLY, OBJ or STL file")
        if not path.exists():
            raise w.fail(f"field 'path': {path} does not exist (paths are relative to the scene file)")
        import os
        import stat

        # Read later by open3d, which would block on a FIFO or read /dev/zero forever.
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise w.fail(f"field 'path': {path} is not a regular file")
        if st.st_size > MAX_MESH_BYTES:
            raise w.fail(
                f"field 'path': {path} is {st.st_size >> 20} MiB; a mesh part is at most {MAX_MESH_BYTES >> 20} MiB"
            )
        scale = _number(d.get("scale", 1.0), "scale", w, positive=True)
        part = Part("mesh", T, path=path, scale=scale, handle=handle)
    if handle and shape != "cylinder":
        raise w.fail(f"a handle must be a cylinder (the gripper closes across its axis), not a {shape}")
    return part


def parse_scene(doc: Any, source: str = "", base: Path | None = None) -> Scene:
    """Validate a scene document (the parsed JSON) and build the :class:`Scene`.

    Raises :class:`SimError` naming the object and the field at fault.
    """
    w = _Where(source)
    if not isinstance(doc, dict):
        raise w.fail("a scene must be a JSON object")
    schema = _get(doc, "schema", w)
    if schema != SCHEMA:
        raise w.fail(f"field 'schema' must be {json.dumps(SCHEMA)}, got {json.dumps(schema)}")
    name = _get(doc, "name", w)
    if not isinstance(name, str) or not name:
        raise w.fail("field 'name' must be a non-empty string")
    robot = _get(doc, "robot", w)
    from ..robot import BUILTIN_ROBOTS

    if robot not in BUILTIN_ROBOTS:
        raise w.fail(f"unknown robot {json.dumps(robot)}; valid robots: {', '.join(BUILTIN_ROBOTS)}")
    start = _get(doc, "start_joints", w)
    if not isinstance(start, list):
        raise w.fail("field 'start_joints' must be a list of joint angles [rad]")
    start_q = np.array(_numbers(start, len(start), "start_joints", w))

    cam = _get(doc, "camera", w)
    w.obj = None
    width, height = (_pixels(_get(cam, k, w, "camera"), f"camera.{k}", w) for k in ("width", "height"))
    from ..limits import CAMERA_HZ, CAMERA_PIXELS

    # The renderer allocates rays for every pixel: refuse a giant image before it does.
    CAMERA_PIXELS.check(
        width * height, f"{source or 'the scene'}: a {width}×{height} camera", hint="use a smaller camera"
    )
    intr = Intrinsics(
        width,
        height,
        _number(_get(cam, "fx", w, "camera"), "camera.fx", w, positive=True),
        _number(_get(cam, "fy", w, "camera"), "camera.fy", w, positive=True),
        _number(_get(cam, "cx", w, "camera"), "camera.cx", w),
        _number(_get(cam, "cy", w, "camera"), "camera.cy", w),
    )
    noise = cam.get("noise", "kinect")
    if noise not in NOISE_KINDS:
        raise w.fail(f"unknown camera.noise {json.dumps(noise)}; valid: {', '.join(NOISE_KINDS)}")
    camera = CameraSpec(
        intr,
        _number(cam.get("min_range", 0.35), "camera.min_range", w, positive=True),
        _number(cam.get("max_range", 1.4), "camera.max_range", w, positive=True),
        noise,
        _number(cam.get("rate_hz", 10), "camera.rate_hz", w, positive=True),
        _number(cam.get("dropout", 0.0), "camera.dropout", w, nonneg=True),
    )
    CAMERA_HZ.check(camera.rate_hz, f"{source or 'the scene'}: the camera", hint="lower camera.rate_hz")
    if camera.min_range >= camera.max_range:
        raise w.fail(f"camera.min_range {camera.min_range} must be below camera.max_range {camera.max_range}")

    m = _get(doc, "mount", w)
    parent = _get(m, "parent", w, "mount")
    if not isinstance(parent, str):
        raise w.fail("field 'mount.parent' must be a link name")
    quat = np.array(_numbers(_get(m, "quat_xyzw", w, "mount"), 4, "mount.quat_xyzw", w))
    if not np.linalg.norm(quat) > 1e-9:  # checked before it is normalized
        raise w.fail("field 'mount.quat_xyzw' must not be zero")
    T_pc = make_transform(_numbers(_get(m, "xyz", w, "mount"), 3, "mount.xyz", w), quat)
    mount = Mount(parent, T_pc, str(m.get("frame", "camera_depth_optical_frame")))

    objs = _get(doc, "objects", w)
    if not isinstance(objs, list) or not objs:
        raise w.fail("field 'objects' must be a non-empty list")
    from ..limits import SCENE_OBJECTS, SCENE_PARTS

    # Overlap and reach checks are quadratic in the parts: refuse a huge scene before them.
    SCENE_OBJECTS.check(len(objs), source or "the scene", hint="use fewer objects")
    n_parts = sum(
        len(o["parts"]) if isinstance(o, dict) and isinstance(o.get("parts"), list) else 1 for o in objs
    )
    SCENE_PARTS.check(n_parts, source or "the scene", hint="use fewer parts")
    objects: list[SceneObject] = []
    seen: set[str] = set()
    for i, o in enumerate(objs):
        w.obj = None
        oname = _get(o, "name", w, f"objects[{i}]")
        if not isinstance(oname, str) or not oname:
            raise w.fail(f"objects[{i}]: field 'name' must be a non-empty string")
        w.obj = oname
        if oname in seen:
            raise w.fail("two objects have this name")
        seen.add(oname)
        role = _get(o, "role", w)
        if role not in ROLES:
            raise w.fail(f"unknown role {json.dumps(role)}; valid roles: {', '.join(ROLES)}")
        xyz = _numbers(_get(o, "xyz", w), 3, "xyz", w)
        rpy = _numbers(o.get("rpy", [0, 0, 0]), 3, "rpy", w)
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
        objects.append(SceneObject(oname, role, xyz, rpy, parts))  # type: ignore[arg-type]
    w.obj = None
    pd = doc.get("perturb", {})
    if not isinstance(pd, dict):
        raise w.fail("field 'perturb' must be an object")
    perturb = Perturb(
        _number(pd.get("xyz", 0.0), "perturb.xyz", w, nonneg=True),
        _number(pd.get("yaw", 0.0), "perturb.yaw", w, nonneg=True),
        _number(pd.get("start_joints", 0.0), "perturb.start_joints", w, nonneg=True),
    )
    for key, top, unit in (
        ("xyz", MAX_PERTURB_XYZ, "m"),
        ("yaw", math.pi, "rad"),
        ("start_joints", 0.5, "rad"),
    ):
        if getattr(perturb, key) > top:
            raise w.fail(
                f"field 'perturb.{key}' is {getattr(perturb, key):g} {unit}; valid: 0 to {top:g} {unit} "
                "(a trial moves objects around their place on the table, not elsewhere)"
            )
    scene = Scene(name, robot, start_q, camera, mount, tuple(objects), perturb, source)
    from .geometry import check_overlaps, check_reach, check_robot

    check_robot(scene)
    check_overlaps(scene)
    check_reach(scene)
    return scene


def load_scene(spec: str | Path) -> Scene:
    """A built-in scene by name (``occlugrasp sim scenes``), or a scene JSON file by path."""
    spec_s = str(spec)
    if spec_s in BUILTIN_SCENES:
        text = resources.files("occlugrasp_cli.sim").joinpath("scenes", f"{spec_s}.json").read_text()
        return parse_scene(json.loads(text), source=f"built-in scene {spec_s}", base=None)
    path = Path(spec)
    if not path.exists():
        raise SimError(
            f"scene {spec_s!r} is neither a built-in scene ({', '.join(BUILTIN_SCENES)}) nor an existing file"
        )
    from ..files import read_json

    doc = read_json(path, "scene file", SimError)
    return parse_scene(doc, source=str(path), base=path.parent)
