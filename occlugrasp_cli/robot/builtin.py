"""Built-in robots (Panda; PR2's right arm, the paper's robot) and loading a robot by name or path.

example-robot-data 6 ships URDF files but no Python loader; :func:`robot_data_dir` finds its
``share/example-robot-data/robots`` folder (inside ``cmeel.prefix`` for the pip wheels).
Only kinematics are loaded; meshes are not read.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import site
import sys
from dataclasses import dataclass, field
from pathlib import Path

from occlugrasp_cli.errors import InternalError, RobotError
from occlugrasp_cli.robot.model import RobotModel

__all__ = ["BUILTIN_ROBOTS", "builtin_robot", "load_robot", "robot_data_dir"]

BUILTIN_ROBOTS: tuple[str, ...] = ("panda", "pr2")

_SHARE = Path("share", "example-robot-data", "robots")


@dataclass(frozen=True)
class _Builtin:
    urdf: str  # path inside the robots folder
    tip_link: str
    joints: tuple[str, ...]  # what the arm must come out as
    locked: dict[str, float] = field(default_factory=dict)
    extra: str = ""  # URDF elements added before </robot>


_BUILTINS: dict[str, _Builtin] = {
    "panda": _Builtin(
        urdf="panda_description/urdf/panda.urdf",
        tip_link="panda_link8",
        joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    ),
    "pr2": _Builtin(
        urdf="pr2_description/urdf/pr2.urdf",
        tip_link="r_gripper_palm_link",
        joints=(
            "r_shoulder_pan_joint",
            "r_shoulder_lift_joint",
            "r_upper_arm_roll_joint",
            "r_elbow_flex_joint",
            "r_forearm_roll_joint",
            "r_wrist_flex_joint",
            "r_wrist_roll_joint",
        ),
        # torso raised to 0.2 m of its 0 … 0.31 m travel; head, left arm and grippers at 0.
        locked={"torso_lift_joint": 0.2},
        # The grasp stage's tool frame (grasping/poses.py) has +z the approach and +y the closing
        # direction, as the Panda's panda_hand_tcp; the PR2's r_gripper_tool_frame approaches along
        # +x (closing along y). Ry(+90°) turns one into the other: z_grasp = x_tool, x_grasp = −z_tool.
        extra=(
            '<joint name="r_gripper_grasp_joint" type="fixed">'
            '<origin rpy="0 1.5707963267948966 0" xyz="0 0 0"/>'
            '<parent link="r_gripper_tool_frame"/><child link="r_gripper_grasp_frame"/></joint>'
            '<link name="r_gripper_grasp_frame"/>'
        ),
    ),
}
assert tuple(_BUILTINS) == BUILTIN_ROBOTS


def _candidate_dirs() -> list[Path]:
    """Places example-robot-data's robots folder may be, most specific first."""
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        marker = "/".join((*_SHARE.parts, "panda_description", "urdf", "panda.urdf"))
        for file in dist.files or []:
            if str(file).replace("\\", "/").endswith(marker):
                candidates.append(Path(str(dist.locate_file(file))).parents[2])
                break
        candidates.append(Path(str(dist.locate_file("cmeel.prefix"))) / _SHARE)
    roots: list[str] = []
    with contextlib.suppress(AttributeError):  # some virtualenv builds lack it
        roots += site.getsitepackages()
    roots += [entry for entry in sys.path if entry]
    candidates += [Path(root, "cmeel.prefix") / _SHARE for root in roots]
    try:
        import pinocchio

        # <prefix>/lib/pythonX.Y/site-packages/pinocchio/__init__.py → <prefix>
        candidates.append(Path(pinocchio.__file__).resolve().parents[4] / _SHARE)
    except (ImportError, IndexError, TypeError):  # pragma: no cover
        pass
    candidates += [Path(sys.prefix) / _SHARE, Path("/opt/openrobots") / _SHARE, Path("/usr/local") / _SHARE]
    unique: list[Path] = []
    for path in candidates:
        if path not in unique:
            unique.append(path)
    return unique


@functools.lru_cache(maxsize=1)
def robot_data_dir() -> Path:
    """example-robot-data's ``robots`` folder (holding ``panda_description/`` …).

    Raises:
        RobotError: example-robot-data is not installed where Python can see it.
    """
    candidates = _candidate_dirs()
    for path in candidates:
        if (path / _BUILTINS["panda"].urdf).is_file():
            return path
    looked = ", ".join(str(p) for p in candidates[:4])
    raise RobotError(
        "the built-in robots need the example-robot-data package (pip install example-robot-data); "
        f"its robots folder was not found (looked in {looked}, ...)"
    )


@functools.cache
def _cached_builtin(name: str) -> RobotModel:
    spec = _BUILTINS[name]
    path = robot_data_dir() / spec.urdf
    try:
        urdf = path.read_text(encoding="utf-8")
    except OSError as error:
        raise RobotError(f"can't read the built-in robot {name}'s URDF {path}: {error.strerror}") from error
    if spec.extra:
        end = urdf.rindex("</robot>")
        urdf = f"{urdf[:end]}{spec.extra}\n{urdf[end:]}"
    robot = RobotModel.from_urdf(urdf, name=name, tip_link=spec.tip_link, locked=spec.locked)
    if robot.joint_names != spec.joints:
        raise InternalError(
            f"built-in robot {name} from {path} has arm joints {', '.join(robot.joint_names)}, "
            f"expected {', '.join(spec.joints)}"
        )
    return robot


def _unknown_robot(name: str) -> RobotError:
    return RobotError(
        f"unknown robot {name!r}; built-in robots: {', '.join(BUILTIN_ROBOTS)} "
        "(or give a path to a .urdf file)"
    )


def builtin_robot(name: str) -> RobotModel:
    """A built-in robot model (cached: the same object each call).

    ``"panda"``: Franka Panda, tip ``panda_link8``, joints panda_joint1…7, fingers locked at 0.
    ``"pr2"``: PR2's right arm (r_shoulder_pan … r_wrist_roll), tip ``r_gripper_palm_link``,
    torso at 0.2 m, head, left arm and grippers at 0; world frame ``base_footprint``; an added
    frame ``r_gripper_grasp_frame`` (``r_gripper_tool_frame`` turned +90° about y: z approaches).

    Raises:
        RobotError: unknown name, or example-robot-data missing.
    """
    if name not in _BUILTINS:
        raise _unknown_robot(name)
    return _cached_builtin(name)


def load_robot(spec: str) -> RobotModel:
    """A robot by built-in name (see :data:`BUILTIN_ROBOTS`) or by the path of a URDF file.

    A file's robot is named after the file's stem; its arm is the default chain of
    :meth:`RobotModel.from_urdf`.

    Raises:
        RobotError: unknown name, missing or unreadable file, or a file that is not URDF.
    """
    if spec in _BUILTINS:
        return builtin_robot(spec)
    path = Path(spec).expanduser()
    looks_like_path = path.suffix != "" or "/" in spec or "\\" in spec or path.exists()
    if not looks_like_path:
        raise _unknown_robot(spec)
    if not path.exists():
        raise RobotError(f"robot description file not found: {spec}")
    if not path.is_file():
        raise RobotError(f"robot description {spec} is not a file")
    try:
        urdf = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise RobotError(f"robot description {spec} is not a text file: {error.reason}") from error
    except OSError as error:
        raise RobotError(f"can't read robot description {spec}: {error.strerror}") from error
    return RobotModel.from_urdf(urdf, name=path.stem)
