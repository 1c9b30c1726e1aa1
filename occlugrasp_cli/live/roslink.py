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
import threading
import time
from typing import Any

import numpy as np

from ..errors import OcclugraspError
from ..grasping.poses import gripper_for
from ..robot import RobotModel, load_robot
from ..rosbridge.client import ClientError, NotConnectedError, RosbridgeClient
from ..session.tf import TransformLookupError
from .link import ExecutionStatus, GripperResult, JointState, LinkError, RobotInfo, Trajectory
from .rosconfig import GRIPPERS, TRAJECTORY_MODES, RobotConfig, model_from_description, parse_rosbridge_uri
from .rosfeed import RosFeed
from .rosgoals import (
    Goal,
    at_rest_at_both_ends,
    gripper_goal,
    gripper_result,
    hold_trajectory,
    strictly_timed,
    trajectory_result,
)

__all__ = [
    "GRIPPERS",
    "TRAJECTORY_MODES",
    "RobotConfig",
    "RosbridgeLink",
    "hold_trajectory",
    "parse_rosbridge_uri",
]

log = logging.getLogger(__name__)

CONNECTIONS = ("control", "camera", "stop")
_RECONNECT_S = 0.5  # [s] between attempts to connect again
_FJT = "control_msgs/action/FollowJointTrajectory"
_JT = "trajectory_msgs/msg/JointTrajectory"


class RosbridgeLink(RosFeed):
    """An arm behind a rosbridge server at ``uri`` (module docstring)."""

    def __init__(self, uri: str, config: RobotConfig | None = None) -> None:
        self.uri = uri
        self.config = cfg = config or RobotConfig()
        host, port = parse_rosbridge_uri(uri)
        self._url = f"ws://{host}:{port}"
        self._goal: Goal | None = None
        self._sent: list[Trajectory] = []  # every trajectory sent (a trajectory is sent once)
        self._lost: str | None = None
        self._closed = False
        self._stale_until_read: float | None = None  # after a reconnect: [monotonic s] it came back
        self._reconnector: threading.Thread | None = None
        self.events: list[tuple[float, str]] = []  # (monotonic s, what) of losses, stops, reconnects
        self._conns: dict[str, RosbridgeClient] = {}
        self._unexpected_before = 0  # of connections replaced after a drop
        super().__init__(load_robot(cfg.robot) if cfg.robot is not None else None)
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

    # -- the protocol ----------------------------------------------------------------------------

    def describe(self) -> RobotInfo:
        return self._info

    @property
    def unexpected(self) -> int:
        """Malformed or unexpected messages from the server, skipped (all connections so far)."""
        return sum(c.unexpected for c in self._conns.values()) + self._unexpected_before

    def joint_states(self) -> list[JointState]:
        with self._lock:
            out, self._joints = self._joints, []
            back, last = self._stale_until_read, self._last_state
            if back is not None and last is not None and last[1] > back and self._lost is None:
                self._stale_until_read = None  # the loop has read where the arm is since it came back
        return out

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
        goal = Goal(trajectory.duration, self.now_ns(), np.asarray(trajectory.q[-1], dtype=float))
        msg = trajectory.to_message(self._arm, 0)  # stamp 0: start now
        msg["points"], why = strictly_timed(msg["points"])
        at_rest_at_both_ends(msg["points"])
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
                    lambda r: trajectory_result(goal, r),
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

    def _follow(self, goal: Goal) -> None:
        """Topic mode: the trajectory succeeded when its time is up and the joints are at its end."""
        if (self.now_ns() - goal.t0_ns) / 1e9 < goal.duration_s:
            return
        if float(np.max(np.abs(self._q_now() - goal.last))) <= self.config.start_tolerance:
            goal.end("succeeded")

    def _watchdog(self, goal: Goal) -> str | None:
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

        action, kind, args = gripper_goal(cfg, gripper.max_opening, close)
        try:
            self._conns["control"].send_goal(action, kind, args, result)
        except NotConnectedError as err:
            return GripperResult(False, self._opening(), False, f"not sent: {err}")
        if not done.wait(cfg.gripper_timeout_s):
            return GripperResult(
                False, self._opening(), False, f"the gripper did not answer in {cfg.gripper_timeout_s:g} s"
            )
        time.sleep(2 * cfg.state_timeout_s)  # the fingers' final joint state
        return gripper_result(cfg.gripper, out["r"], close, self._opening())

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
