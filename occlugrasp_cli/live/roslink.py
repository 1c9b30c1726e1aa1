"""A ROS 2 arm over rosbridge (``rosbridge://HOST:PORT``): the :class:`~.link.RobotLink` a real robot
is driven through, with occlugrasp's own rosbridge client (:mod:`occlugrasp_cli.rosbridge.client`;
docs/robot.md says why not roslibpy).

Three connections, so that images never delay control and a stop never waits behind a goal:
``control`` (joint states, ``/tf_static``, ``/robot_description``, the trajectories and the
gripper), ``camera`` (depth and camera info, throttled to the camera rate, CBOR by default) and
``stop``. Trajectories go to ros2_control's joint trajectory controller as
``FollowJointTrajectory`` goals (``trajectory_mode = "action"``) or as ``JointTrajectory``
messages on its command topic (``"topic"``, followed through the joint states); the gripper is
franka_msgs' ``Grasp``/``Move`` (``gripper = "franka"``) or control_msgs' ``GripperCommand``
(``"gripper_command"``).

A stop cancels the running goal on the connection that sent it (the controller then holds where it
is), then sends a hold (one point at the newest joint state) on the stop connection: a goal, which
preempts any other, or a message on the command topic. (The controller refuses an empty
trajectory, so that is never the stop.) Guards on top of the loop's safety checks:

- a command is sent only while every connection is up and the last joint state is fresh
  (:attr:`RobotConfig.state_timeout_s`), and a trajectory only when its first point is the current
  state and it was never sent before;
- a connection that drops stops the arm at once, from the reader thread that noticed it, through
  the connections still up; the trajectory ends in a fault. Nothing is queued while a connection is
  down (a send on it fails), so nothing stale is replayed. With :attr:`RobotConfig.reconnect` the
  link connects again in the background, and then refuses every command until a joint state has
  come on the new connections *and* the loop has read it (:meth:`RosbridgeLink.joint_states`),
  i.e. until the loop has seen where the arm really is and planned anew;
- while a trajectory runs, the watchdog stops the arm when joint states or depth frames stop
  arriving, or the trajectory outlives its duration by :attr:`RobotConfig.goal_margin_s`;
- :meth:`RosbridgeLink.close` (also on Ctrl-C in the loop) stops the arm first.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import dataclass, fields
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import OcclugraspError
from ..grasping.poses import gripper_for
from ..robot import BUILTIN_ROBOTS, RobotModel, builtin_robot, load_robot
from ..rosbridge import MessageError, depth_of, intrinsics_of, joints_of, stamp_of, transforms_of
from ..rosbridge.client import COMPRESSIONS, ClientError, NotConnectedError, RosbridgeClient
from ..session import DepthFrame, Intrinsics
from ..session.tf import TransformBuffer, TransformLookupError
from .link import ExecutionStatus, GripperResult, JointState, LinkError, RobotInfo, Trajectory

__all__ = [
    "GRIPPERS",
    "TRAJECTORY_MODES",
    "RobotConfig",
    "RosbridgeLink",
    "hold_trajectory",
    "parse_rosbridge_uri",
]

log = logging.getLogger(__name__)

TRAJECTORY_MODES = ("action", "topic")
GRIPPERS = ("franka", "gripper_command")
CONNECTIONS = ("control", "camera", "stop")
_POSE_TOLERANCE_NS = 20_000_000  # a frame is posed by joint states at most 20 ms from its stamp
_HISTORY = 1000  # joint states kept for posing frames (10 s at 100 Hz)
_UNPOSED = 8  # frames waiting for the joint states of their stamp (the oldest are dropped)
_HOLD_S = 0.1  # [s] time_from_start of the hold point a stop sends
_RECONNECT_S = 0.5  # [s] between attempts to connect again
_CHOICES = {"camera_compression": COMPRESSIONS, "trajectory_mode": TRAJECTORY_MODES, "gripper": GRIPPERS}
_FJT = "control_msgs/action/FollowJointTrajectory"
_JT = "trajectory_msgs/msg/JointTrajectory"


@dataclass(frozen=True)
class RobotConfig:
    """What differs between robots (the robot file; defaults: a Panda with a RealSense on its hand).

    Attributes:
        robot: a built-in robot (``panda``, ``pr2``) or a URDF path; None: the URDF the robot
            publishes on ``robot_description``.
        robot_description: the latched ``std_msgs/String`` topic with the URDF.
        tip_link: the arm's last link in a URDF read from the robot (default: a built-in robot's of
            the same name, else the end of the longest chain).
        joint_states, depth, camera_info: topics.
        camera_compression: how rosbridge sends depth: ``cbor`` (binary) or ``none`` (JSON, base64).
        trajectory_mode: ``action`` (``FollowJointTrajectory`` goals) or ``topic`` (``JointTrajectory``
            messages on ``trajectory_topic``, followed through the joint states).
        trajectory_action, trajectory_topic: the trajectory controller's action and command topic.
        gripper: ``franka`` (franka_msgs ``Grasp`` to close, ``Move`` to open) or ``gripper_command``
            (control_msgs ``GripperCommand`` on ``gripper_action``, position = one finger's [m]).
        grasp_action, move_action, gripper_action: the gripper's actions.
        camera_rate_hz: depth frames asked for per second (the server throttles to it) [Hz].
        connect_timeout_s: how long to wait for the connections and the first messages [s].
        state_timeout_s: joint states older than this are stale: nothing is sent [s].
        frame_timeout_s: no depth frame for this long while a trajectory runs stops it [s].
        goal_margin_s: how much longer than its duration a trajectory may run before it is stopped [s].
        gripper_timeout_s: longest a gripper command may take [s].
        start_tolerance: largest difference [rad] of a trajectory's first point from the current
            joints (and, in topic mode, of the joints from its last point at its end).
        grasp_force: [N] the gripper's force when closing.
        reconnect: connect again after a connection drops (commands wait for a fresh state).
    """

    robot: str | None = None
    robot_description: str = "/robot_description"
    tip_link: str | None = None
    joint_states: str = "/joint_states"
    depth: str = "/camera/camera/depth/image_rect_raw"
    camera_info: str = "/camera/camera/depth/camera_info"
    camera_compression: str = "cbor"
    trajectory_mode: str = "action"
    trajectory_action: str = "/panda_arm_controller/follow_joint_trajectory"
    trajectory_topic: str = "/panda_arm_controller/joint_trajectory"
    gripper: str = "franka"
    grasp_action: str = "/panda_gripper/grasp"
    move_action: str = "/panda_gripper/move"
    gripper_action: str = "/panda_gripper/gripper_action"
    camera_rate_hz: float = 10.0
    connect_timeout_s: float = 10.0
    state_timeout_s: float = 0.25
    frame_timeout_s: float = 2.0
    goal_margin_s: float = 5.0
    gripper_timeout_s: float = 15.0
    start_tolerance: float = 0.01
    grasp_force: float = 20.0
    reconnect: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value, what = getattr(self, f.name), f"robot setting {f.name}"
            if f.name in _CHOICES:
                # In the words `sim serve --robot-config`'s test matches (tests/test_cli_serve.py).
                if value not in _CHOICES[f.name]:
                    raise LinkError(f"{what} = {value!r} is unknown; valid: {', '.join(_CHOICES[f.name])}")
            elif f.type == "float":
                checks.number(value, what, LinkError, gt=0)
            elif f.type == "bool":
                checks.flag(value, what, LinkError)
            elif value is not None or "None" not in f.type:
                checks.name(value, what, LinkError)


def parse_rosbridge_uri(uri: str) -> tuple[str, int]:
    """(host, port) of ``rosbridge://HOST:PORT``."""
    try:
        parts = urlsplit(uri)
        port = parts.port
    except ValueError:  # an unclosed [IPv6 bracket, a port out of range
        parts, port = urlsplit(""), None
    if parts.scheme != "rosbridge" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise LinkError(
            f"{uri!r} is not a rosbridge URI; valid: rosbridge://HOST:PORT (e.g. rosbridge://127.0.0.1:9090)"
        )
    return parts.hostname, port


def hold_trajectory(joint_names: tuple[str, ...], q: NDArray[np.float64]) -> dict[str, Any]:
    """A ``JointTrajectory`` that holds the arm at ``q`` [rad]: one point, at rest, :data:`_HOLD_S` ahead."""
    ns = int(_HOLD_S * 1e9)
    point = {
        "positions": [float(x) for x in q],
        "velocities": [0.0] * len(q),
        "accelerations": [],
        "effort": [],
        "time_from_start": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000},
    }
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(joint_names),
        "points": [point],
    }


