"""The camera pose of every depth frame: forward kinematics of interpolated joints, or a tf lookup.

A frame whose pose can't be had within the tolerance gets NaN and the reason, never a guess.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..robot import RobotModel
from .tf import TransformBuffer, TransformLookupError

__all__ = ["JointSamples", "PoseTable", "checked_joints", "joint_poses", "still_camera", "tf_poses"]

_LIMIT_MARGIN = 0.1  # [rad] encoders and URDF limits disagree by less than this on real arms
# Joints that move more than _STILL_RAD [rad] over a session while the camera pose changes by no
# more than _STILL_POSE (metres, and rotation-matrix entries) leave the camera where it is.
_STILL_RAD = 1e-3
_STILL_POSE = 1e-9


_NEAREST = re.compile(r"(.*) \(nearest (\d+) ms away\)")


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
        """How many frames have no pose, by reason; reasons that differ only in how far the nearest
        sample was are one, with the range of distances."""
        counts: Counter[str] = Counter()
        gaps: dict[str, list[float]] = {}
        for r in self.reasons:
            m = _NEAREST.fullmatch(r)
            key = m.group(1) if m else r
            if key:
                counts[key] += 1
            if m:
                gaps.setdefault(key, []).append(float(m.group(2)))
        out = {}
        for key, n in counts.items():
            ms = gaps.get(key)
            if ms:
                lo, hi = min(ms), max(ms)
                key = (
                    f"{key} (nearest {lo:.0f} ms away)"
                    if lo == hi
                    else f"{key} (nearest {lo:.0f}–{hi:.0f} ms away)"
                )
            out[key] = n
        return out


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


def checked_joints(joints: JointSamples, robot: RobotModel, topic: str) -> tuple[JointSamples, list[str]]:
    """The finite joint samples, and warnings of samples that can't be the arm's.

    Non-finite samples are dropped (a frame near them gets no pose rather than a NaN pose);
    samples beyond the limits are kept (the limits may be the URDF's, stricter than the arm), and
    samples sharing a stamp are said.
    """
    warnings: list[str] = []
    js, q = joints
    finite = np.all(np.isfinite(q), axis=1)
    if not finite.all():
        warnings.append(
            f"{int((~finite).sum())} joint sample(s) on {topic} hold NaN or inf; they are not used"
        )
        js, q = js[finite], q[finite]
    if not len(q):
        return JointSamples(js, q), warnings
    dup = len(js) - len(np.unique(js))
    if dup:
        warnings.append(
            f"{dup} joint sample(s) on {topic} share a stamp with another sample: a frame at "
            "that stamp gets the joints of one of them (a driver or recording fault?)"
        )
    margin = _LIMIT_MARGIN
    lo, hi = robot.limits.lower, robot.limits.upper
    over = np.maximum(lo - margin - q, q - hi - margin)  # > 0: outside the limits by more than margin
    bad = over > 0
    if bad.any():
        j = int(np.argmax(over.max(axis=0)))
        k = int(np.argmax(over[:, j]))
        warnings.append(
            f"{int(bad.any(axis=1).sum())} joint sample(s) on {topic} lie outside {robot.name}'s "
            f"joint limits by more than {margin} rad (worst: {robot.joint_names[j]} = {q[k, j]:.3f} rad, "
            f"limits [{lo[j]:.3f}, {hi[j]:.3f}]): is this the robot that was recorded?"
        )
    return JointSamples(js, q), warnings


def still_camera(poses: PoseTable, link: str, topic: str) -> str | None:
    """A warning when the joints move but the camera does not: it hangs from ``link``, which they do not move."""
    if poses.joints is None or poses.valid.sum() < 2:
        return None
    q, T = poses.joints[poses.valid], poses.T_world_camera[poses.valid]
    if np.ptp(q, axis=0).max() > _STILL_RAD and np.ptp(T, axis=0).max() <= _STILL_POSE:
        return (
            f"the camera is mounted on link '{link}', which the joints on {topic} do not move: every frame "
            "has the same pose though the arm moves (is the camera's mount in /tf_static on the right link?)"
        )
    return None
