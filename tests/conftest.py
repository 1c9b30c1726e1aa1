"""Shared fixtures: small synthetic sessions written with the real writer into tmp_path."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occlugrasp_cli.robot import builtin_robot
from occlugrasp_cli.session import Intrinsics, SessionWriter
from occlugrasp_cli.transforms import make_transform

REAL_SESSION = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "3dmatch-studyroom"

# A real Panda wrist D435 calibration (REFERENCE.md): panda_link8 → depth optical frame.
MOUNT = make_transform([0.0227, -0.0479, 0.0572], [-0.0073, -0.0029, 0.3852, 0.9228])
Q_READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
SMALL = Intrinsics(80, 60, 70.0, 70.0, 39.5, 29.5, "plumb_bob", (0.0,) * 5)
CAMERA_FRAME = "camera_depth_optical_frame"


def plane_depth(T_world_camera: np.ndarray, intr: Intrinsics, height: float = 0.0) -> np.ndarray:
    """Exact z-depth [m] of the plane z_world = ``height`` seen by a pinhole camera; 0 where it isn't hit."""
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], -1)
    R, p = T_world_camera[:3, :3], T_world_camera[:3, 3]
    dz = rays @ R[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height - p[2]) / dz
    return np.where((t > 0) & np.isfinite(t), t, 0.0).astype(np.float32)


@dataclass
class SyntheticSession:
    path: Path
    stamps_ns: np.ndarray  # depth stamps
    joint_stamps_ns: np.ndarray
    joints: np.ndarray  # (M, 7) at joint_stamps_ns
    T_world_camera: np.ndarray  # (F, 4, 4) true poses at the depth stamps
    depths: list[np.ndarray]


def joint_path(t_s: np.ndarray) -> np.ndarray:
    """A smooth small motion around the ready pose, (len(t), 7) [rad]."""
    amp = np.array([0.3, 0.1, 0.2, 0.15, 0.2, 0.1, 0.3])
    return Q_READY + amp * np.sin(2 * np.pi * 0.4 * t_s[:, None] + np.arange(7))


@pytest.fixture
def make_session(tmp_path: Path) -> Callable[..., SyntheticSession]:
    """Write a synthetic Panda session: 10 Hz depth of a table plane, 100 Hz joints, mount in /tf_static."""
    counter = iter(range(1000))

    def make(
        *,
        frames: int = 6,
        encoding: str = "16UC1",
        with_joints: bool = True,
        with_description: bool = True,
        with_camera_info: bool = True,
        with_mount: bool = True,
        joint_names: list[str] | None = None,
        joint_gap: tuple[float, float] | None = None,
        extra: Callable[[SessionWriter], Any] | None = None,
        name: str | None = None,
        chunk_size: int = 4 * 1024 * 1024,
        blank_frames: tuple[int, ...] = (),
    ) -> SyntheticSession:
        robot = builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)
        out = tmp_path / (name or f"session{next(counter)}")
        t0 = 1_700_000_000_000_000_000
        joint_t = np.arange(0, frames * 0.1 + 0.05, 0.01)
        if joint_gap is not None:
            joint_t = joint_t[(joint_t < joint_gap[0]) | (joint_t > joint_gap[1])]
        q = joint_path(joint_t)
        depth_t = 0.02 + 0.1 * np.arange(frames)
        q_frames = joint_path(depth_t)
        T = robot.T_world_camera(q_frames)
        depths = [plane_depth(T[k], SMALL, height=-0.05) * (k not in blank_frames) for k in range(frames)]
        names = joint_names or [*robot.joint_names, "panda_finger_joint1", "panda_finger_joint2"]
        with SessionWriter(out, chunk_size=chunk_size) as w:
            if with_description:
                w.write_robot_description(robot.urdf, t0)
            if with_mount:
                w.write_tf_static([("panda_link8", CAMERA_FRAME, MOUNT)], t0)
            if with_joints:
                for ti, qi in zip(joint_t, q, strict=True):
                    w.write_joints(names, [*qi, 0.02, 0.02][: len(names)], t0 + int(round(ti * 1e9)))
            for k, ti in enumerate(depth_t):
                stamp = t0 + int(round(ti * 1e9))
                if with_camera_info:
                    w.write_camera_info(SMALL, CAMERA_FRAME, stamp)
                w.write_depth(depths[k], CAMERA_FRAME, stamp, encoding=encoding)
            if extra is not None:
                extra(w)
        return SyntheticSession(
            out,
            t0 + np.round(depth_t * 1e9).astype(np.int64),
            t0 + np.round(joint_t * 1e9).astype(np.int64),
            q,
            T,
            depths,
        )

    return make