def model_from_description(urdf: str, tip_link: str | None = None) -> RobotModel:
    """The arm model of a URDF a robot publishes, named after its ``<robot name>``; a built-in
    robot's name brings its arm chain (tip link, locked joints) unless ``tip_link`` is given."""
    try:
        name = ET.fromstring(urdf).get("name") or "urdf"
    except ET.ParseError as err:
        raise LinkError(f"the robot description is not URDF: {err}") from err
    if tip_link is None and name in BUILTIN_ROBOTS:
        known = builtin_robot(name)
        return RobotModel.from_urdf(urdf, name=name, tip_link=known.tip_link, locked=known.locked)
    return RobotModel.from_urdf(urdf, name=name, tip_link=tip_link)


class _Goal:
    """One trajectory's state, set from the connections' threads."""

    def __init__(self, duration_s: float, t0_ns: int, last: NDArray[np.float64]) -> None:
        self.duration_s, self.t0_ns, self.last = duration_s, t0_ns, last
        self.state, self.reason = "running", ""
        self.done = threading.Event()
        self.id: str | None = None  # the action goal's, in action mode
        self.halting = False  # a lost connection's stop is under way

    def end(self, state: str, reason: str = "") -> bool:
        """End it (the first end wins); whether this call ended it."""
        if self.done.is_set():
            return False
        self.state, self.reason = state, reason
        self.done.set()
        return True


