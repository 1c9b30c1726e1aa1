"""The camera pose of every depth frame: forward kinematics of interpolated joints, or a tf lookup.

A frame whose pose can't be had within the tolerance gets NaN and the reason, never a guess.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..robot import RobotModel
from .tf import TransformBuffer, TransformLookupError

__all__ = ["JointSamples", "PoseTable", "joint_poses", "tf_poses"]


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


class JointSamples(NamedTuple):
    """Joint samples sorted by time: ``stamps_ns`` (S,) [ns] and ``positions`` (S, n) [rad]."""

    stamps_ns: NDArray[np.int64]
    positions: NDArray[np.float64]


def joint_poses(robot: RobotModel, joints: JointSamples, stamps: NDArray[np.int64], tol_ns: int) -> PoseTable:
    """Poses by FK of the joints interpolated linearly at each stamp [ns].

    A frame is posed when a joint sample lies within ``tol_ns`` of its stamp.
    """
    F = len(stamps)
    T = np.full((F, 4, 4), np.nan)
    js, jq = joints
    joints_out = np.full((F, jq.shape[1]), np.nan)
    why = f"no joint sample within {tol_ns / 1e6:g} ms"
    if not len(js):
        return PoseTable(stamps, T, joints_out, np.zeros(F, dtype=bool), (why,) * F)
    i = np.searchsorted(js, stamps)
    lo, hi = np.clip(i - 1, 0, len(js) - 1), np.clip(i, 0, len(js) - 1)
    near = np.minimum(np.abs(js[lo] - stamps), np.abs(js[hi] - stamps))
    ok = near <= tol_ns
    span = (js[hi] - js[lo]).astype(float)
    s = np.where(span > 0, (stamps - js[lo]) / np.where(span > 0, span, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    q = jq[lo] + s[:, None] * (jq[hi] - jq[lo])
    joints_out[ok] = q[ok]
    if ok.any():
        T[ok] = robot.T_world_camera(q[ok])
    reasons = tuple("" if posed else why for posed in ok.tolist())
    return PoseTable(stamps, T, joints_out, ok, reasons)


def tf_poses(
    tf: TransformBuffer, world_frame: str, camera_frame: str, stamps: NDArray[np.int64], tolerance_ns: int
) -> PoseTable:
    """Poses by looking up ``T_world_camera`` in tf at each stamp."""
    F = len(stamps)
    T = np.full((F, 4, 4), np.nan)
    valid = np.zeros(F, dtype=bool)
    reasons = [""] * F
    for k, stamp in enumerate(stamps.tolist()):
        try:
            T[k] = tf.lookup(world_frame, camera_frame, int(stamp), tolerance_ns)
            valid[k] = True
        except TransformLookupError as err:
            reasons[k] = str(err)
    return PoseTable(stamps, T, None, valid, tuple(reasons))
