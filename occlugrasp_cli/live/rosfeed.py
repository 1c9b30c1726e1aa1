"""What a ROS 2 robot reports over rosbridge, taken from the connections' reader threads (keep the
handlers short): joint states and their history, depth frames posed by the joint states at their
stamps, camera info, ``/tf_static`` and the robot description."""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..robot import RobotModel
from ..rosbridge import MessageError, depth_of, intrinsics_of, joints_of, stamp_of, transforms_of
from ..session import DepthFrame, Intrinsics
from ..session.tf import TransformBuffer
from .link import JointState

__all__ = ["RosFeed"]

_POSE_TOLERANCE_NS = 20_000_000  # a frame is posed by joint states at most 20 ms from its stamp
_HISTORY = 1000  # joint states kept for posing frames (10 s at 100 Hz)
_UNPOSED = 8  # frames waiting for the joint states of their stamp (the oldest are dropped)


class RosFeed:
    """The robot's reports as they arrive, under one lock; ``robot_model`` poses the frames once
    its camera is mounted (:class:`~.roslink.RosbridgeLink` sets ``_arm``, the arm's joint names)."""

    _arm: tuple[str, ...]  # unset until the arm's model is known: joint states wait for it

    def __init__(self, robot_model: RobotModel | None) -> None:
        self.robot_model = robot_model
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
        self.dropped_frames = 0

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

    def now_ns(self) -> int:
        with self._lock:
            last = self._last_state
        if last is None:
            return 0
        return last[0] + int((time.monotonic() - last[1]) * 1e9)

    def frames(self) -> list[DepthFrame]:
        with self._lock:
            out, self._frames = self._frames, []
        return out

    def _q_now(self) -> NDArray[np.float64]:
        with self._lock:
            return self._history[-1][1].copy() if self._history else np.zeros(len(self._arm))

    def _opening(self) -> float:
        with self._lock:
            return float(np.sum(self._fingers)) if self._fingers is not None else 0.0
