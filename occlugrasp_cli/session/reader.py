"""Sessions: a recording understood as posed depth frames.

:func:`open_session` finds the depth, intrinsics, joint, tf and robot-description topics of a
rosbag2 recording (by message type; the depth/CameraInfo pair by frame id), and computes the
camera pose of every depth frame:

- ``joints``: forward kinematics of the joints interpolated at the image stamp, times the
  camera mount found in tf (the static chain from the camera frame up to a robot link);
- ``tf``: the tf chain world → camera at the image stamp, for sessions without joints (a
  handheld camera, motion capture).

A frame whose pose can't be had within the tolerance is skipped and counted with its reason.
"""

from __future__ import annotations

import contextlib
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import OcclugraspError, RobotError, SessionError
from ..robot import RobotModel, load_robot
from . import schemas
from .bag import Bag, RawMessage, open_bag
from .depth import Intrinsics, decode_compressed_depth, decode_image
from .frame_checks import cdr_image_size, frame_warnings, out_of_order
from .info import describe_session
from .poses import JointSamples, PoseTable, checked_joints, joint_poses, still_camera, tf_poses
from .tf import TransformBuffer, TransformLookupError
from .topics import cdr_header, find_camera_info, find_depth, require_topic

__all__ = ["MAX_POSE_TOLERANCE_MS", "DepthFrame", "PoseTable", "Session", "SessionOptions", "open_session"]

MAX_POSE_TOLERANCE_MS = 60_000.0
# What a message that decodes into the wrong shape raises when read: a damaged message definition
# (the summary's schema records have no CRC that is checked) renames or retypes a field.
_MALFORMED = (KeyError, IndexError, struct.error, UnicodeDecodeError, AttributeError, TypeError, ValueError)


class DepthFrame(NamedTuple):
    """One posed depth image.

    ``stamp_ns`` [ns]; ``depth`` (H, W) float32 [m], 0 = no return; ``intrinsics``;
    ``T_world_camera`` (4, 4) (camera = ROS optical frame); ``joints`` (n,) [rad] or None.
    """

    stamp_ns: int
    depth: NDArray[np.float32]
    intrinsics: Intrinsics
    T_world_camera: NDArray[np.float64]
    joints: NDArray[np.float64] | None


