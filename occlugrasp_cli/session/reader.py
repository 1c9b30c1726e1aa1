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
from ..transforms import matrix_to_quat_xyzw
from . import schemas
from .bag import Bag, RawMessage, open_bag
from .depth import (
    IMAGE_ENCODINGS,
    SUPPORTED_DEPTH,
    Intrinsics,
    compressed_depth_format,
    decode_compressed_depth,
    decode_image,
)
from .tf import TransformBuffer, TransformLookupError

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


@dataclass(frozen=True)
class PoseTable:
    """Poses of every depth frame, in storage order.

    ``stamps_ns`` (F,); ``T_world_camera`` (F, 4, 4), NaN where not ``valid``; ``joints`` (F, n)
    or None; ``valid`` (F,) bool; ``reasons`` (F,) why a frame has no pose ("" when it has one).
    """

    stamps_ns: NDArray[np.int64]
    T_world_camera: NDArray[np.float64]
    joints: NDArray[np.float64] | None
    valid: NDArray[np.bool_]
    reasons: tuple[str, ...]

    @property
    def skipped(self) -> dict[str, int]:
        return dict(Counter(r for r in self.reasons if r))


def _cdr_header(data: bytes) -> tuple[int, str]:
    """(stamp_ns, frame_id) from the leading std_msgs/Header of a CDR message, without decoding the rest."""
    end = "<" if data[1] & 1 else ">"
    sec, nsec, n = struct.unpack_from(end + "iII", data, 4)
    frame_id = data[16 : 16 + max(n - 1, 0)].decode(errors="replace")
    return sec * 1_000_000_000 + nsec, frame_id


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _parent_ns(topic: str) -> str:
    topic = topic.removesuffix("/compressedDepth").removesuffix("/compressed")
    return topic.rsplit("/", 1)[0]


