"""One simulated trial behind the rosbridge protocol, as a ROS 2 robot with a depth camera offers it.

:class:`SimServer` runs a :class:`~.simlink.SimLink` in real time (or ``speed`` times faster) on a
thread of its own and serves it with a :class:`~occlugrasp_cli.rosbridge.server.RosbridgeServer`:

- topics: joint states (the arm's joints and the fingers', 100 Hz), depth images (16UC1 [mm], as
  realsense-ros sends them) with their camera info at the camera's rate, ``/tf_static`` (the
  camera's mount) and ``/robot_description`` (the URDF), both latched, and each grasp's judged
  outcome (``std_msgs/String``, JSON);
- a ``control_msgs/action/FollowJointTrajectory`` action, validated as ros2_control's joint
  trajectory controller validates goals (joint names, at least one point, time order, finite
  positions within the limits, at rest at the end, a first point at the current state) and answered with feedback at
  10 Hz and a result (``error_code`` 0; a collision aborts with PATH_TOLERANCE_VIOLATED); a cancel
  stops the arm where it is, a new goal preempts the running one;
- the same controller's command topic (``trajectory_msgs/JointTrajectory``): a valid message
  replaces whatever runs, an invalid one is logged and ignored (the controller has no way to answer);
- franka_msgs' gripper actions ``grasp`` (close) and ``move`` (open), and control_msgs'
  ``GripperCommand`` (position: one finger's opening [m]; below half the gripper's reach closes).

A trajectory carries no intent over ROS, so the grasp judge learns it from the motion: a
trajectory that ends with the tool centre within :data:`APPROACH_RADIUS` of a true handle is an
approach to it (the in-process simulator is told so by the loop).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import SimError
from ..rosbridge import camera_info, depth_image, joint_state, tf_message
from ..rosbridge.server import ActionGoal, RosbridgeServer
from ..sim.scene import Scene
from .link import Trajectory
from .rosconfig import RobotConfig
from .simlink import TICK_NS, SimLink

__all__ = ["APPROACH_RADIUS", "ERROR_CODES", "OUTCOME_TOPIC", "Faults", "SimServer", "serve"]

log = logging.getLogger(__name__)

APPROACH_RADIUS = 0.02  # [m] tool centre to a true handle at a trajectory's end: an approach to it
START_TOLERANCE = 0.01  # [rad] a goal's first point from the current joints (at time 0)
# control_msgs/action/FollowJointTrajectory result codes.
ERROR_CODES = {"successful": 0, "invalid_goal": -1, "invalid_joints": -2, "path_tolerance_violated": -4}
_FEEDBACK_S = 0.1  # [s] robot time between feedback messages
OUTCOME_TOPIC = "/occlugrasp/sim/grasp_outcome"  # each judged grasp, std_msgs/String (JSON)
MAX_RATE_HZ = 100.0  # [Hz] fastest camera served (each frame is rendered)


@dataclass
class Faults:
    """Faults to inject, for tests of the client (all off by default; may be switched at any time).

    ``stall``: trajectories (goals or messages) are accepted but the arm never moves and no result comes;
    ``delay_s``: every message to a client leaves that much later [s] (a slow network; the
    server's :attr:`~.RosbridgeServer.delay_s`);
    ``mute_joints``: joint states stop; ``garbage``: a malformed message beside each joint state
    and every other depth image, on the same topic.
    """

    stall: bool = False
    mute_joints: bool = False
    garbage: bool = False
    delay_s: float = 0.0


class SimServer:
    """``scene`` perturbed by ``seed`` (as ``sim record --seed`` does), served on ``host``:``port``
    under the topic and action names of ``names`` (a robot file's; default: the client's defaults)."""

    def __init__(
        self,
        scene: Scene,
        seed: int = 0,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        speed: float = 1.0,
        names: RobotConfig | None = None,
    ) -> None:
        if not (checks.is_number(speed) and speed > 0):  # the words tests/test_cli_serve.py matches
            raise SimError(
                f"--speed {speed} is invalid; valid: a number > 0 (1 = real time, 2 = twice as fast)"
            )
        self.link = SimLink(scene, seed)
        self.info = self.link.describe()
        self.names = names or RobotConfig()  # what a client expects by default
        self.speed = float(speed)
        self.server = RosbridgeServer(host, port)
        self._commands: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._goal: ActionGoal | None = None
        self._fingers = self.info.reported_joints[self.link.robot.n_joints :]
        self.outcomes: list[dict[str, Any]] = []
        self.faults = Faults()
        self._frame_ns = int(round(1e9 / self.link.trial.camera.rate_hz))
        self.stalled: list[ActionGoal | dict[str, Any]] = []
        # (monotonic time [s], how) of each running trajectory ended early: cancelled, preempted.
        self.stops: list[tuple[float, str]] = []
        self._running = False  # a trajectory (goal or topic message) is being executed
        self.accepted: list[Trajectory] = []  # every trajectory the controller accepted, in order

    # -- life ----------------------------------------------------------------------------------

    def start(self) -> int:
        """Serve; the port."""
        port = self.server.start()
        n = self.names
        self.server.on_action(n.trajectory_action, lambda g: self._commands.put(("trajectory", g)))
        self.server.on_action(n.grasp_action, lambda g: self._commands.put(("grasp", g)))
        self.server.on_action(n.move_action, lambda g: self._commands.put(("move", g)))
        self.server.on_action(n.gripper_action, lambda g: self._commands.put(("gripper_command", g)))
        self.server.on_publish(n.trajectory_topic, lambda m: self._commands.put(("topic", m)))
        stamp = self.link.now_ns()
        self.server.publish("/robot_description", {"data": self.link.robot.urdf}, latch=True)
        mount = self.link.trial.mount
        self.server.publish(
            "/tf_static", tf_message(stamp, [(mount.parent, mount.frame, mount.T_parent_camera)]), latch=True
        )
        self._thread = threading.Thread(target=self._run, name="sim-serve", daemon=True)
        self._thread.start()
        return port

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.server.stop()

    def __enter__(self) -> SimServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Until Ctrl-C (or :meth:`stop` from another thread)."""
        try:
            while not self._stop.wait(0.5):
                pass
        finally:
            self.stop()

    # -- the simulation thread ---------------------------------------------------------------

    def _run(self) -> None:
        t_real0, t_sim0 = time.monotonic(), self.link.now_ns()
        next_feedback = 0
        while not self._stop.is_set():
            self._take_commands()
            status = self.link.wait(TICK_NS / 1e9)
            self._running = self._running and status.state == "running"
            self._publish_data()
            goal = self._goal
            if goal is not None:
                now = self.link.now_ns()
                if goal.cancelled.is_set() and status.state == "running":
                    self._halt("cancelled")
                    goal.finish("canceled", _result("invalid_goal", "cancelled"))
                    self._goal = None
                elif status.state != "running":
                    self._goal = None
                    if status.state == "succeeded":
                        goal.finish("succeeded", _result("successful", ""))
                    else:
                        goal.finish("aborted", _result("path_tolerance_violated", status.reason))
                elif now >= next_feedback:
                    next_feedback = now + int(_FEEDBACK_S * 1e9)
                    goal.feedback(self._feedback(status.q))
            # Real time: the simulated clock runs ``speed`` times as fast as the wall clock.
            ahead = (self.link.now_ns() - t_sim0) / 1e9 / self.speed - (time.monotonic() - t_real0)
            if ahead > 0:
                self._stop.wait(ahead)

    def _take_commands(self) -> None:
        while True:
            try:
                kind, goal = self._commands.get_nowait()
            except queue.Empty:
                return
            if kind == "topic":
                self._topic_trajectory(goal)
                continue
            try:
                if kind == "trajectory":
                    self._start_trajectory(goal)
                elif kind == "gripper_command":
                    self._gripper_command(goal)
                else:
                    self._gripper(goal, close=kind == "grasp")
            except (KeyError, TypeError, ValueError, AttributeError) as err:
                goal.reject(f"malformed goal: {err}")

    def _halt(self, how: str) -> None:
        """End what the arm runs now, where it is."""
        if self._running:
            self.stops.append((time.monotonic(), how))
        self._running = False
        self.link.stop()

    def _preempt(self) -> None:
        """A new trajectory replaces the running one (ros2_control's controller preempts its goal)."""
        self._halt("preempted")
        if self._goal is not None:
            self._goal.finish(
                "canceled", _result("invalid_goal", "Current goal cancelled due to new incoming action")
            )
            self._goal = None

    def _start_trajectory(self, goal: ActionGoal) -> None:
        traj, why = self.trajectory_of(goal.args)
        if traj is None:  # refused before it is accepted: the running goal goes on
            goal.reject(why)
            return
        self._preempt()
        self.accepted.append(traj)
        if self.faults.stall:  # accepted, as a controller accepts a valid goal, then nothing
            self.stalled.append(goal)
            return
        try:
            self.link.execute(traj)
        except Exception as err:  # the simulated arm refuses (a collision ended the trial)
            goal.reject(str(err))
            return
        self._goal, self._running = goal, True

    def _topic_trajectory(self, msg: dict[str, Any]) -> None:
        try:
            traj, why = self.trajectory_of({"trajectory": msg})
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            traj, why = None, f"malformed: {err}"
        if traj is None:
            log.warning("sim serve: a trajectory on %s ignored: %s", self.names.trajectory_topic, why)
            return
        self._preempt()
        self.accepted.append(traj)
        if self.faults.stall:
            self.stalled.append(msg)
            return
        try:
            self.link.execute(traj)
            self._running = True
        except Exception as err:  # the simulated arm refuses (a collision ended the trial)
            log.warning("sim serve: a trajectory on %s ignored: %s", self.names.trajectory_topic, err)

    def _grip(self, close: bool) -> Any:
        result = self.link.gripper(close=close)
        self._publish_data()
        if close and result.truth is not None:
            self.outcomes.append(result.truth)
            self.server.publish(OUTCOME_TOPIC, {"data": json.dumps(result.truth)}, latch=True)
        return result

    def _gripper(self, goal: ActionGoal, close: bool) -> None:
        if self._running:
            goal.finish("aborted", {"success": False, "error": "the arm is moving"})
            return
        result = self._grip(close)
        ok = result.ok and (result.holding or not close)
        goal.finish(
            "succeeded" if result.ok else "aborted", {"success": ok, "error": "" if ok else result.reason}
        )

    def _gripper_command(self, goal: ActionGoal) -> None:
        command = goal.args["command"]
        position, effort = float(command["position"]), float(command.get("max_effort", 0.0))
        if self._running:
            goal.finish(
                "aborted",
                {"position": 0.5 * self.link.opening, "effort": 0.0, "stalled": False, "reached_goal": False},
            )
            return
        close = 2 * position < 0.5 * self.link.gripper_model.max_opening
        result = self._grip(close)
        held = bool(close and result.holding)
        values = {
            "position": 0.5 * result.opening,
            "effort": effort if held else 0.0,
            "stalled": held,
            "reached_goal": result.ok and not held,
        }
        goal.finish("succeeded" if result.ok else "aborted", values)

    # -- ROS messages --------------------------------------------------------------------------

    def trajectory_of(self, args: dict[str, Any]) -> tuple[Trajectory | None, str]:
        """A FollowJointTrajectory goal as the simulated arm's trajectory, or None and why it is refused."""
        robot = self.link.robot
        jt = args["trajectory"]
        names = list(jt.get("joint_names") or [])
        if sorted(names) != sorted(robot.joint_names):
            return None, f"joint names {names} are not the arm's: {list(robot.joint_names)}"
        order = [names.index(n) for n in robot.joint_names]
        points = jt.get("points") or []
        if not points:
            return None, "Empty trajectory received."  # the controller's words
        last_v = points[-1].get("velocities") or []
        if any(not isinstance(v, (int, float)) or abs(v) > 1e-7 for v in last_v):
            # ros2_control's controller unless allow_nonzero_velocity_at_trajectory_end (false in Jazzy)
            return None, "Velocity of the last trajectory point is not zero"
        t, q = [], []
        for k, p in enumerate(points):
            pos = p.get("positions") or []
            tfs = p.get("time_from_start") or {}
            sec, nsec = tfs.get("sec", tfs.get("secs", 0)), tfs.get("nanosec", tfs.get("nsecs", 0))
            if len(pos) != len(names) or not all(isinstance(x, (int, float)) for x in pos):
                return None, f"point {k} has {len(pos)} positions for {len(names)} joints"
            if not (isinstance(sec, int) and isinstance(nsec, int)):
                return None, f"point {k}'s time_from_start is not whole seconds and nanoseconds"
            t.append(sec + nsec / 1e9)
            q.append([float(pos[i]) for i in order])
        t_s, path = np.asarray(t), np.asarray(q)
        if not np.all(np.isfinite(path)):
            return None, "a position is not finite"
        if np.any(np.diff(t_s) <= 0):
            return None, "the points' times do not increase"
        lim = robot.limits
        if np.any(path < lim.lower - 1e-9) or np.any(path > lim.upper + 1e-9):
            return None, "a point lies outside the joint limits"
        q_now = self.link.position
        if t_s[0] > 0:  # the controller starts from where the arm is
            t_s, path = np.concatenate([[0.0], t_s]), np.vstack([q_now, path])
        elif np.max(np.abs(path[0] - q_now)) > START_TOLERANCE:
            return None, "the first point is not the current state"
        return self._with_intent(t_s, path), ""

    def _with_intent(self, t_s: NDArray[np.float64], path: NDArray[np.float64]) -> Trajectory:
        tcp = self.link.robot.T_world_frame(path[-1], self.link.gripper_model.tcp_frame)[:3, 3]
        near = self.link.judge.nearest_handle(tcp)
        if near is not None and near[0] <= APPROACH_RADIUS:
            return Trajectory(t_s, path, "approach", target=near[1].centre.copy())
        return Trajectory(t_s, path, "transit")

    def _feedback(self, q: NDArray[np.float64]) -> dict[str, Any]:
        names = list(self.link.robot.joint_names)
        point = {"positions": q.tolist(), "velocities": [], "accelerations": [], "effort": []}
        return {
            "joint_names": names,
            "actual": point,
            "desired": point,
            "error": {"positions": [0.0] * len(names)},
        }

    def _publish_data(self) -> None:
        link, n, faults = self.link, self.names, self.faults
        self.server.delay_s = faults.delay_s
        finger = 0.5 * link.opening
        for js in link.joint_states():
            if faults.mute_joints:
                continue
            position = [*js.position.tolist(), *([finger] * len(self._fingers))]
            velocity = [*js.velocity.tolist(), *([0.0] * len(self._fingers))]
            msg = joint_state(js.stamp_ns, self.info.reported_joints, position, velocity)
            self.server.publish(n.joint_states, msg)
            if faults.garbage:
                self.server.publish(n.joint_states, {"name": 5, "position": "x"})
        for f in link.frames():
            frame_id = self.info.camera_frame_id
            if faults.garbage and f.stamp_ns // self._frame_ns % 2:
                # Every other frame: a throttled subscriber gets only the first message of an instant.
                bad = {"header": {"stamp": {"sec": "?"}}, "data": "!!"}
                self.server.publish(n.depth, bad, latest_only=True)
            image = depth_image(f.stamp_ns, f.depth, frame_id, binary=True)
            self.server.publish(n.depth, image, latest_only=True)
            info = camera_info(f.stamp_ns, f.intrinsics, frame_id)
            self.server.publish(n.camera_info, info, latest_only=True)


def _result(code: str, text: str) -> dict[str, Any]:
    return {"error_code": ERROR_CODES[code], "error_string": text}


def serve(
    scene: Scene,
    seed: int = 0,
    *,
    host: str = "127.0.0.1",
    port: int = 9090,
    speed: float = 1.0,
    rate_hz: float | None = None,
    names: RobotConfig | None = None,
    say: Callable[[str], None] = print,
) -> None:
    """Serve one simulated trial until Ctrl-C; ``rate_hz`` overrides the scene's camera rate [Hz];
    ``names``: a robot file's topic and action names (default: the client's defaults)."""
    if rate_hz is not None:
        if not (checks.is_number(rate_hz) and 0 < rate_hz <= MAX_RATE_HZ):
            raise SimError(
                f"--rate-hz {rate_hz} is invalid; valid: a camera rate in (0, {MAX_RATE_HZ:g}] [Hz]"
            )
        scene = replace(scene, camera=replace(scene.camera, rate_hz=float(rate_hz)))
    sim = SimServer(scene, seed, host=host, port=port, speed=speed, names=names)
    bound = sim.start()
    n = sim.names
    say(f"serving {sim.link.uri} at ws://{host}:{bound} (rosbridge protocol; Ctrl-C stops)")
    say(
        f"  topics: {n.joint_states}, {n.depth}, {n.camera_info}, /tf_static, /robot_description, {OUTCOME_TOPIC}"
    )
    say(
        f"  trajectories: {n.trajectory_action} (FollowJointTrajectory) or {n.trajectory_topic} (JointTrajectory)"
    )
    say(
        f"  gripper: {n.grasp_action} and {n.move_action} (franka_msgs) or {n.gripper_action} (GripperCommand)"
    )
    try:
        sim.serve_forever()
    except KeyboardInterrupt:  # the way a server is stopped
        say(f"stopped: {len(sim.outcomes)} grasp(s) judged")
