"""A simulated world: one trial of a scene, the arm that moves the camera, and the depth renderer.

A trial is drawn from its seed, an integer in [0, :data:`MAX_SEED`] (:func:`check_seed`).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import SimError
from ..robot import RobotModel, builtin_robot
from .geometry import scene_meshes
from .render import DepthRenderer, NoiseModel
from .scene import Scene

__all__ = ["MAX_SEED", "SimWorld", "check_seed"]

# The largest trial seed: every JSON reader holds integers up to 2**53 - 1 exactly, and seeds are
# kept in truth.json, run.json and trials.jsonl (numpy itself takes any size).
MAX_SEED = 2**53 - 1


def check_seed(seed: object, name: str = "--seed") -> int:
    """``seed`` as an int if it is a trial seed (an integer in [0, MAX_SEED]), else SimError."""
    value = checks.integer(seed, name, SimError, ge=0)
    if value > MAX_SEED:
        shown = f"{value:,}" if value < 10**30 else f"a {len(str(value))}-digit number"
        raise SimError(f"{name} must be at most {MAX_SEED:,} (2**53 - 1), got {shown}")
    return value


class SimWorld:
    """What a camera on the simulated arm sees. ``scene`` is one (already perturbed) trial."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.robot: RobotModel = builtin_robot(scene.robot).with_camera(
            scene.mount.parent, scene.mount.T_parent_camera, name=scene.mount.frame
        )
        self._meshes = scene_meshes(scene)
        # Renderer mesh index → (object name, part index).
        self.parts = [(name, i) for name, i, _ in self._meshes]

    @cached_property
    def renderer(self) -> DepthRenderer:
        c = self.scene.camera
        noise = NoiseModel(kind=c.noise, min_range=c.min_range, max_range=c.max_range, dropout=c.dropout)
        return DepthRenderer([m for _, _, m in self._meshes], c.intrinsics, noise)

    def T_world_camera(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.robot.T_world_camera(q)

    def render(self, q: NDArray[np.float64], rng: np.random.Generator | None) -> NDArray[np.float32]:
        """Depth (H, W) float32 [m], 0 = no return, seen at joints ``q`` (n,) [rad]."""
        return self.renderer.render(self.T_world_camera(q), rng)

    def visible_handle_pixels(self, q: NDArray[np.float64]) -> dict[str, int]:
        """Pixels within the depth range whose first hit is a handle part, per graspable object."""
        counts = self.renderer.visible_counts(self.T_world_camera(q))
        out: dict[str, int] = {}
        for k, (name, i) in enumerate(self.parts):
            if self.scene.object(name).parts[i].handle:
                out[name] = out.get(name, 0) + int(counts[k])
        return out
