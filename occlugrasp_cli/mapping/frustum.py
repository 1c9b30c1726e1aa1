"""Which blocks of a map a depth frame can update: bounding spheres against the image's wedge,
and the farthest return over any rectangle of pixels (a sparse table of tile maxima)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ..session import Intrinsics

__all__ = ["TILE", "RangeMax", "blocks_in_view", "sphere_in_view"]

TILE = 8  # [px] the tiles in which the farthest return is looked up, to pick the blocks a frame updates
_AHEAD = 1e-3  # [m] a block whose nearest corner is nearer than this lies across the camera's plane


def sphere_in_view(centres: NDArray[np.float64], radius: float, i: Intrinsics) -> NDArray[np.bool_]:
    """Which spheres (centres (N, 3) in the camera frame [m]) reach within ``radius`` of the
    wedge the image's four sides bound (pixels −0.5 … size − 0.5)."""
    x, y, z = centres.T
    out = np.ones(len(centres), dtype=bool)
    for a, b, f, c, n in ((x, z, i.fx, i.cx, i.width), (y, z, i.fy, i.cy, i.height)):
        lo, hi = (-0.5 - c) / f, (n - 0.5 - c) / f  # the sides: a = lo·z and a = hi·z
        out &= (a - lo * b) / math.hypot(1.0, lo) >= -radius
        out &= (hi * b - a) / math.hypot(1.0, hi) >= -radius
    return out


class RangeMax:
    """The farthest return [m] in any rectangle of pixels, to the next :data:`TILE`: a sparse
    table over tiles (the max of 2^a × 2^b tiles at every tile), four look-ups per rectangle."""

    def __init__(self, depth: NDArray[np.float32]) -> None:
        h, w = depth.shape
        ny, nx = -(-h // TILE), -(-w // TILE)
        padded = depth
        if (h, w) != (ny * TILE, nx * TILE):
            padded = np.zeros((ny * TILE, nx * TILE), dtype=np.float32)
            padded[:h, :w] = depth
        # Max over strided slices: numpy reduces small inner axes slowly (0.4 vs 1.8 ms at VGA).
        cols = padded[:, 0::TILE].copy()
        for k in range(1, TILE):
            np.maximum(cols, padded[:, k::TILE], out=cols)
        tiles = cols[0::TILE].copy()
        for k in range(1, TILE):
            np.maximum(tiles, cols[k::TILE], out=tiles)
        self.top = float(tiles.max())
        self.shape = (ny, nx)
        n_a, n_b = max(1, (ny - 1).bit_length()) + 1, max(1, (nx - 1).bit_length()) + 1
        # (A, B, ny, nx), level by level on whole slabs (the windows 2^b wide first, then 2^a tall).
        # Windows past the last tile keep what they cover; a query never reads one.
        table = np.empty((n_a, n_b, ny, nx), dtype=np.float32)
        table[0, 0] = tiles
        for b in range(1, n_b):
            step, prev, cur = 1 << (b - 1), table[0, b - 1], table[0, b]
            cur[:] = prev
            np.maximum(prev[:, :-step], prev[:, step:], out=cur[:, :-step])
        for a in range(1, n_a):
            step, prev, cur = 1 << (a - 1), table[a - 1], table[a]
            cur[:] = prev
            np.maximum(prev[:, :-step], prev[:, step:], out=cur[:, :-step])
        self._table = table

    def query(
        self,
        x0: NDArray[np.float64],
        x1: NDArray[np.float64],
        y0: NDArray[np.float64],
        y1: NDArray[np.float64],
    ) -> NDArray[np.float32]:
        """Max over pixel rectangles [x0, x1] × [y0, y1] (N,) each, clipped to the image."""
        ny, nx = self.shape
        tx0 = np.clip(x0 // TILE, 0, nx - 1).astype(np.int64)
        tx1 = np.clip(x1 // TILE, 0, nx - 1).astype(np.int64)
        ty0 = np.clip(y0 // TILE, 0, ny - 1).astype(np.int64)
        ty1 = np.clip(y1 // TILE, 0, ny - 1).astype(np.int64)
        a = np.floor(np.log2(ty1 - ty0 + 1)).astype(np.int64)
        b = np.floor(np.log2(tx1 - tx0 + 1)).astype(np.int64)
        ya, xb = ty1 - (1 << a) + 1, tx1 - (1 << b) + 1
        t = self._table
        return np.maximum.reduce([t[a, b, ty0, tx0], t[a, b, ya, tx0], t[a, b, ty0, xb], t[a, b, ya, xb]])


def blocks_in_view(
    depth: NDArray[np.float32],
    intrinsics: Intrinsics,
    T_camera_grid: NDArray[np.float64],
    centres: NDArray[np.float64],
    corners: NDArray[np.float64],
    radius: float,
    truncation: float,
) -> NDArray[np.bool_]:
    """Which blocks (centres (K, 3) in the grid frame [m], corner offsets (8, 3) from a centre [m],
    bounding spheres of ``radius`` [m]) a frame can update: a return in the image rectangle of the
    block's corners farther than the block's nearest corner less the ``truncation`` [m] (blocks
    across the camera's plane: any return). Conservative: a voxel is updated only where these hold."""
    out = np.zeros(len(centres), dtype=bool)
    table = RangeMax(depth)
    if not table.top > 0:
        return out
    R, t = T_camera_grid[:3, :3], T_camera_grid[:3, 3]
    i, r = intrinsics, radius
    # First on bounding spheres (cheap, the most blocks), then on the corners of the rest.
    c = centres @ R.T + t
    cand = np.flatnonzero(sphere_in_view(c, r, i) & (c[:, 2] - r < table.top + truncation))
    # Corner by corner, (8, K): numpy reduces over a leading axis fast, over a small inner one slowly.
    off = corners @ R.T  # (8, 3)
    cc = c[cand].T  # (3, K)
    x, y, z = (cc[a][None, :] + off[:, a, None] for a in range(3))
    near = z.min(axis=0)
    ahead = near > _AHEAD
    zs = np.where(ahead[None, :], z, 1.0)
    u, v = i.fx * x, i.fy * y
    u /= zs
    u += i.cx
    v /= zs
    v += i.cy
    # A voxel reads the pixel nearest its projection: one pixel of slack on either side.
    x0, x1 = np.floor(u.min(axis=0)) - 1, np.ceil(u.max(axis=0)) + 1
    y0, y1 = np.floor(v.min(axis=0)) - 1, np.ceil(v.max(axis=0)) + 1
    # Across the camera's plane the corners' images mean nothing: the sphere test stands.
    seen = ~ahead | ((x1 >= 0) & (x0 <= i.width - 1) & (y1 >= 0) & (y0 <= i.height - 1))
    far = np.full(len(cand), table.top)
    far[ahead] = table.query(x0[ahead], x1[ahead], y0[ahead], y1[ahead])
    out[cand] = seen & (far > 0) & (near < far + truncation)
    return out