class RosbridgeLink:
    """An arm behind a rosbridge server at ``uri`` (module docstring)."""

    def __init__(self, uri: str, config: RobotConfig | None = None) -> None:
        self.uri = uri
        self.config = cfg = config or RobotConfig()
        host, port = parse_rosbridge_uri(uri)
        self._url = f"ws://{host}:{port}"
        self._lock = threading.RLock()
        self._joints: list[JointState] = []
        self._history: deque[tuple[int, NDArray[np.float64]]] = deque(maxlen=_HISTORY)
        self._frames: list[DepthFrame] = []
        self._unposed: deque[tuple[int, NDArray[np.float32], Intrinsics]] = deque(maxlen=_UNPOSED)
        self._last_state: tuple[int, float] | None = None  # (stamp [ns], when received [monotonic s])
        self._last_frame: float | None = None  # [monotonic s] when the newest depth frame came
        self._reported: tuple[str, ...] | None = None
        self._fingers: NDArray[np.float64] | None = None
        self._intrinsics: Intrinsics | None = None
        self._camera_frame: str | None = None
        self._description: str | None = None
        self._tf = TransformBuffer()
        self._goal: _Goal | None = None
        self._sent: list[Trajectory] = []  # every trajectory sent (a trajectory is sent once)
        self._lost: str | None = None
        self._closed = False
        self._stale_until_read: float | None = None  # after a reconnect: [monotonic s] it came back
        self._reconnector: threading.Thread | None = None
        self.dropped_frames = 0
        self.events: list[tuple[float, str]] = []  # (monotonic s, what) of losses, stops, reconnects
        self._conns: dict[str, RosbridgeClient] = {}
        self._unexpected_before = 0  # of connections replaced after a drop
        self.robot_model: RobotModel | None = load_robot(cfg.robot) if cfg.robot is not None else None
        try:
            for name in CONNECTIONS:
                self._open(name, cfg.connect_timeout_s)
            if self.robot_model is None:
                self.robot_model = self._read_description()
            self._arm = self.robot_model.joint_names
            self._info = self._wait_for_robot()
        except (ClientError, OcclugraspError) as err:
            self.close()
            raise LinkError(str(err).replace(self._url, self.uri)) from err

    # -- connections -------------------------------------------------------------------------

    def _open(self, name: str, timeout_s: float) -> None:
        cfg = self.config
        conn = RosbridgeClient(
            self._url, name=name, timeout_s=timeout_s, on_close=lambda why: self._on_lost(name, why)
        )
        if name == "control":
            if self.robot_model is None and self._description is None:
                conn.subscribe(cfg.robot_description, "std_msgs/msg/String", self._on_description)
            conn.subscribe(cfg.joint_states, "sensor_msgs/msg/JointState", self._on_joints)
            conn.subscribe("/tf_static", "tf2_msgs/msg/TFMessage", self._on_tf)
        elif name == "camera":
            throttle = int(1000 / cfg.camera_rate_hz)
            # Camera info stays JSON: rosbridge_suite's ROS 2 CBOR conversion fails on fixed-size
            # arrays (CameraInfo's k, r, p), and the message is small anyway.
            conn.subscribe(
                cfg.camera_info,
                "sensor_msgs/msg/CameraInfo",
                self._on_info,
                throttle_ms=throttle,
                queue_length=1,
            )
            conn.subscribe(
                cfg.depth,
                "sensor_msgs/msg/Image",
                self._on_depth,
                throttle_ms=throttle,
                queue_length=1,
                compression=cfg.camera_compression,
            )
        old = self._conns.get(name)
        if old is not None:
            self._unexpected_before += old.unexpected
        self._conns[name] = conn

    def _on_lost(self, name: str, why: str) -> None:
        """A connection ended (its reader thread): stop the arm through what is still up, at once."""
        with self._lock:
            if self._closed:
                return
            self.events.append((time.monotonic(), f"lost {name}"))
            if self._lost is None:
                self._lost = f"the {name} connection {why}"
            goal = self._goal
            if goal is not None and (goal.done.is_set() or goal.halting):
                goal = None  # nothing runs, or its stop is under way
            if goal is not None:
                goal.halting = True
        if goal is not None:  # stop first, then say it ended: whoever waits on it finds the arm stopped
            self._halt()
            goal.end("fault", f"the {name} connection {why} during the trajectory")
        if self.config.reconnect:
            self._start_reconnecting()

    def _start_reconnecting(self) -> None:
        with self._lock:
            if self._reconnector is not None and self._reconnector.is_alive():
                return
            self._reconnector = threading.Thread(
                target=self._reconnect, name="rosbridge-reconnect", daemon=True
            )
            self._reconnector.start()

    def _reconnect(self) -> None:
        time.sleep(_RECONNECT_S)  # the other connections of a link that went down notice it meanwhile
        while not self._closed:
            down = [n for n in CONNECTIONS if not self._conns[n].connected]
            if not down:
                with self._lock:
                    self._lost = None
                    self._stale_until_read = time.monotonic()
                    self.events.append((self._stale_until_read, "reconnected"))
                return
            for name in down:
                try:
                    self._open(name, 2.0)
                except ClientError:
                    break
            else:
                continue
            time.sleep(_RECONNECT_S)

    def usable(self) -> str | None:
        """Why no command may be sent now (module docstring), or None."""
        return self._usable()

    def _usable(self) -> str | None:
        if self._lost is not None:
            return f"{self._lost}; nothing is sent until every connection is back and the state is fresh"
        down = [n for n, c in self._conns.items() if not c.connected]
        if down:
            return f"the {', '.join(down)} connection is down"
        last = self._last_state
        if last is None or time.monotonic() - last[1] > self.config.state_timeout_s:
            age = "none yet" if last is None else f"{time.monotonic() - last[1]:.2f} s old"
            return f"the joint state is stale ({age}; at most {self.config.state_timeout_s:g} s)"
        back = self._stale_until_read
        if back is not None:
            if last[1] <= back:
                return "no joint state has come since the link was connected again"
            return "the joint states since the link was connected again have not been read (plan anew)"
        return None

    def _read_description(self) -> RobotModel:
        topic, timeout = self.config.robot_description, self.config.connect_timeout_s
        end = time.monotonic() + timeout
        while self._description is None and time.monotonic() < end:
            time.sleep(0.01)
        if self._description is None:
            raise LinkError(
                f"{self.uri}: no robot description on {topic} within {timeout:g} s "
                "(or name the robot: robot = a built-in robot or a URDF path in the robot file)"
            )
        return model_from_description(self._description, self.config.tip_link)

    def _wait_for_robot(self) -> RobotInfo:
        end = time.monotonic() + self.config.connect_timeout_s
        missing: list[str] = []
        while time.monotonic() < end:
            missing = self._missing()
            if not missing:
                break
            time.sleep(0.02)
        if missing:
            raise LinkError(f"{self.uri}: no {', '.join(missing)} within {self.config.connect_timeout_s:g} s")
        assert self._intrinsics is not None and self._camera_frame is not None and self._reported is not None
        assert self.robot_model is not None
        chain = self._tf.ancestors(self._camera_frame)
        link = next((f for f in chain if self.robot_model.has_link(f)), None)
        try:
            if link is None:
                raise TransformLookupError(
                    f"its tf chain {' → '.join(chain)} meets no link of {self.robot_model.name}"
                )
            T = self._tf.lookup(link, self._camera_frame, None)
        except TransformLookupError as err:
            raise LinkError(
                f"{self.uri}: the camera frame {self._camera_frame} has no fixed mount on the arm: {err}"
            ) from err
        self.robot_model = self.robot_model.with_camera(link, T, name=self._camera_frame)
        robot = self.robot_model
        return RobotInfo(
            uri=self.uri,
            robot=robot,
            gripper=gripper_for(robot.name, robot.has_frame),
            intrinsics=self._intrinsics,
            camera_rate_hz=self.config.camera_rate_hz,
            camera_frame_id=self._camera_frame,
            reported_joints=self._reported,
        )

    def _missing(self) -> list[str]:
        out = []
        if self._last_state is None:
            out.append(f"joint state of {', '.join(self._arm)} on {self.config.joint_states}")
        if self._intrinsics is None:
            out.append(f"camera info on {self.config.camera_info}")
        if self._camera_frame is not None and self._camera_frame not in self._tf.frames:
            out.append(f"/tf_static transform to {self._camera_frame}")
        return out

    # -- what arrives (the connections' reader threads: keep it short) -------------------------

    def _on_description(self, msg: dict[str, Any]) -> None:
        if isinstance(msg.get("data"), str) and self._description is None:
            self._description = msg["data"]

    def _on_joints(self, msg: dict[str, Any]) -> None:
        if self.robot_model is None or not hasattr(self, "_arm"):
            return  # the arm's joint names come with its model
        got = joints_of(msg, self._arm)  # a MessageError is logged and counted by the client
        if got is None:
            return
        stamp, q, qd = got
        with self._lock:
            if self._reported is None:
                self._reported = tuple(msg["name"])
            if self._last_state is not None and stamp <= self._last_state[0]:
                return  # out of order or repeated
            self._last_state = (stamp, time.monotonic())
            self._joints.append(JointState(stamp, q, qd))
            self._history.append((stamp, q))
            fingers = [msg["position"][i] for i, n in enumerate(msg["name"]) if "finger" in n]
            if fingers:
                self._fingers = np.asarray(fingers, dtype=float)
        self._pose_frames()

    def _on_tf(self, msg: dict[str, Any]) -> None:
        for parent, child, T in transforms_of(msg):
            self._tf.add(parent, child, 0, T, static=True)

    def _on_info(self, msg: dict[str, Any]) -> None:
        try:
            intrinsics = intrinsics_of(msg)
            frame = str(msg["header"]["frame_id"]).lstrip("/")
        except (KeyError, TypeError) as err:
            raise MessageError(f"a CameraInfo without a frame id ({err})") from err
        self._intrinsics, self._camera_frame = intrinsics, frame

    def _on_depth(self, msg: dict[str, Any]) -> None:
        intr = self._intrinsics
        if intr is None or self.robot_model is None or self.robot_model.camera_frame is None:
            return  # not posable before the mount is known
        try:
            stamp, depth = stamp_of(msg, "an Image"), depth_of(msg)
        except MessageError:
            self.dropped_frames += 1
            raise
        if depth.shape != (intr.height, intr.width):
            self.dropped_frames += 1
            raise MessageError(
                f"an Image of {depth.shape[1]}×{depth.shape[0]}, not the camera's {intr.width}×{intr.height}"
            )
        with self._lock:
            self._last_frame = time.monotonic()
            self._unposed.append((stamp, depth, intr))
        self._pose_frames()

    def _pose_frames(self) -> None:
        """Pose the frames whose stamp the joint states have reached (they come on another connection)."""
        with self._lock:
            if not self._unposed or not self._history:
                return
            newest = self._history[-1][0]
            ready = [f for f in self._unposed if f[0] <= newest]
            self._unposed = deque((f for f in self._unposed if f[0] > newest), maxlen=_UNPOSED)
        assert self.robot_model is not None
        for stamp, depth, intr in ready:
            q = self._joints_at(stamp)
            if q is None:
                self.dropped_frames += 1
                continue
            T = self.robot_model.T_world_camera(q)
            with self._lock:
                self._frames.append(DepthFrame(stamp, depth, intr, T, q))

    def _joints_at(self, stamp: int) -> NDArray[np.float64] | None:
        with self._lock:
            history = list(self._history)
        if not history:
            return None
        stamps = np.array([s for s, _ in history])
        k = int(np.searchsorted(stamps, stamp))
        if 0 < k < len(stamps):
            (s0, q0), (s1, q1) = history[k - 1], history[k]
            if s1 - s0 <= 2 * _POSE_TOLERANCE_NS:
                return q0 + (q1 - q0) * (stamp - s0) / (s1 - s0)
        j = min(max(k, 0), len(stamps) - 1)
        nearest = min((j, j - 1) if j > 0 else (j,), key=lambda i: abs(stamps[i] - stamp))
        return history[nearest][1] if abs(stamps[nearest] - stamp) <= _POSE_TOLERANCE_NS else None

    # -- the protocol ----------------------------------------------------------------------------

    def describe(self) -> RobotInfo:
        return self._info

    @property
    def unexpected(self) -> int:
        """Malformed or unexpected messages from the server, skipped (all connections so far)."""
        return sum(c.unexpected for c in self._conns.values()) + self._unexpected_before

    def now_ns(self) -> int:
        with self._lock:
            last = self._last_state
        if last is None:
            return 0
        return last[0] + int((time.monotonic() - last[1]) * 1e9)

    def joint_states(self) -> list[JointState]:
        with self._lock:
            out, self._joints = self._joints, []
            back, last = self._stale_until_read, self._last_state
            if back is not None and last is not None and last[1] > back and self._lost is None:
                self._stale_until_read = None  # the loop has read where the arm is since it came back
        return out

    def frames(self) -> list[DepthFrame]:
        with self._lock:
            out, self._frames = self._frames, []
        return out

    def _q_now(self) -> NDArray[np.float64]:
        with self._lock:
            return self._history[-1][1].copy() if self._history else np.zeros(len(self._arm))

    def execute(self, trajectory: Trajectory) -> None:
        if self._goal is not None and not self._goal.done.is_set():
            raise LinkError("the arm is executing a trajectory; stop it or wait for it first")
        why = self._usable()
        if why is not None:
            raise LinkError(f"not sent: {why}")
        if any(t is trajectory for t in self._sent):
            raise LinkError(
                "not sent: this trajectory was sent before; plan a new one from the current state"
            )
        gap = float(np.max(np.abs(trajectory.q[0] - self._q_now())))
        if gap > self.config.start_tolerance:
            raise LinkError(
                f"not sent: the trajectory starts {gap:.3f} rad from the current joints "
                f"(at most {self.config.start_tolerance:g} rad)"
            )
        goal = _Goal(trajectory.duration, self.now_ns(), np.asarray(trajectory.q[-1], dtype=float))
        msg = trajectory.to_message(self._arm, 0)  # stamp 0: start now
        msg["points"], why = _strictly_timed(msg["points"])
        _at_rest_at_both_ends(msg["points"])
        if why:  # the controller would refuse it; say so without the round trip
            self._goal = goal
            goal.end("fault", f"not sent: {why}")
            return
        self._sent = [*self._sent[-99:], trajectory]
        self._goal = goal
        control = self._conns["control"]
        try:
            if self.config.trajectory_mode == "topic":
                control.publish(self.config.trajectory_topic, _JT, msg)
            else:
                goal.id = control.send_goal(
                    self.config.trajectory_action,
                    _FJT,
                    {"trajectory": msg},
                    lambda r: _trajectory_result(goal, r),
                )
        except NotConnectedError as err:
            goal.end("fault", f"not sent: {err}")
            raise LinkError(f"not sent: {err}") from err

    def wait(self, timeout_s: float) -> ExecutionStatus:
        goal = self._goal
        end = time.monotonic() + max(0.0, float(timeout_s))
        if goal is None or goal.done.is_set():  # nothing runs: the robot's time passes all the same
            time.sleep(max(0.0, end - time.monotonic()))
            if goal is None:
                return ExecutionStatus("idle", 0.0, self._q_now())
        while not goal.done.is_set():
            if self.config.trajectory_mode == "topic":
                self._follow(goal)
            stalled = self._watchdog(goal)
            if stalled is not None:
                if goal.end("fault", stalled):  # first: the stop must not turn it into "stopped"
                    self._halt()
                break
            if time.monotonic() >= end:
                break
            goal.done.wait(min(0.01, max(0.0, end - time.monotonic())))
        t_s = (self.now_ns() - goal.t0_ns) / 1e9
        return ExecutionStatus(goal.state, min(t_s, goal.duration_s), self._q_now(), goal.reason)  # type: ignore[arg-type]

    def _follow(self, goal: _Goal) -> None:
        """Topic mode: the trajectory succeeded when its time is up and the joints are at its end."""
        if (self.now_ns() - goal.t0_ns) / 1e9 < goal.duration_s:
            return
        if float(np.max(np.abs(self._q_now() - goal.last))) <= self.config.start_tolerance:
            goal.end("succeeded")

    def _watchdog(self, goal: _Goal) -> str | None:
        cfg, now = self.config, time.monotonic()
        if self._lost is not None:
            return f"{self._lost} during the trajectory"
        last = self._last_state
        if last is not None and now - last[1] > cfg.state_timeout_s:
            return f"joint states stopped arriving ({now - last[1]:.2f} s)"
        frame = self._last_frame
        if frame is not None and now - frame > cfg.frame_timeout_s:
            return f"depth frames stopped arriving ({now - frame:.2f} s)"
        if (self.now_ns() - goal.t0_ns) / 1e9 > goal.duration_s + cfg.goal_margin_s:
            return f"the trajectory ran {cfg.goal_margin_s:g} s past its {goal.duration_s:.1f} s: stalled"
        return None

    def _halt(self) -> None:
        """Cancel the running goal where it was sent (the controller holds), then hold on the stop connection."""
        goal, cfg = self._goal, self.config
        control, stop = self._conns["control"], self._conns["stop"]
        if goal is not None and goal.id is not None and control.connected:
            try:
                control.cancel_goal(cfg.trajectory_action, goal.id)
                self.events.append((time.monotonic(), "cancel sent"))
            except NotConnectedError:
                pass
        hold = hold_trajectory(self._arm, self._q_now())
        try:
            if cfg.trajectory_mode == "topic":
                stop.publish(cfg.trajectory_topic, _JT, hold)
            else:
                stop.send_goal(cfg.trajectory_action, _FJT, {"trajectory": hold}, lambda r: None)
            self.events.append((time.monotonic(), "hold sent"))
        except NotConnectedError:
            self.events.append((time.monotonic(), "hold not sent: the stop connection is down"))

    def stop(self) -> None:
        """Cancel the trajectory, then hold where the arm is (module docstring)."""
        goal = self._goal
        if goal is not None:
            goal.end("stopped", "stopped on request")
        self._halt()

    def gripper(self, close: bool) -> GripperResult:
        why = self._usable()
        if why is not None:
            return GripperResult(False, self._opening(), False, f"not sent: {why}")
        cfg, gripper = self.config, self._info.gripper
        done = threading.Event()
        out: dict[str, Any] = {}

        def result(r: dict[str, Any]) -> None:
            out["r"] = r
            done.set()

        if cfg.gripper == "gripper_command":
            position = 0.0 if close else 0.5 * gripper.max_opening
            action, kind = cfg.gripper_action, "control_msgs/action/GripperCommand"
            args: dict[str, Any] = {"command": {"position": position, "max_effort": cfg.grasp_force}}
        elif close:
            action, kind = cfg.grasp_action, "franka_msgs/action/Grasp"
            args = {
                "width": 0.0,
                "speed": 0.05,
                "force": cfg.grasp_force,
                "epsilon": {"inner": 0.005, "outer": gripper.max_opening},
            }
        else:
            action, kind = cfg.move_action, "franka_msgs/action/Move"
            args = {"width": gripper.max_opening, "speed": 0.1}
        try:
            self._conns["control"].send_goal(action, kind, args, result)
        except NotConnectedError as err:
            return GripperResult(False, self._opening(), False, f"not sent: {err}")
        if not done.wait(cfg.gripper_timeout_s):
            return GripperResult(
                False, self._opening(), False, f"the gripper did not answer in {cfg.gripper_timeout_s:g} s"
            )
        time.sleep(2 * cfg.state_timeout_s)  # the fingers' final joint state
        reply = out["r"]
        values = reply.get("values")
        if not reply.get("result") or not isinstance(values, dict):
            return GripperResult(False, self._opening(), False, f"the gripper refused: {values}")
        if cfg.gripper == "gripper_command":
            # Closing on something stops the fingers apart: stalled, or short of the goal.
            apart = float(values.get("position") or 0.0) > 0.001
            holding = bool(values.get("stalled")) or (apart and not values.get("reached_goal"))
            if close:
                return GripperResult(
                    True, self._opening(), holding, "holding" if holding else "nothing between the fingers"
                )
            return GripperResult(True, self._opening(), False, "opened")
        success = bool(values.get("success"))
        error = str(values.get("error") or "")
        if close:
            return GripperResult(
                True,
                self._opening(),
                success,
                "holding" if success else (error or "nothing between the fingers"),
            )
        return GripperResult(success, self._opening(), False, "opened" if success else error)

    def _opening(self) -> float:
        with self._lock:
            return float(np.sum(self._fingers)) if self._fingers is not None else 0.0

    def close(self) -> None:
        goal = self._goal
        if goal is not None and not goal.done.is_set():
            self.stop()
        with self._lock:
            self._closed = True
            reconnector = self._reconnector
        if reconnector is not None and reconnector is not threading.current_thread():
            reconnector.join(timeout=5)  # it may be opening a connection: close that one too
        for conn in list(self._conns.values()):
            conn.close()


