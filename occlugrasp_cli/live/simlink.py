"""The simulated arm as a robot link (``sim:NAME|PATH[?seed=N]``), in simulated time.

One trial of a scene, perturbed from ``seed`` exactly as ``sim record --seed N`` perturbs it. Time
advances only in :meth:`SimLink.wait` and the gripper commands, in 10 ms ticks: joint states at
100 Hz, depth rendered at the camera rate along the executed joints with the renderer and noise of
``sim record`` (frame k drawn from ``default_rng([seed, k])``). A 120 s trial costs only what
rendering and checking cost. Contacts and grasps are judged from the truth
(:class:`~occlugrasp_cli.sim.judge.GraspJudge`): a collision stops the arm with a fault; a grasped
object leaves the rendered scene.

With ``keyframes=True`` only the frames the run loop fuses are rendered: a frame is a new view
(:func:`~occlugrasp_cli.live.link.new_view`) from the last one rendered, and no object is held (the
loop fuses neither other frames nor those). The loop then sees, fuses and decides exactly as with
every frame, for a fifth of the rendering; the recording holds those frames only. For sweeps of
trials whose recordings nobody replays at the camera rate.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from urllib.parse import parse_qs

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..grasping.poses import gripper_for
from ..session import DepthFrame
from ..sim.geometry import truth_mesh
from ..sim.judge import GraspJudge
from ..sim.recorder import EPOCH_NS, TRUTH_SCHEMA
from ..sim.scene import Scene, load_scene
from ..sim.world import SimWorld, check_seed
from .link import ExecutionStatus, GripperResult, JointState, LinkError, RobotInfo, Trajectory, new_view

__all__ = ["SimLink", "parse_sim_uri"]

TICK_NS = 10_000_000  # 100 Hz joint states
_CHECK_STEP = 0.01  # [rad] largest joint motion between two contact checks
_CLOSE_S, _OPEN_S = 1.0, 0.5  # [s] how long the gripper takes
_FINGERS = {"panda": ("panda_finger_joint1", "panda_finger_joint2")}


def parse_sim_uri(uri: str) -> tuple[Scene, int]:
    """The scene and seed of ``sim:NAME|PATH[?seed=N]``.

    Raises:
        LinkError: not a sim URI, an unknown query key or a bad seed; SimError: an unknown scene.
    """
    if not uri.startswith("sim:") or len(uri) <= 4:
        raise LinkError(f"{uri!r} is not a sim URI; valid: sim:NAME or sim:PATH.json, optionally ?seed=N")
    spec, _, query = uri[4:].partition("?")
    params = parse_qs(query, keep_blank_values=True, strict_parsing=False) if query else {}
    unknown = sorted(set(params) - {"seed"})
    if unknown:
        raise LinkError(f"{uri}: unknown URI parameter {', '.join(unknown)}; valid: seed")
    if len(params.get("seed", [])) > 1:
        raise LinkError(f"{uri}: seed is given {len(params['seed'])} times; give it once (?seed=N)")
    seed_text = params.get("seed", ["0"])[-1]
    # str.isdigit alone passes '²', which int() refuses
    if not seed_text.isascii() or not seed_text.isdigit():
        raise LinkError(f"{uri}: seed must be an integer >= 0, got {seed_text!r}")
    return load_scene(spec), check_seed(int(seed_text), f"sim:{spec}: seed")


class SimLink:
    """One simulated trial behind the :class:`~occlugrasp_cli.live.link.RobotLink` protocol (module docstring)."""

    def __init__(
        self, scene: Scene, seed: int = 0, *, uri: str | None = None, keyframes: bool = False
    ) -> None:
        self.seed = check_seed(seed, "seed")
        self.keyframes = keyframes
        self._T_rendered: NDArray[np.float64] | None = None
        self.uri = uri or f"sim:{scene.name}?seed={self.seed}"
        self.trial = scene.perturbed(np.random.default_rng(self.seed))
        self._world = SimWorld(self.trial)
        self.robot = self._world.robot
        self.gripper_model = gripper_for(self.robot.name, self.robot.has_frame)
        self.judge = GraspJudge(self.trial, self.robot, self.gripper_model)
        cam = self.trial.camera
        self._frame_period_ns = int(round(1e9 / cam.rate_hz))
        self._tick = 0
        self._frame_k = 0
        self._q = np.asarray(self.trial.start_joints, dtype=float).copy()
        self._qd = np.zeros_like(self._q)
        self._q_checked = self._q.copy()
        self._traj: Trajectory | None = None
        self._traj_t0 = 0
        self._traj_q = np.empty((0, self._q.size))  # the trajectory at each tick of its execution
        self._status = ExecutionStatus("idle", 0.0, self._q.copy())
        self._joints: list[JointState] = [JointState(self.now_ns(), self._q.copy(), self._qd.copy())]
        self._frames: list[DepthFrame] = []
        self._attempt: dict[str, str | None] | None = None
        self._holding: str | None = None
        # The object a missed attempt left the hand touching: moving off it is no new collision.
        self._leaving: str | None = None
        self.collisions: list[str] = []
        self.rendered = 0
        fingers = _FINGERS.get(self.robot.name, ())
        self._reported = (*self.robot.joint_names, *fingers)
        self._finger_open = 0.5 * self.gripper_model.max_opening
        self._render_next()  # a frame at t = 0, as a camera streaming before the run

    @classmethod
    def from_uri(cls, uri: str, *, keyframes: bool = False) -> SimLink:
        scene, seed = parse_sim_uri(uri)
        return cls(scene, seed, uri=uri, keyframes=keyframes)

    # -- the protocol ------------------------------------------------------------------------

    def describe(self) -> RobotInfo:
        trial = self.trial
        truth = {
            "schema": TRUTH_SCHEMA,
            "occlugrasp_version": __version__,
            "scene": trial.name,
            "scene_source": trial.source,
            "seed": self.seed,
            "motion": "run",
            **{k: v for k, v in trial.to_dict().items() if k != "name"},
            "handles": [h.to_dict() for h in trial.handles()],
        }
        return RobotInfo(
            uri=self.uri,
            robot=self.robot,
            gripper=self.gripper_model,
            intrinsics=trial.camera.intrinsics,
            camera_rate_hz=trial.camera.rate_hz,
            camera_frame_id=trial.mount.frame,
            reported_joints=self._reported,
            drop_joints=np.asarray(trial.start_joints, dtype=float).copy(),
            min_range=trial.camera.min_range,
            objects=sum(1 for o in trial.objects if o.role == "graspable"),
            truth_files={
                "truth.json": (json.dumps(truth, indent=2) + "\n").encode(),
                "truth_mesh.ply": _ply_bytes(trial),
            },
        )

    def now_ns(self) -> int:
        return EPOCH_NS + self._tick * TICK_NS

    @property
    def position(self) -> NDArray[np.float64]:
        """(n,) the arm's joints now [rad]."""
        return self._q.copy()

    @property
    def opening(self) -> float:
        """The gripper's opening now [m]."""
        return self._opening()

    def joint_states(self) -> list[JointState]:
        out, self._joints = self._joints, []
        return out

    def frames(self) -> list[DepthFrame]:
        out, self._frames = self._frames, []
        return out

    def execute(self, trajectory: Trajectory) -> None:
        if self._status.state == "running":
            raise LinkError("the arm is executing a trajectory; stop it or wait for it first")
        if self._status.state == "fault" and self.collisions:
            raise LinkError(f"the arm stopped on a collision ({self.collisions[-1]}); the trial is over")
        self._traj = trajectory
        self._traj_t0 = self._tick
        # Sampled once at every tick (and its end): the same np.interp values a per-tick call gives.
        n = int(np.ceil(trajectory.duration * 1e9 / TICK_NS))
        while n * TICK_NS / 1e9 < trajectory.duration:
            n += 1
        self._traj_q = trajectory.at(np.minimum(np.arange(n + 1) * TICK_NS / 1e9, trajectory.duration))
        self._status = ExecutionStatus("running", 0.0, self._q.copy())
        if trajectory.target is not None and self._attempt is None and self._holding is None:
            self._attempt = {"object": self.judge.target_of(trajectory.target), "body": None}

    def wait(self, timeout_s: float) -> ExecutionStatus:
        ticks = max(1, int(round(float(timeout_s) * 1e9 / TICK_NS)))
        running = self._status.state == "running"
        for _ in range(ticks):
            self._advance()
            if running and self._status.state != "running":
                break  # the execution ended: return at once, as a real controller's result would
        return self._status

    def gripper(self, close: bool) -> GripperResult:
        was_running = self._status.state == "running"
        if was_running:
            return GripperResult(False, self._opening(), self._holding is not None, "the arm is moving")
        for _ in range(int(round((_CLOSE_S if close else _OPEN_S) * 1e9 / TICK_NS))):
            self._advance()
        if not close:
            released = self._holding
            self._holding = None
            self._finger_open = 0.5 * self.gripper_model.max_opening
            return GripperResult(
                True, self._opening(), False, f"released {released}" if released else "opened"
            )
        attempt, self._attempt = self._attempt, None
        target = attempt["object"] if attempt else None
        if target is None:
            truth = {"object": None, "outcome": "missed", "why": "no true handle near the planned one"}
        elif attempt and attempt["body"]:
            truth = {
                "object": target,
                "outcome": "missed",
                "why": f"hit the target's body: {attempt['body']}",
            }
        elif not self.judge.holds(self._q, target):
            truth = {
                "object": target,
                "outcome": "missed",
                "why": "the true handle is not between the fingers",
            }
        else:
            truth = {"object": target, "outcome": "grasped", "why": "the true handle is between the fingers"}
        if truth["outcome"] == "grasped":
            assert target is not None
            self._holding = target
            self.judge.remove(target)
            # Carried away in the hand: no longer part of the rendered scene.
            self._world = SimWorld(
                replace(
                    self.trial,
                    objects=tuple(o for o in self.trial.objects if o.name not in self.judge.removed),
                )
            )
            self._finger_open = self.judge.handle_radius(target)
        else:
            self._finger_open = 0.0
            self._leaving = target
        holding = self._holding is not None
        return GripperResult(True, self._opening(), holding, str(truth["why"]), truth)

    def stop(self) -> None:
        if self._status.state == "running":
            self._status = ExecutionStatus("stopped", self._status.t_s, self._q.copy(), "stopped on request")
        self._traj = None
        self._qd = np.zeros_like(self._q)

    def close(self) -> None:
        self.stop()

    # -- simulation --------------------------------------------------------------------------

    def _opening(self) -> float:
        return 2.0 * self._finger_open

    def _advance(self) -> None:
        """One 10 ms tick: move along the trajectory (checking contacts), report joints, maybe render."""
        self._tick += 1
        traj = self._traj
        if traj is not None and self._status.state == "running":
            k = self._tick - self._traj_t0
            t = k * TICK_NS / 1e9
            q = self._traj_q[min(k, len(self._traj_q) - 1)]
            contact = self._check(q, traj, final=t >= traj.duration)
            if contact is not None:
                self.collisions.append(contact)
                self._traj, self._qd = None, np.zeros_like(self._q)
                self._status = ExecutionStatus("fault", t, self._q.copy(), f"collision: {contact}")
            else:
                self._qd = (q - self._q) / (TICK_NS / 1e9)
                self._q = q
                if t >= traj.duration:
                    self._traj, self._qd = None, np.zeros_like(self._q)
                    self._status = ExecutionStatus("succeeded", traj.duration, self._q.copy())
                else:
                    self._status = ExecutionStatus("running", t, self._q.copy())
        self._joints.append(JointState(self.now_ns(), self._q.copy(), self._qd.copy()))
        if self.now_ns() - EPOCH_NS >= self._frame_k * self._frame_period_ns:
            self._render_next()

    def _check(self, q: NDArray[np.float64], traj: Trajectory, final: bool) -> str | None:
        """A collision at ``q`` (the arm stops), else None; a touch of the target's body marks the attempt."""
        if not final and np.max(np.abs(q - self._q_checked)) < _CHECK_STEP:
            return None
        self._q_checked = q.copy()
        attempt = self._attempt
        target = attempt["object"] if attempt else self._holding or self._leaving
        contact = self.judge.contact(q, target, approach=traj.kind == "approach")
        if contact is None:
            self._leaving = None  # clear of the missed object: touching it again is a collision
            return None
        if contact.kind == "collision":
            return contact.what
        if attempt is None:
            return None  # still on the object the attempt missed, moving off it
        if attempt is not None and attempt["body"] is None:
            attempt["body"] = contact.what
        return None

    def _render_next(self) -> None:
        k = self._frame_k
        self._frame_k += 1  # frame k's noise is drawn from (seed, k), rendered or not
        T = self.robot.T_world_camera(self._q)
        if self.keyframes and (self._holding is not None or not new_view(self._T_rendered, T)):
            return
        self._T_rendered = T
        depth = self._world.render(self._q, np.random.default_rng([self.seed, k]))
        self._frames.append(DepthFrame(self.now_ns(), depth, self.trial.camera.intrinsics, T, self._q.copy()))
        self.rendered += 1


def _ply_bytes(trial: Scene) -> bytes:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "truth_mesh.ply"
        from ..plyio import write_mesh

        write_mesh(path, truth_mesh(trial))
        return path.read_bytes()
