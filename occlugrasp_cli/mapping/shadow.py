"""Hidden space: where a camera saw a surface in front — occlusion shadows and the insides of objects.

Unknown space is not all alike for a collision check: space behind a surface a camera saw may
hold anything, while unknown space no camera looked into (around the arm, beyond a view's edge,
along rays that returned nothing) is as open as the space outside the map. A :class:`ShadowMap`
tells them apart for every fused frame at the cost of one coarse integration: it is a TSDF whose
truncation spans the whole map, so every voxel behind a measured surface, however far, gets a
negative distance, and voxels on rays without a return are never touched.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .tsdf import Bounds, TsdfMap

if TYPE_CHECKING:
    from ..session import DepthFrame, Intrinsics

__all__ = ["ShadowMap"]


class ShadowMap:
    """Which space lies behind a surface some fused camera saw, on cubic cells of ``cell`` [m]
    over ``bounds``."""

    def __init__(self, bounds: Bounds, cell: float) -> None:
        reach = float(np.linalg.norm(bounds.extent))
        # A truncation longer than the map: every voxel in front of or behind a return is updated.
        self._volume = TsdfMap(bounds, cell, truncation=reach)

    @property
    def cell(self) -> float:
        return self._volume.voxel_size

    @property
    def frames(self) -> int:
        return self._volume.frames

    def integrate(self, frame: DepthFrame) -> None:
        """Add one posed depth frame's shadows."""
        self._volume.integrate(frame)

    def integrate_depth(
        self, depth: NDArray[np.float32], intrinsics: Intrinsics, T_world_camera: ArrayLike
    ) -> None:
        """Add the shadows of depth (H, W) float32 [m] (0 = no return) seen from ``T_world_camera`` (4, 4)."""
        self._volume.integrate_depth(depth, intrinsics, T_world_camera)

    def forget(self, lo: ArrayLike, hi: ArrayLike) -> int:
        """Nothing is hidden in the box ``lo``–``hi`` (3,) [m] any more (what hid it has gone)."""
        return self._volume.forget(lo, hi)

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] lie more than ``margin`` [m] behind a surface the cameras saw
        (their mean signed distance over the frames that looked at them); outside the map: none."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        m = self._volume
        ijk = m.world_to_index(p)
        inside = m.in_map(ijk)
        out = np.zeros(len(p), dtype=bool)
        i, j, k = ijk[inside].T
        behind = m.tsdf[i, j, k] * m.truncation < -margin
        out[inside] = (m.weight[i, j, k] > 0) & behind
        return out