@dataclass(frozen=True)
class SessionOptions:
    """How to read a session. Topics left None are found by message type.

    ``robot`` is a built-in robot name or a URDF path, used instead of the recording's
    ``/robot_description``. ``pose_tolerance_ms`` [ms] is how far the nearest joint (or tf)
    sample may be from an image stamp.
    """

    depth_topic: str | None = None
    camera_info_topic: str | None = None
    joints_topic: str | None = None
    robot: str | None = None
    world_frame: str | None = None
    pose_tolerance_ms: float = 20.0

    def __post_init__(self) -> None:
        # Above a minute, a pose interpolated between joint samples is a guess.
        checks.number(
            self.pose_tolerance_ms,
            "--pose-tolerance",
            SessionError,
            gt=0,
            le=MAX_POSE_TOLERANCE_MS,
            unit="ms",
        )

    @property
    def tolerance_ns(self) -> int:
        return int(round(self.pose_tolerance_ms * 1e6))


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class Session:
    """A recording opened for fusion. Use :func:`open_session`."""

    def __init__(self, path: Path, bag: Bag, options: SessionOptions) -> None:
        self.path = path
        self.name = path.stem if path.is_file() else path.name
        self.bag = bag
        self.options = options
        self.warnings: list[str] = [*bag.warnings, *(t.describe() for t in bag.truncation)]
        self._find_depth()
        self._read_aux()
        # _read_aux has read every chunk that holds depth or aux messages: their damage is known.
        self.warnings.extend(bag.damage())
        self._find_robot_and_mount()
        self.poses = self._compute_poses()
        self._check_camera_moves()

    # -- topic detection ---------------------------------------------------------------

    def _find_depth(self) -> None:
        depth = find_depth(self.bag, self.options.depth_topic)
        self.depth_topic, self.depth_type, self.depth_encoding = depth.topic, depth.type, depth.encoding
        self.camera_frame, self.other_depth_topics = depth.camera_frame, depth.others
        self.camera_info_topic = find_camera_info(self.bag, self.options.camera_info_topic, depth)

    def _read_aux(self) -> None:
        """One pass over everything but depth pixels: stamps, intrinsics, joints, tf, URDF."""
        bag, opt = self.bag, self.options
        joint_topics = bag.topics_of_type(schemas.JOINT_STATE)
        require_topic(opt.joints_topic, "joints", schemas.JOINT_STATE, joint_topics)
        tf_topics = bag.topics_of_type(schemas.TF_MESSAGE)
        desc_topics = [t for t in bag.topics_of_type(schemas.STRING) if t.endswith("robot_description")]
        wanted = [self.depth_topic, self.camera_info_topic, *joint_topics, *tf_topics, *desc_topics[:1]]

        stamps: list[int] = []
        sizes: Counter[tuple[int, int]] = Counter()
        self.intrinsics_series: list[tuple[int, Intrinsics]] = []
        joint_msgs: dict[str, list[tuple[int, list[str], list[float]]]] = {t: [] for t in joint_topics}
        self.tf = TransformBuffer()
        self.urdf: str | None = None
        for raw in bag.raw(wanted):
            if raw.topic == self.depth_topic:
                try:
                    stamp, _ = cdr_header(raw.data)
                except struct.error:
                    stamp = raw.log_time_ns
                stamps.append(stamp if stamp > 0 else raw.log_time_ns)
                if self.depth_type == schemas.IMAGE:
                    sizes[cdr_image_size(raw.data) or (-1, -1)] += 1
                continue
            try:
                msg = bag.decode(raw)
            except Exception as err:
                raise SessionError(f"a {raw.type} message on {raw.topic} does not decode: {err}") from err
            if raw.topic == self.camera_info_topic:
                try:
                    intr = Intrinsics.from_camera_info(msg)
                except SessionError as err:
                    raise SessionError(f"{raw.topic}: {err}") from err
                if not self.intrinsics_series or self.intrinsics_series[-1][1] != intr:
                    self.intrinsics_series.append((_stamp(msg.header) or raw.log_time_ns, intr))
            elif raw.topic in joint_msgs:
                joint_msgs[raw.topic].append(
                    (_stamp(msg.header) or raw.log_time_ns, list(msg.name), list(msg.position))
                )
            elif raw.topic in tf_topics:
                meta = bag.topics[raw.topic].metadata.get("offered_qos_profiles", "")
                static = raw.topic.endswith("tf_static") or "durability: 1" in meta
                self.tf.add_message(msg, static)
            elif self.urdf is None:
                self.urdf = str(msg.data)
        self.frame_stamps = np.asarray(stamps, dtype=np.int64)
        dup = len(self.frame_stamps) - len(np.unique(self.frame_stamps))
        if dup:
            self.warnings.append(
                f"{dup} depth frame(s) on {self.depth_topic} share a stamp with another frame: "
                "they get the same pose (a driver or recording fault?)"
            )
        if not self.intrinsics_series:
            raise SessionError(f"{self.camera_info_topic} has no intact CameraInfo message")
        sizes.pop((-1, -1), None)  # unreadable headers: decoding the frame says what is wrong
        self.warnings.extend(
            frame_warnings(
                self.frame_stamps, sizes, self.intrinsics_series, self.depth_topic, self.camera_info_topic
            )
        )
        self.tf_topics = tf_topics
        self.robot_description_topic = desc_topics[0] if desc_topics else None
        self._joint_msgs = joint_msgs
        if len(self.intrinsics_series) > 1:
            self.warnings.append(
                f"the intrinsics on {self.camera_info_topic} change {len(self.intrinsics_series) - 1} times; "
                "each frame uses the latest before it"
            )

    def _find_robot_and_mount(self) -> None:
        opt = self.options
        self.robot: RobotModel | None = None
        self.mount_parent: str | None = None
        self.T_parent_camera: NDArray[np.float64] | None = None
        self.joints_topic: str | None = None
        has_joints = any(self._joint_msgs.values())
        urdf_robot = self._load_robot()
        chain = self._camera_chain()
        if has_joints and urdf_robot is not None and self._mount_on_robot(urdf_robot, chain):
            return
        if len(chain) > 1 or (opt.world_frame is not None and opt.world_frame != self.camera_frame):
            self.pose_source = "tf"
            self.world_frame = opt.world_frame or chain[-1]
            if self.world_frame not in self.tf.frames:
                raise SessionError(
                    f"world frame '{self.world_frame}' is not in tf; frames: {', '.join(sorted(self.tf.frames))}"
                )
            self.robot = urdf_robot
            if not self.tf.moves(self.world_frame, self.camera_frame):
                self._static_tf_pose(urdf_robot, has_joints)
            return
        raise self._unposed(has_joints, urdf_robot)

    def _load_robot(self) -> RobotModel | None:
        """The robot named by the options, else the recording's URDF, else None; sets ``robot_source``."""
        opt = self.options
        self.robot_source: str | None = None
        if opt.robot is not None:
            self.robot_source = "--robot " + opt.robot
            return load_robot(opt.robot)
        if self.urdf is not None:
            self.robot_source = self.robot_description_topic
            return RobotModel.from_urdf(self.urdf, name=_urdf_name(self.urdf))
        return None

    def _camera_chain(self) -> list[str]:
        """The camera frame and its tf ancestors; a cycle through them is an error."""
        chain = self.tf.ancestors(self.camera_frame)
        for loop in self.tf.cycles:
            if set(loop) & set(chain):
                raise SessionError(
                    f"tf has a cycle through the camera's frames: {' → '.join(loop)}; a tf tree gives each "
                    "frame one parent, so which way the camera is mounted is ambiguous: fix the recording's "
                    "/tf_static (or /tf)"
                )
        return chain

    def _mount_on_robot(self, urdf_robot: RobotModel, chain: list[str]) -> bool:
        """Pose by the joints when the camera's tf chain reaches a link of the robot (True), else say why not."""
        opt = self.options
        joint_topics = ", ".join(t for t, m in self._joint_msgs.items() if m)
        link = next((f for f in chain if urdf_robot.has_link(f)), None)
        if link is not None:
            try:
                T_link_camera = self.tf.lookup(link, self.camera_frame, None)
            except TransformLookupError as err:
                raise SessionError(
                    f"the camera frame '{self.camera_frame}' reaches robot link '{link}' only through "
                    f"changing transforms ({err}); occlugrasp needs a fixed camera mount in /tf_static"
                ) from err
            if opt.robot is None and self.urdf is not None:
                # Build the arm as the chain up to the link the camera is mounted on.
                # A mount with no joint below it (a camera on the base) keeps the default arm.
                with contextlib.suppress(RobotError):
                    urdf_robot = RobotModel.from_urdf(self.urdf, name=urdf_robot.name, tip_link=link)
            self._use_joints(urdf_robot, link, T_link_camera)
            return True
        if len(chain) > 1 and not self.tf.moves(opt.world_frame or chain[-1], self.camera_frame):
            # Joints were recorded but the robot has none of the camera's frames: posing by tf
            # would put every frame at the static mount, a moving camera fused as if still.
            raise RobotError(
                f"the camera frame '{self.camera_frame}' hangs from '{chain[-1]}' (tf: "
                f"{' → '.join(chain)}), which is not a link of robot {urdf_robot.name} (from "
                f"{self.robot_source}), so the joints on {joint_topics} can't move it: give the robot "
                "that was recorded (--robot panda|pr2|PATH.urdf)"
            )
        if len(chain) > 1:
            self.warnings.append(
                f"the joints on {joint_topics} are not used: the camera's tf chain ({' → '.join(chain)}) "
                f"reaches no link of robot {urdf_robot.name}; the camera is posed by tf"
            )
        return False

    def _unposed(self, has_joints: bool, urdf_robot: RobotModel | None) -> SessionError:
        """The error of a camera that neither the joints nor tf can pose."""
        known = ", ".join(sorted(self.tf.frames)) or "none"
        if has_joints and urdf_robot is None:
            return SessionError(
                f"the session has joints ({', '.join(t for t, m in self._joint_msgs.items() if m)}) but no "
                "/robot_description and the camera has no tf pose; give --robot panda|pr2|PATH.urdf"
            )
        what = (
            "connected to neither a robot link nor the world" if has_joints else "not connected to the world"
        )
        notes = f"; {'; '.join(self.tf.conflicts)}" if self.tf.conflicts else ""
        return SessionError(
            f"the camera frame '{self.camera_frame}' of {self.depth_topic} is {what}: "
            f"no /tf or /tf_static transform leads to it (tf frames: {known}){notes}"
        )

    def _static_tf_pose(self, robot: RobotModel | None, has_joints: bool) -> None:
        """Posed by tf through static transforms only: every frame gets the same pose.

        Right for a camera on a tripod; silently wrong when the camera hangs from a robot link
        whose joints were not recorded (every frame would sit at the mount): that is an error.
        """
        world = self.world_frame
        named = self.options.world_frame is not None  # asked for: the link's own frame is meant
        if (
            robot is not None
            and robot.has_link(world)
            and world != robot.base_frame
            and not (has_joints or named)
        ):
            from . import schemas

            listed = ", ".join(self.bag.topics_of_type(schemas.JOINT_STATE)) or "none"
            raise SessionError(
                f"the camera is mounted on link '{world}' of robot {robot.name} (from {self.robot_source}) "
                f"but the session has no joint states for it (JointState topics with messages: none; all: "
                f"{listed}): without them every frame would sit at the mount. Record /joint_states, or give "
                f"--world-frame {world} to fuse in the link's own frame"
            )
        if len(self.frame_stamps) > 1:
            self.warnings.append(
                f"every frame has the same pose: the tf chain {world} → {self.camera_frame} is static "
                "(right for a fixed camera; if the camera moved, its joints or /tf were not recorded)"
            )

    def _use_joints(self, robot: RobotModel, link: str, T_link_camera: NDArray[np.float64]) -> None:
        opt = self.options
        self.pose_source = "joints"
        self.robot = robot.with_camera(link, T_link_camera, name=self.camera_frame)
        self.mount_parent, self.T_parent_camera = link, T_link_camera
        self.world_frame = robot.base_frame
        if opt.world_frame is not None and opt.world_frame != robot.base_frame:
            raise SessionError(
                f"in a session with joints the world frame is the robot base '{robot.base_frame}', "
                f"not '{opt.world_frame}'"
            )
        candidates = [opt.joints_topic] if opt.joints_topic else [t for t, m in self._joint_msgs.items() if m]
        best_err: RobotError | None = None
        for topic in sorted(candidates, key=lambda t: (t != "/joint_states", t)):
            msgs = self._joint_msgs.get(topic) or []
            if not msgs:
                continue
            try:
                robot.joint_index(msgs[0][1])
            except RobotError as err:
                best_err = best_err or RobotError(f"{topic}: {err} (robot from {self.robot_source})")
                continue
            self.joints_topic = topic
            break
        if self.joints_topic is None:
            if best_err is not None:
                raise best_err
            raise SessionError(f"joints topic {opt.joints_topic} has no message")
        index: dict[tuple[str, ...], NDArray[np.intp]] = {}
        stamps, rows, short = [], [], 0
        for stamp, names, pos in self._joint_msgs[self.joints_topic]:
            key = tuple(names)
            if key not in index:
                index[key] = robot.joint_index(names)
            idx = index[key]
            if len(pos) <= int(idx.max()):
                short += 1  # a malformed message: fewer positions than names
                continue
            stamps.append(stamp)
            rows.append(np.asarray(pos, dtype=float)[idx])
        said = out_of_order(
            np.asarray(stamps, dtype=np.int64), f"sample(s) on {self.joints_topic}", "used at its stamp"
        )
        self.warnings.extend([said] if said else [])
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        self.joint_stamps = np.asarray(stamps, dtype=np.int64)[order]
        self.joint_positions = np.asarray(rows, dtype=float).reshape(-1, len(robot.joint_names))[order]
        if short:
            self.warnings.append(
                f"{short} message(s) on {self.joints_topic} have fewer positions than joint names; "
                "they are not used"
            )
        self._check_joint_samples(robot)

    def _check_joint_samples(self, robot: RobotModel) -> None:
        """Drop non-finite joint samples and warn of what can't be the arm's (see :func:`checked_joints`)."""
        joints, warnings = checked_joints(
            JointSamples(self.joint_stamps, self.joint_positions), robot, self.joints_topic or ""
        )
        self.joint_stamps, self.joint_positions = joints
        self.warnings.extend(warnings)

    # -- poses ---------------------------------------------------------------------------

    def _compute_poses(self) -> PoseTable:
        tol = self.options.tolerance_ns
        if self.pose_source == "joints":
            assert self.robot is not None
            joints = JointSamples(self.joint_stamps, self.joint_positions)
            return joint_poses(self.robot, joints, self.frame_stamps, tol)
        return tf_poses(self.tf, self.world_frame, self.camera_frame, self.frame_stamps, tol)

    def _check_camera_moves(self) -> None:
        if self.pose_source == "joints":
            warning = still_camera(self.poses, self.mount_parent or "", self.joints_topic or "")
            self.warnings.extend([warning] if warning else [])

    def intrinsics_at(self, stamp_ns: int) -> Intrinsics:
        series = self.intrinsics_series
        best = series[0][1]
        for stamp, intr in series:
            if stamp <= stamp_ns:
                best = intr
        return best

    @property
    def intrinsics(self) -> Intrinsics:
        """The first intrinsics of the recording."""
        return self.intrinsics_series[0][1]

    # -- frames ----------------------------------------------------------------------------

    def decode(self, raw: RawMessage) -> NDArray[np.float32]:
        try:
            msg = self.bag.decode(raw)
            if self.depth_type == schemas.IMAGE:
                return decode_image(msg, self.depth_topic)
            return decode_compressed_depth(msg, self.depth_topic)
        except OcclugraspError:
            raise
        except _MALFORMED as err:
            raise SessionError(
                f"a depth message on {self.depth_topic} is malformed ({type(err).__name__}: {err})"
            ) from err

    def frames(self, max_frames: int | None = None, *, include_unposed: bool = False) -> Iterator[DepthFrame]:
        """Posed depth frames in storage order (frames without a pose are skipped, see ``poses``)."""
        poses = self.poses
        k = -1
        count = 0
        for raw in self.bag.raw([self.depth_topic]):
            k += 1
            if k >= len(poses.stamps_ns):
                break  # a file changed under us; stay within what was indexed
            if not poses.valid[k] and not include_unposed:
                continue
            if max_frames is not None and count >= max_frames:
                return
            depth = self.decode(raw)
            intr = self.intrinsics_at(int(poses.stamps_ns[k]))
            if depth.shape != (intr.height, intr.width):
                raise SessionError(
                    f"a depth image on {self.depth_topic} is {depth.shape[1]}×{depth.shape[0]} but "
                    f"{self.camera_info_topic} says {intr.width}×{intr.height}"
                )
            joints = None if poses.joints is None else poses.joints[k]
            count += 1
            yield DepthFrame(int(poses.stamps_ns[k]), depth, intr, poses.T_world_camera[k], joints)

    # -- description -----------------------------------------------------------------------

    def describe(self, sample_frames: int = 8) -> dict[str, Any]:
        """What ``ros2 bag info`` shows plus what occlugrasp understood, as a JSON-ready dict."""
        return describe_session(self, sample_frames)


def _urdf_name(urdf: str) -> str:
    import re

    m = re.search(r"<robot[^>]*\bname\s*=\s*['\"]([^'\"]+)['\"]", urdf)
    return m.group(1) if m else "urdf"


def open_session(path: str | Path, options: SessionOptions | None = None, **kwargs: Any) -> Session:
    """Open a rosbag2 recording (folder or ``.mcap``) as posed depth frames.

    ``options`` or keyword arguments of :class:`SessionOptions`. Raises :class:`SessionError`
    (or :class:`RobotError`) naming what is missing or malformed.
    """
    if options is None:
        options = SessionOptions(**kwargs)
    elif kwargs:
        raise TypeError("give options or keyword arguments, not both")
    path = Path(path)
    bag = open_bag(path)
    try:
        return Session(path, bag, options)
    except SessionError as err:
        # What is missing may be missing because the file is cut short or damaged: say so.
        damage = [t.describe() for t in bag.truncation] + bag.damage()
        if damage:
            raise SessionError(f"{err} (note: {'; '.join(damage)})") from err
        raise
    except OcclugraspError:
        raise
    except _MALFORMED as err:
        raise SessionError(f"{path}: malformed message ({type(err).__name__}: {err})") from err