class Session:
    """A recording opened for fusion. Use :func:`open_session`."""

    def __init__(self, path: Path, bag: Bag, options: SessionOptions) -> None:
        self.path = path
        self.name = path.stem if path.is_file() else path.name
        self.bag = bag
        self.options = options
        self.warnings: list[str] = [*bag.warnings, *(t.describe() for t in bag.truncation)]
        self._find_depth()
        self._find_camera_info()
        self._read_aux()
        # _read_aux has read every chunk that holds depth or aux messages: their damage is known.
        self.warnings.extend(bag.damage())
        self._find_robot_and_mount()
        self.poses = self._compute_poses()

    # -- topic detection ---------------------------------------------------------------

    def _first(self, topics: list[str]) -> dict[str, tuple[RawMessage, Any]]:
        out: dict[str, tuple[RawMessage, Any]] = {}
        for raw, msg in self.bag.messages(topics):
            out.setdefault(raw.topic, (raw, msg))
            if len(out) == len(topics):
                break
        return out

    def _find_depth(self) -> None:
        bag, opt = self.bag, self.options
        images = bag.topics_of_type(schemas.IMAGE, schemas.COMPRESSED_IMAGE)
        if opt.depth_topic is not None:
            if opt.depth_topic not in bag.topics:
                raise SessionError(
                    f"depth topic {opt.depth_topic} is not in the recording; image topics: "
                    f"{', '.join(images) or 'none'}"
                )
            if opt.depth_topic not in images:
                raise SessionError(
                    f"topic {opt.depth_topic} is {bag.topics[opt.depth_topic].type}, not an image; "
                    f"supported: {SUPPORTED_DEPTH}"
                )
            images = [opt.depth_topic]
        if not images:
            raise SessionError(
                "no depth topic: the recording has no sensor_msgs/msg/Image or CompressedImage topic "
                f"(topics: {', '.join(bag.topics) or 'none'}); supported: {SUPPORTED_DEPTH}"
            )
        first = self._first(images)
        candidates: list[tuple[float, str, str]] = []
        rejected: list[str] = []
        for topic in images:
            if topic not in first:
                rejected.append(f"{topic} has no intact message")
                continue
            _, msg = first[topic]
            if bag.topics[topic].type == schemas.IMAGE:
                fmt = str(msg.encoding)
                ok = fmt in IMAGE_ENCODINGS
                label = f"encoding {fmt}"
            else:
                fmt = str(msg.format)
                parsed = compressed_depth_format(fmt)
                ok = parsed is not None and parsed[1] == "png" and parsed[0] in ("16UC1", "32FC1")
                label = f"format '{fmt}'"
            if not ok:
                rejected.append(f"{topic} has {label}")
                continue
            score = 2.0 * ("depth" in topic) - 1.0 * ("aligned" in topic) + 0.5 * ("compressed" not in topic)
            candidates.append((score, topic, fmt))
        if not candidates:
            raise SessionError(f"no depth topic: {'; '.join(rejected)}; supported: {SUPPORTED_DEPTH}")
        candidates.sort(key=lambda c: (-c[0], c[1]))
        _, self.depth_topic, self.depth_encoding = candidates[0]
        self.depth_type = bag.topics[self.depth_topic].type
        self.other_depth_topics = [c[1] for c in candidates[1:]]
        _, msg = first[self.depth_topic]
        self.camera_frame = str(msg.header.frame_id).lstrip("/")

    def _find_camera_info(self) -> None:
        bag, opt = self.bag, self.options
        infos = bag.topics_of_type(schemas.CAMERA_INFO)
        if opt.camera_info_topic is not None:
            if opt.camera_info_topic not in infos:
                raise SessionError(
                    f"camera info topic {opt.camera_info_topic} is not a sensor_msgs/msg/CameraInfo topic "
                    f"of the recording; CameraInfo topics: {', '.join(infos) or 'none'}"
                )
            infos = [opt.camera_info_topic]
        if not infos:
            raise SessionError(
                f"no sensor_msgs/msg/CameraInfo topic: the intrinsics of {self.depth_topic} are needed "
                "(record its camera_info topic too)"
            )
        first = self._first(infos)
        frames = {t: str(m.header.frame_id).lstrip("/") for t, (_, m) in first.items()}
        same_frame = [t for t in infos if frames.get(t) == self.camera_frame]
        sibling = [t for t in infos if _parent_ns(t) == _parent_ns(self.depth_topic)]
        if opt.camera_info_topic is not None:
            chosen = opt.camera_info_topic
        else:
            ranked = sorted(same_frame, key=lambda t: (t not in sibling, t))
            if not ranked:
                listing = ", ".join(f"{t} ({frames.get(t, '?')})" for t in infos)
                raise SessionError(
                    f"no CameraInfo for the depth frame '{self.camera_frame}' of {self.depth_topic}; "
                    f"CameraInfo topics and their frames: {listing}; name one with --camera-info-topic"
                )
            chosen = ranked[0]
        self.camera_info_topic = chosen

    def _read_aux(self) -> None:
        """One pass over everything but depth pixels: stamps, intrinsics, joints, tf, URDF."""
        bag, opt = self.bag, self.options
        joint_topics = bag.topics_of_type(schemas.JOINT_STATE)
        if opt.joints_topic is not None and opt.joints_topic not in joint_topics:
            raise SessionError(
                f"joints topic {opt.joints_topic} is not a sensor_msgs/msg/JointState topic of the recording; "
                f"JointState topics: {', '.join(joint_topics) or 'none'}"
            )
        tf_topics = bag.topics_of_type(schemas.TF_MESSAGE)
        desc_topics = [t for t in bag.topics_of_type(schemas.STRING) if t.endswith("robot_description")]
        wanted = [self.depth_topic, self.camera_info_topic, *joint_topics, *tf_topics, *desc_topics[:1]]

        stamps: list[int] = []
        self.intrinsics_series: list[tuple[int, Intrinsics]] = []
        joint_msgs: dict[str, list[tuple[int, list[str], list[float]]]] = {t: [] for t in joint_topics}
        self.tf = TransformBuffer()
        self.urdf: str | None = None
        for raw in bag.raw(wanted):
            if raw.topic == self.depth_topic:
                try:
                    stamp, _ = _cdr_header(raw.data)
                except struct.error:
                    stamp = raw.log_time_ns
                stamps.append(stamp if stamp > 0 else raw.log_time_ns)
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
        self.robot_source: str | None = None
        self.mount_parent: str | None = None
        self.T_parent_camera: NDArray[np.float64] | None = None
        self.joints_topic: str | None = None
        has_joints = any(self._joint_msgs.values())
        urdf_robot: RobotModel | None = None
        if opt.robot is not None:
            urdf_robot, self.robot_source = load_robot(opt.robot), "--robot " + opt.robot
        elif self.urdf is not None:
            urdf_robot = RobotModel.from_urdf(self.urdf, name=_urdf_name(self.urdf))
            self.robot_source = self.robot_description_topic
        chain = self.tf.ancestors(self.camera_frame)
        for loop in self.tf.cycles:
            if set(loop) & set(chain):
                raise SessionError(
                    f"tf has a cycle through the camera's frames: {' → '.join(loop)}; a tf tree gives each "
                    "frame one parent, so which way the camera is mounted is ambiguous: fix the recording's "
                    "/tf_static (or /tf)"
                )
        joint_topics = ", ".join(t for t, m in self._joint_msgs.items() if m)

        if has_joints and urdf_robot is not None:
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
                return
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
        known = ", ".join(sorted(self.tf.frames)) or "none"
        if has_joints and urdf_robot is None:
            raise SessionError(
                f"the session has joints ({', '.join(t for t, m in self._joint_msgs.items() if m)}) but no "
                "/robot_description and the camera has no tf pose; give --robot panda|pr2|PATH.urdf"
            )
        what = (
            "connected to neither a robot link nor the world" if has_joints else "not connected to the world"
        )
        notes = f"; {'; '.join(self.tf.conflicts)}" if self.tf.conflicts else ""
        raise SessionError(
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
        stamps, rows = [], []
        for stamp, names, pos in self._joint_msgs[self.joints_topic]:
            key = tuple(names)
            if key not in index:
                index[key] = robot.joint_index(names)
            idx = index[key]
            if len(pos) <= int(idx.max()):
                continue  # a malformed message: fewer positions than names
            stamps.append(stamp)
            rows.append(np.asarray(pos, dtype=float)[idx])
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        self.joint_stamps = np.asarray(stamps, dtype=np.int64)[order]
        self.joint_positions = np.asarray(rows, dtype=float).reshape(-1, len(robot.joint_names))[order]
        self._check_joint_samples(robot)

    def _check_joint_samples(self, robot: RobotModel) -> None:
        """Warn of joint samples that can't be the arm's: far outside its limits, or not finite.

        Non-finite samples are dropped (a frame near them gets no pose rather than a NaN pose);
        samples beyond the limits are kept (the limits may be the URDF's, stricter than the arm).
        """
        q = self.joint_positions
        finite = np.all(np.isfinite(q), axis=1)
        if not finite.all():
            self.warnings.append(
                f"{int((~finite).sum())} joint sample(s) on {self.joints_topic} hold NaN or inf; they are not used"
            )
            self.joint_stamps, self.joint_positions = self.joint_stamps[finite], q[finite]
            q = self.joint_positions
        if not len(q):
            return
        margin = 0.1  # [rad] encoders and URDF limits disagree by less than this on real arms
        lo, hi = robot.limits.lower, robot.limits.upper
        over = np.maximum(lo - margin - q, q - hi - margin)  # > 0: outside the limits by more than margin
        bad = over > 0
        if bad.any():
            j = int(np.argmax(over.max(axis=0)))
            k = int(np.argmax(over[:, j]))
            self.warnings.append(
                f"{int(bad.any(axis=1).sum())} joint sample(s) on {self.joints_topic} lie outside {robot.name}'s "
                f"joint limits by more than {margin} rad (worst: {robot.joint_names[j]} = {q[k, j]:.3f} rad, "
                f"limits [{lo[j]:.3f}, {hi[j]:.3f}]): is this the robot that was recorded?"
            )

    # -- poses ---------------------------------------------------------------------------

    def _compute_poses(self) -> PoseTable:
        stamps = self.frame_stamps
        F = len(stamps)
        T = np.full((F, 4, 4), np.nan)
        valid = np.zeros(F, dtype=bool)
        reasons = [""] * F
        tol = self.options.tolerance_ns
        joints_out: NDArray[np.float64] | None = None
        if self.pose_source == "joints":
            assert self.robot is not None
            js, jq = self.joint_stamps, self.joint_positions
            n = jq.shape[1]
            joints_out = np.full((F, n), np.nan)
            if len(js):
                i = np.searchsorted(js, stamps)
                lo, hi = np.clip(i - 1, 0, len(js) - 1), np.clip(i, 0, len(js) - 1)
                near = np.minimum(np.abs(js[lo] - stamps), np.abs(js[hi] - stamps))
                ok = near <= tol
                span = (js[hi] - js[lo]).astype(float)
                s = np.where(span > 0, (stamps - js[lo]) / np.where(span > 0, span, 1.0), 0.0)
                s = np.clip(s, 0.0, 1.0)
                q = jq[lo] + s[:, None] * (jq[hi] - jq[lo])
                joints_out[ok] = q[ok]
                valid = ok
                if ok.any():
                    T[ok] = self.robot.T_world_camera(q[ok])
                for k in np.flatnonzero(~ok):
                    reasons[k] = f"no joint sample within {tol / 1e6:g} ms"
            else:
                reasons = [f"no joint sample within {tol / 1e6:g} ms"] * F
        else:
            for k, stamp in enumerate(stamps):
                try:
                    T[k] = self.tf.lookup(self.world_frame, self.camera_frame, int(stamp), tol)
                    valid[k] = True
                except TransformLookupError as err:
                    reasons[k] = str(err)
        return PoseTable(stamps, T, joints_out, valid, tuple(reasons))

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
        bag = self.bag
        times = [s for s in self.frame_stamps.tolist()]
        span_s = (max(times) - min(times)) / 1e9 if len(times) > 1 else 0.0
        files = [{"path": str(p), "bytes": p.stat().st_size} for p in bag.files]
        start = end = None
        if bag.metadata is not None:
            start = bag.metadata.get("starting_time", {}).get("nanoseconds_since_epoch")
            dur = bag.metadata.get("duration", {}).get("nanoseconds")
            end = None if start is None or dur is None else start + dur
        depth_range = self._depth_range(sample_frames)
        intr = self.intrinsics
        out: dict[str, Any] = {
            "schema": "occlugrasp/info/1",
            "path": str(self.path),
            "name": self.name,
            "storage": "mcap",
            "files": files,
            "bytes": sum(f["bytes"] for f in files),
            "message_count": bag.message_count,
            "starting_time_ns": start,
            "ending_time_ns": end,
            "topics": [
                {"name": t.name, "type": t.type, "count": t.count, "serialization_format": "cdr"}
                for t in bag.topics.values()
            ],
            "warnings": list(self.warnings) + list(self.tf.conflicts),
            "depth": {
                "topic": self.depth_topic,
                "type": self.depth_type,
                "encoding": self.depth_encoding,
                "frame_id": self.camera_frame,
                "frames": len(times),
                "rate_hz": (len(times) - 1) / span_s if span_s > 0 else None,
                "width": intr.width,
                "height": intr.height,
                "range_m": depth_range,
                "other_depth_topics": self.other_depth_topics,
            },
            "camera_info": {"topic": self.camera_info_topic, **intr.to_dict()},
            "pose_source": self.pose_source,
            "world_frame": self.world_frame,
            "tf_topics": self.tf_topics,
            "robot": None,
            "joints": None,
            "camera_mount": None,
            "poses": {
                "frames": len(times),
                "posed": int(self.poses.valid.sum()),
                "skipped": self.poses.skipped,
                "tolerance_ms": self.options.pose_tolerance_ms,
            },
        }
        if self.robot is not None:
            out["robot"] = {
                "name": self.robot.name,
                "source": self.robot_source,
                "base_frame": self.robot.base_frame,
                "joints": list(self.robot.joint_names),
            }
        if self.pose_source == "joints":
            js = self.joint_stamps
            span = (js[-1] - js[0]) / 1e9 if len(js) > 1 else 0.0
            out["joints"] = {
                "topic": self.joints_topic,
                "samples": len(js),
                "rate_hz": (len(js) - 1) / span if span > 0 else None,
            }
            assert self.T_parent_camera is not None
            out["camera_mount"] = {
                "parent": self.mount_parent,
                "child": self.camera_frame,
                "xyz": self.T_parent_camera[:3, 3].tolist(),
                "quat_xyzw": matrix_to_quat_xyzw(self.T_parent_camera[:3, :3]).tolist(),
            }
        return out

    def _depth_range(self, sample_frames: int) -> list[float] | None:
        """1st and 99th percentile of valid depth [m] over up to ``sample_frames`` evenly spread frames."""
        F = len(self.frame_stamps)
        if F == 0:
            return None
        pick = set(np.linspace(0, F - 1, min(sample_frames, F)).round().astype(int).tolist())
        vals = []
        for k, raw in enumerate(self.bag.raw([self.depth_topic])):
            if k in pick:
                d = self.decode(raw)
                vals.append(d[d > 0][::7])
            if k >= max(pick):
                break
        v = np.concatenate(vals) if vals else np.zeros(0)
        if v.size == 0:
            return None
        lo, hi = np.percentile(v, [1, 99])
        return [round(float(lo), 4), round(float(hi), 4)]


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
