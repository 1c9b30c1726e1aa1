"""Hidden space: where a camera saw a surface in front — occlusion shadows and the insides of objects.

Unknown space is not all alike for a collision check: space behind a surface a camera saw may
hold anything, while unknown space no camera looked into (around the arm, beyond a view's edge,
along rays that returned nothing) is as open as the space outside the map. A :class:`ShadowMap`
tells them apart for every fused frame at the cost of one coarse integration: it is a TSDF whose
truncation spans the whole map, so every voxel behind a measured surface, however far, gets a
negative distance, and voxels on rays without a return are never touched.

With ``blind`` (near, min_range) [m], the stretch of such a ray within the camera's minimum range
counts as hidden too, until a ray with a return crosses it: a depth camera returns nothing from a
surface closer than its minimum range, so where most of a patch of the image is dark, a surface
may stand right in front of it (a shelf's side wall the camera rose beside). Patches of
:data:`BLIND_PATCH` pixels, at least :data:`BLIND_SHARE` dark: scattered dropouts are noise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FusionError
from .tsdf import Bounds, TsdfMap

if TYPE_CHECKING:
    from ..session import DepthFrame, Intrinsics

__all__ = ["BLIND_PATCH", "BLIND_SHARE", "ShadowMap"]

BLIND_PATCH = 8  # [px] side of the image patches judged dark or not
BLIND_SHARE = 0.75  # share of a patch's pixels without a return that makes it dark


class ShadowMap:
    """Which space lies behind a surface some fused camera saw, on cubic cells of ``cell`` [m]
    over ``bounds``; with ``blind`` (near, min_range) [m], also the camera's blind stretch along
    dark parts of its image (see the module)."""

    def __init__(self, bounds: Bounds, cell: float, blind: tuple[float, float] | None = None) -> None:
        reach = float(np.linalg.norm(bounds.extent))
        # A truncation longer than the map: every voxel in front of or behind a return is updated.
        self._volume = TsdfMap(bounds, cell, truncation=reach)
        if blind is not None and not (0.0 <= blind[0] < blind[1]):
            raise FusionError(f"blind needs 0 ≤ near < min_range [m], got {blind}")
        self.blind = blind
        self._dark = np.zeros(self._volume.shape, dtype=bool) if blind is not None else None

    @property
    def cell(self) -> float:
        return self._volume.voxel_size

    @property
    def frames(self) -> int:
        return self._volume.frames

    def integrate(self, frame: DepthFrame) -> None:
        """Add one posed depth frame's shadows."""
        self.integrate_depth(frame.depth, frame.intrinsics, frame.T_world_camera)

    def integrate_depth(
        self, depth: NDArray[np.float32], intrinsics: Intrinsics, T_world_camera: ArrayLike
    ) -> None:
        """Add the shadows of depth (H, W) float32 [m] (0 = no return) seen from ``T_world_camera`` (4, 4)."""
        self._volume.integrate_depth(depth, intrinsics, T_world_camera)
        if self._dark is not None:
            self._mark_blind(depth, intrinsics, np.asarray(T_world_camera, dtype=float))

    def _mark_blind(self, depth: NDArray[np.float32], i: Intrinsics, T: NDArray[np.float64]) -> None:
        assert self._dark is not None and self.blind is not None
        p = BLIND_PATCH
        h, w = (depth.shape[0] // p) * p, (depth.shape[1] // p) * p
        none = ~(np.isfinite(depth[:h, :w]) & (depth[:h, :w] > 0))
        dark = none.reshape(h // p, p, w // p, p).mean(axis=(1, 3)) >= BLIND_SHARE
        if not dark.any():
            return
        near, far = self.blind
        # Rays of the dark pixels, so many that they lie half a cell apart at the far end.
        stride = max(1, int(0.5 * self.cell * min(i.fx, i.fy) / far))
        pixels = none & np.repeat(np.repeat(dark, p, axis=0), p, axis=1)
        v, u = np.nonzero(pixels[::stride, ::stride])
        u, v = u * stride, v * stride
        rays = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones(len(u))], -1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        steps = np.arange(near, far + 1e-9, 0.5 * self.cell)
        local = (rays[:, None, :] * steps[None, :, None]).reshape(-1, 3)
        ijk = self._volume.world_to_index(local @ T[:3, :3].T + T[:3, 3])
        ijk = ijk[self._volume.in_map(ijk)]
        self._dark[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True

    def forget(self, lo: ArrayLike, hi: ArrayLike) -> int:
        """Nothing is hidden in the box ``lo``–``hi`` (3,) [m] any more (what hid it has gone)."""
        if self._dark is not None:
            m = self._volume  # the cells whose centres lie in the box, as the volume forgets them
            a = np.ceil((np.asarray(lo, float) - m.origin) / m.voxel_size - 0.5).astype(int)
            b = np.floor((np.asarray(hi, float) - m.origin) / m.voxel_size - 0.5).astype(int) + 1
            a, b = np.clip(a, 0, m.shape), np.clip(b, 0, m.shape)
            self._dark[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = False
        return self._volume.forget(lo, hi)

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] lie more than ``margin`` [m] behind a surface the cameras saw
        (their mean signed distance over the frames that looked at them), or, with ``blind``, in a
        camera's blind stretch no ray with a return crossed since; outside the map: none."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        m = self._volume
        ijk = m.world_to_index(p)
        inside = m.in_map(ijk)
        out = np.zeros(len(p), dtype=bool)
        i, j, k = ijk[inside].T
        behind = m.tsdf[i, j, k] * m.truncation < -margin
        seen = m.weight[i, j, k] > 0
        out[inside] = seen & behind
        if self._dark is not None:
            out[inside] |= ~seen & self._dark[i, j, k]
        return out
