"""What a run records: everything the robot reported and everything sent to it, as a session.

The session (``DIR/session/``) holds the topics a real robot's ``ros2 bag record`` gives — depth
16UC1, CameraInfo, ``/joint_states``, ``/tf_static`` with the camera mount, ``/robot_description``
— so the offline commands replay it, plus what the loop sent: ``/occlugrasp/joint_trajectory``
(``trajectory_msgs/msg/JointTrajectory``, one per trajectory sent), ``/occlugrasp/gripper``
(``control_msgs/msg/GripperCommand``: position = target opening [m]) and ``/occlugrasp/events``
(``std_msgs/msg/String`` JSON: refused trajectories, execution ends, attempt outcomes).
Messages are written in time order: what the robot reported up to now, then what is sent now.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from ..session import SessionWriter, schemas
from .link import JointState, RobotInfo, Trajectory

__all__ = ["EVENTS_TOPIC", "GRIPPER_TOPIC", "TRAJECTORY_TOPIC", "RunRecorder", "discard_out", "make_out"]

TRAJECTORY_TOPIC = "/occlugrasp/joint_trajectory"
GRIPPER_TOPIC = "/occlugrasp/gripper"
EVENTS_TOPIC = "/occlugrasp/events"


class RunRecorder:
    """Writes ``out`` (a rosbag2 folder) from what :class:`~.loop` passes it; :meth:`close` finishes it
    readable (also after Ctrl-C); the folder appears only then. With ``out`` None it only counts the
    frames (a trial whose run folder is deleted: writing a session nobody reads cost ~8 % of it)."""

    def __init__(
        self, out: str | Path | None, info: RobotInfo, start_ns: int, *, overwrite: bool = False
    ) -> None:
        self.info = info
        self.frames = 0
        self.closed = False
        self._extra = len(info.reported_joints) - info.robot.n_joints
        self._w: SessionWriter | None = None
        if out is None:
            return
        self._w = SessionWriter(out, overwrite=overwrite)
        robot = info.robot
        self._w.write_robot_description(robot.urdf, start_ns)
        assert robot.camera_parent is not None and robot.T_parent_camera is not None
        self._w.write_tf_static(
            [(robot.camera_parent, info.camera_frame_id, robot.T_parent_camera)], start_ns
        )

    @property
    def recording(self) -> bool:
        """Whether a session is written (else only frames are counted)."""
        return self._w is not None

    def robot_data(self, joints: list[JointState], frames: list[Any], finger: float) -> None:
        """Joint states and depth frames the robot reported, merged in time order.

        ``finger`` [m] is each finger's position reported beside the arm joints (half the opening).
        """
        if self._w is None:
            self.frames += len(frames)
            return
        items: list[tuple[int, int, Any]] = [(j.stamp_ns, 0, j) for j in joints]
        items += [(f.stamp_ns, 1, f) for f in frames]
        for stamp, kind, item in sorted(items, key=lambda x: (x[0], x[1])):
            if kind == 0:
                pos = [*item.position.tolist(), *([finger] * self._extra)]
                vel = [*item.velocity.tolist(), *([0.0] * self._extra)]
                self._w.write_joints(self.info.reported_joints, pos, stamp, vel)
            else:
                self._w.write_camera_info(item.intrinsics, self.info.camera_frame_id, stamp)
                self._w.write_depth(item.depth, self.info.camera_frame_id, stamp)
                self.frames += 1

    def trajectory(self, trajectory: Trajectory, stamp_ns: int) -> None:
        if self._w is None:
            return
        msg = trajectory.to_message(self.info.robot.joint_names, stamp_ns)
        self._w.write(TRAJECTORY_TOPIC, schemas.JOINT_TRAJECTORY, msg, stamp_ns)

    def gripper(self, opening: float, stamp_ns: int) -> None:
        if self._w is None:
            return
        self._w.write(
            GRIPPER_TOPIC, schemas.GRIPPER_COMMAND, {"position": float(opening), "max_effort": 0.0}, stamp_ns
        )

    def event(self, stamp_ns: int, **fields: Any) -> None:
        if self._w is None:
            return
        self._w.write(EVENTS_TOPIC, schemas.STRING, {"data": json.dumps(fields, default=str)}, stamp_ns)

    def close(self) -> Path | None:
        """Finish the session (with the backend's truth files beside it) and move it into place; its
        folder (None when nothing is recorded)."""
        if self._w is None:
            self.closed = True
            return None
        if self.closed:
            return self._w.out
        for name, data in self.info.truth_files.items():
            self._w.add_file(name, data)
        self.closed = True
        return self._w.close()

    def abort(self) -> None:
        self.closed = True
        if self._w is not None:
            self._w.abort()


def make_out(out: Path) -> Path | None:
    """Make the run folder ``out`` (absent or empty); the outermost folder this made (``out`` or a
    parent of it), None when ``out`` was there."""
    made = None
    for p in (out, *out.parents):
        if p.exists():
            break
        made = p
    out.mkdir(parents=True, exist_ok=True)
    return made


def discard_out(out: Path, made: Path | None) -> None:
    """Remove what a run wrote: the folders :func:`make_out` made, else everything in ``out`` (it
    was empty before the run)."""
    for p in [made] if made is not None else list(out.iterdir()):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