def _strictly_timed(points: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    """The points without repeats (a point at the time and place of the one before: no motion), and
    why the rest is no trajectory a joint trajectory controller takes ("" when it is one)."""
    out: list[dict[str, Any]] = []
    for k, p in enumerate(points):
        if out:
            prev = out[-1]
            t, t_prev = _seconds(p["time_from_start"]), _seconds(prev["time_from_start"])
            if t <= t_prev:
                if np.allclose(p["positions"], prev["positions"], rtol=0.0, atol=1e-9):
                    continue
                return (
                    out,
                    f"the trajectory's times do not increase at point {k} ({t_prev:g} s, then {t:g} s)",
                )
        out.append(p)
    return out, ""


def _at_rest_at_both_ends(points: list[dict[str, Any]]) -> None:
    """Zero velocities at the first point (the arm is at rest there) and the last (ros2_control's
    controller refuses a trajectory that ends moving unless allow_nonzero_velocity_at_trajectory_end);
    a velocity that is not finite (points at one time) becomes 0 too."""
    for k, p in enumerate(points):
        v = p.get("velocities") or []
        if k in (0, len(points) - 1):
            p["velocities"] = [0.0] * len(v)
        elif not all(math.isfinite(x) for x in v):
            p["velocities"] = [x if math.isfinite(x) else 0.0 for x in v]


def _seconds(t: dict[str, int]) -> float:
    return t["sec"] + t["nanosec"] / 1e9


def _trajectory_result(goal: _Goal, reply: dict[str, Any]) -> None:
    """An ``action_result`` of a trajectory goal (the control connection's thread)."""
    values, status = reply.get("values"), reply.get("status")
    if not reply.get("result"):
        goal.end("fault", f"the controller refused the trajectory: {values}")
        return
    if isinstance(values, dict) and isinstance(values.get("result"), dict):  # rosbridge < 2.0 nested it
        values, status = values["result"], values.get("status", status)
    code = values.get("error_code") if isinstance(values, dict) else None
    text = values.get("error_string", "") if isinstance(values, dict) else str(values)
    if status == 4 and code == 0:
        goal.end("succeeded")
    elif status == 5:
        goal.end("stopped", text or "cancelled")
    else:
        goal.end("fault", f"the controller aborted the trajectory (status {status}, error {code}): {text}")
