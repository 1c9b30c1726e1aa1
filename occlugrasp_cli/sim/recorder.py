"""The simulated recorder: move the arm, render depth at the camera rate, write a session.

Writes the topics a real robot gives (depth ``Image`` 16UC1, ``CameraInfo``, ``/joint_states`` at
100 Hz, ``/tf_static`` with the camera mount, ``/robot_description``) and, beside them, for
evaluation only, ``truth.json`` and ``truth_mesh.ply``. The same scene and seed give the same
session content.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..errors import SimError
from ..session import SessionWriter
from .geometry import truth_mesh
from .motion import JointTrajectory, load_motion
from .scene import CameraSpec, Scene
from .world import SimWorld, check_seed

__all__ = ["EPOCH_NS", "Recording", "record_session"]

EPOCH_NS = 1_700_000_000_000_000_000  # fixed start time so that recordings are reproducible
JOINT_RATE_HZ = 100.0
TRUTH_SCHEMA = "occlugrasp/truth/1"


@dataclass(frozen=True)
class Recording:
    """What :func:`record_session` wrote: the session ``path``, ``frames`` rendered, ``duration_s``."""

    path: Path
    frames: int
    duration_s: float
    scene: Scene
    seed: int


def record_session(
    scene: Scene,
    out: str | Path,
    *,
    seed: int = 0,
    motion: str = "sweep",
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Recording:
    """Record one trial of ``scene`` (perturbed from ``seed``) moving along ``motion`` into ``out``.

    ``motion`` is ``sweep``, ``hold``, ``reveal`` or a JSON waypoint file (see :mod:`.motion`). ``progress``
    is called with (frames done, frames in all). ``seed`` is at most :data:`~.world.MAX_SEED`.
    """
    seed = check_seed(seed)
    rng = np.random.default_rng(seed)
    trial = scene.perturbed(rng)
    world = SimWorld(trial)
    robot = world.robot
    # The reveal motion's view search draws from the same generator, after the perturbation.
    traj = load_motion(motion, robot, trial.start_joints, world=world, rng=rng)
    frame_t = _frame_times(traj.duration, trial.camera)
    traj = traj.held_until(float(frame_t[-1]))
    out = Path(out)
    with SessionWriter(out, overwrite=overwrite) as w:
        _write_motion(w, world, traj, frame_t, seed, progress)
        truth = {
            "schema": TRUTH_SCHEMA,
            "occlugrasp_version": __version__,
            "scene": trial.name,
            "scene_source": trial.source,
            "seed": seed,
            "motion": motion,
            **{k: v for k, v in trial.to_dict().items() if k != "name"},
            "handles": [h.to_dict() for h in trial.handles()],
        }
        w.add_file("truth.json", json.dumps(truth, indent=2) + "\n")
        mesh_path = w.staging_dir / "truth_mesh.ply"
        from ..plyio import write_mesh

        write_mesh(mesh_path, truth_mesh(trial))
    return Recording(out, len(frame_t), float(frame_t[-1]), trial, seed)


def _frame_times(duration_s: float, cam: CameraSpec) -> NDArray[np.float64]:
    """The camera's frame times [s] from 0 to the first tick at or after the end of a motion of
    ``duration_s`` [s] (the last frame sees the final pose); refused past the limits."""
    from ..limits import FRAMES, RECORD_PIXELS

    # Every frame is rendered and written: refuse a recording too long for the limit before it starts.
    frames = math.ceil(duration_s * cam.rate_hz - 1e-9) + 1
    what = f"{duration_s:.4g} s of motion at {cam.rate_hz:g} Hz"
    FRAMES.check(frames, what, hint="shorten the motion or lower camera.rate_hz")
    # Rendering time and the session's size grow with the pixels: a large camera needs fewer frames.
    pixels = frames * cam.intrinsics.width * cam.intrinsics.height
    RECORD_PIXELS.check(
        pixels,
        f"{what} of a {cam.intrinsics.width}×{cam.intrinsics.height} camera",
        hint="shorten the motion, lower camera.rate_hz or use a smaller camera",
    )
    n_frames = int(np.ceil(duration_s * cam.rate_hz - 1e-9)) + 1
    frame_t = np.arange(n_frames) / cam.rate_hz
    if len(frame_t) == 0:
        raise SimError("the motion is too short for one camera frame")
    return frame_t


def _write_motion(
    w: SessionWriter,
    world: SimWorld,
    traj: JointTrajectory,
    frame_t: NDArray[np.float64],
    seed: int,
    progress: Callable[[int, int], None] | None,
) -> None:
    """The session's topics: robot description, camera mount, and the joint states and depth
    frames of ``traj`` in time order (frame k rendered with noise drawn from ``[seed, k]``)."""
    trial, robot = world.scene, world.robot
    cam, mount = trial.camera, trial.mount
    q_frames = traj.at(frame_t)
    # Finger joints (if the URDF has them) are reported too, as a real driver does.
    extra = [j for j in ("panda_finger_joint1", "panda_finger_joint2") if trial.robot == "panda"]
    names = [*robot.joint_names, *extra]
    w.write_robot_description(robot.urdf, EPOCH_NS)
    w.write_tf_static([(mount.parent, mount.frame, mount.T_parent_camera)], EPOCH_NS)
    joint_i = 0
    for k, t in enumerate(frame_t):
        stamp = EPOCH_NS + int(round(t * 1e9))
        # Joint states up to this frame's time, so the file is in time order.
        while joint_i < len(traj.t_s) and traj.t_s[joint_i] <= t + 1e-12:
            js = EPOCH_NS + int(round(traj.t_s[joint_i] * 1e9))
            pos = [*traj.q[joint_i], *([0.04] * len(extra))]
            vel = [*traj.qd[joint_i], *([0.0] * len(extra))]
            w.write_joints(names, pos, js, vel)
            joint_i += 1
        depth = world.render(q_frames[k], np.random.default_rng([seed, k]))
        w.write_camera_info(cam.intrinsics, mount.frame, stamp)
        w.write_depth(depth, mount.frame, stamp)
        if progress is not None:
            progress(k + 1, len(frame_t))
    for i in range(joint_i, len(traj.t_s)):
        js = EPOCH_NS + int(round(traj.t_s[i] * 1e9))
        w.write_joints(names, [*traj.q[i], *([0.04] * len(extra))], js, [*traj.qd[i], *([0.0] * len(extra))])
