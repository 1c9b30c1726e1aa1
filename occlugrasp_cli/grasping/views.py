"""Which unknown space is hidden: behind a surface a camera saw, rather than where no camera looked.

:func:`.obstacles.map_obstacles` counts unknown space as occupied only where it is hidden (given a
:class:`HiddenSpace`): occlusion shadows and the insides of objects may hide anything, space no
camera looked into (around the arm, beyond the range) is taken as free.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import open3d as o3d

    from ..session import Intrinsics

__all__ = ["CameraViews", "HiddenSpace"]


class HiddenSpace(Protocol):
    """What tells hidden unknown space from space no camera looked into: :class:`CameraViews`
    (cameras and the surface they saw) or a :class:`~occlugrasp_cli.mapping.ShadowMap`."""

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] lie more than ``margin`` [m] behind a surface a camera saw."""
        ...


@dataclass(frozen=True)
class CameraViews:
    """The cameras a map was fused from and the surface they saw, to tell hidden space from space
    no camera looked into.

    Attributes:
        T_world_camera: (F, 4, 4) camera poses [m].
        intrinsics: their intrinsics.
        surface: the fused surface (an open3d TriangleMesh, e.g. ``TsdfMap.mesh()``).
        near: range [m] under which the camera sees nothing.
    """

    T_world_camera: NDArray[np.float64]
    intrinsics: Intrinsics
    surface: o3d.geometry.TriangleMesh
    near: float = 0.1

    @classmethod
    def spread(
        cls,
        T_world_camera: ArrayLike,
        intrinsics: Intrinsics,
        surface: o3d.geometry.TriangleMesh,
        most: int = 60,
    ) -> CameraViews:
        """At most ``most`` of the cameras, evenly spread over the recording (plenty to tell what
        was hidden; every camera costs a ray per unknown cell)."""
        T = np.asarray(T_world_camera, dtype=float).reshape(-1, 4, 4)
        keep = np.unique(np.linspace(0, len(T) - 1, min(len(T), most)).astype(int))
        return cls(T[keep], intrinsics, surface)

    @functools.cached_property
    def _scene(self) -> o3d.t.geometry.RaycastingScene:
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        if len(self.surface.triangles):
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.surface))
        return scene

    def hidden(self, points: ArrayLike, margin: float = 0.0) -> NDArray[np.bool_]:
        """Which points (K, 3) [m] some camera looked toward and saw a surface in front of (by
        more than ``margin`` [m]): occlusion shadows and the insides of objects. Points on rays
        that returned nothing (beyond the range, into the open) and points outside every view
        are not hidden: nothing was seen in front of them.

        Repeated camera poses are looked through once, and each camera's view test runs only on
        the points in cubes that straddle its frustum's sides (:func:`_near_views`); the result
        is the same as testing every point against every camera."""
        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        hidden = np.zeros(len(p), dtype=bool)
        intr = self.intrinsics
        T_all = np.asarray(self.T_world_camera, dtype=np.float32).reshape(-1, 4, 4)
        _, first = np.unique(T_all.reshape(len(T_all), -1), axis=0, return_index=True)
        T_all = T_all[np.sort(first)]  # a camera that held still sees the same again
        # The points sorted by cube, as coordinate rows (3, K): a camera's points are runs of
        # neighbours in memory, and the arithmetic runs on contiguous rows.
        order, views = _near_views(p, T_all, intr, self.near)
        rows = np.ascontiguousarray(p[order].T)
        for T, (inside, edge) in zip(T_all, views, strict=True):
            inside, edge = inside[~hidden[inside]], edge[~hidden[edge]]
            idx = np.concatenate([inside, edge[self._sees(T, rows[:, edge])]])
            if not len(idx):
                continue
            hidden[idx[self._occluded(T[:3, 3], rows[:, idx], margin)]] = True
        out = np.empty_like(hidden)
        out[order] = hidden
        return out

    def _occluded(
        self, origin: NDArray[np.float32], rows: NDArray[np.float32], margin: float
    ) -> NDArray[np.bool_]:
        """Whether the first surface hit on the ray from ``origin`` (3,) through each point (rows
        (3, K) [m]) is more than ``margin`` [m] before the point.

        Unit directions and the closest hit: Embree's ray-triangle test is not watertight, so a
        ray grazing a mesh edge can hit or miss with the direction's length; this is the ray the
        plain test casts (an any-hit query on rays scaled to end at the point differed there)."""
        import open3d as o3d

        d = rows - origin[:, None]
        # np.linalg.norm(p - origin, axis=1) bit for bit: float32 squares summed x, y, then z.
        dist = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        rays = np.empty((d.shape[1], 6), dtype=np.float32)  # origin, unit direction
        rays[:, :3] = origin
        rays[:, 3:] = (d / dist).T
        # open3d's stubs list Tensor(ndarray) only with a dtype and a device; both are inferred.
        tensor = o3d.core.Tensor(rays)  # type: ignore[call-overload]
        t_hit = self._scene.cast_rays(tensor)["t_hit"].numpy()
        out: NDArray[np.bool_] = t_hit < dist - margin
        return out

    def _sees(self, T: NDArray[np.float32], rows: NDArray[np.float32]) -> NDArray[np.bool_]:
        """Whether the camera at ``T`` (4, 4) has the points (rows (3, K) [m]) in its image and
        beyond :attr:`near` (float32: the cells number up to a million)."""
        intr = self.intrinsics
        # (p - t) @ R by rows, each coordinate summed x, y, then z as the (K, 3) way did.
        d = rows - T[:3, 3, None]
        c = [d[0] * T[0, j] + d[1] * T[1, j] + d[2] * T[2, j] for j in range(3)]
        z = c[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = c[0] / z * intr.fx + intr.cx
            v = c[1] / z * intr.fy + intr.cy
        ok: NDArray[np.bool_] = (
            (z > self.near) & (u >= -0.5) & (u <= intr.width - 0.5) & (v >= -0.5) & (v <= intr.height - 0.5)
        )
        return ok


_SLACK_PIXELS = 1.0  # [px] a cube is in or out of a frustum when it is this far inside or outside its sides
_SLACK_NEAR = 1e-3  # [m] ... and this far beyond or before its near plane
_BLOCK = 0.08  # [m] side of the cubes :func:`_near_views` sorts the points into


def _near_views(
    p: NDArray[np.float32], T_all: NDArray[np.float32], intr: Intrinsics, near: float
) -> tuple[NDArray[np.intp], list[tuple[NDArray[np.intp], NDArray[np.intp]]]]:
    """The points (K, 3) [m] sorted by the world-aligned cube of side ``_BLOCK`` they lie in (the
    permutation ``order`` (K,)), and per camera the positions in that order of the points it
    certainly sees and of those it may see: in cubes inside the frustum by ``_SLACK_PIXELS`` and
    ``_SLACK_NEAR``, and in cubes across its sides (:meth:`CameraViews._sees` decides those
    points; its float32 division is off by far less than a pixel).

    For depth z > 0, ``u ≥ -0.5`` is ``x·fx + (cx + 0.5)·z ≥ 0`` in camera coordinates (x, y, z),
    linear in the world point: a frustum is 5 half-spaces, and a cube lies inside one when its
    corner least along the normal does, outside when its corner farthest along it does."""
    if len(p) == 0:
        none = np.zeros(0, dtype=np.intp)
        return none, [(none, none) for _ in T_all]
    key_lo, dims, flat = _cube_keys(p)
    if int(np.prod(dims)) <= np.iinfo(np.int16).max:
        flat = flat.astype(np.int16)  # numpy's stable sort of 16-bit keys is a radix sort
    order = np.argsort(flat, kind="stable")
    ranked = flat[order]
    first = np.flatnonzero(np.r_[True, ranked[1:] != ranked[:-1]])
    count = np.diff(np.r_[first, len(ranked)])
    cubes = ranked[first].astype(np.int64)
    centre = (np.stack(np.unravel_index(cubes, tuple(dims)), axis=1) + key_lo + 0.5) * _BLOCK  # (B, 3) [m]
    # Each row: coefficients of (x, y, z) in camera coordinates, and a constant: the sides.
    rows = np.array(
        [
            [0.0, 0.0, 1.0, -near],
            [intr.fx, 0.0, intr.cx + 0.5, 0.0],
            [-intr.fx, 0.0, intr.width - 0.5 - intr.cx, 0.0],
            [0.0, intr.fy, intr.cy + 0.5, 0.0],
            [0.0, -intr.fy, intr.height - 0.5 - intr.cy, 0.0],
        ]
    )
    # The near plane moved by _SLACK_NEAR [m]; a side by _SLACK_PIXELS [px] (its z coefficient).
    slack = np.array([[0.0, 0.0, 0.0, _SLACK_NEAR]] + [[0.0, 0.0, _SLACK_PIXELS, 0.0]] * 4)
    R = T_all[:, :3, :3].astype(float)  # (F, 3, 3): camera coordinates c = Rᵀ (p - t)
    t = T_all[:, :3, 3].astype(float)
    out: list[NDArray[np.bool_]] = []
    for a in (rows - slack, rows + slack):  # narrowed: certainly seen; widened: maybe seen
        A = np.einsum("kj,fij->fki", a[:, :3], R)  # (F, 5, 3): world coefficients
        b = a[None, :, 3] - np.einsum("fki,fi->fk", A, t)  # (F, 5)
        level = (centre @ A.reshape(-1, 3).T).reshape(len(centre), -1, 5).transpose(1, 0, 2) + b[:, None, :]
        spread = 0.5 * _BLOCK * np.abs(A).sum(axis=2)[:, None, :]
        out.append(np.all(level - spread >= 0, axis=2) if not out else np.all(level + spread >= 0, axis=2))
    return order, [
        (_ranges(first, count, inside), _ranges(first, count, reach & ~inside))
        for inside, reach in zip(*out, strict=True)
    ]


def _cube_keys(p: NDArray[np.float32]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The cube of side ``_BLOCK`` each point (K, 3) [m] lies in: the first cube's index (3,), the
    cubes' grid shape (3,) and each point's flat (C-order) cube index (K,).

    Per axis on contiguous float32 columns (the (K, 3) float64 way costs several times more). A
    float32 product can put a point ~1e-7 m across a cube's face into the next cube; the cube
    tests' slack (a pixel, a millimetre) is far wider, so both cubes classify it rightly."""
    columns = p.T.copy()  # (3, K), C order; a copy: scaled in place below
    np.multiply(columns, np.float32(1.0 / _BLOCK), out=columns)
    np.floor(columns, out=columns)
    key_lo = columns.min(axis=1).astype(np.int64)
    dims = columns.max(axis=1).astype(np.int64) - key_lo + 1
    flat = np.zeros(len(p), dtype=np.int64)
    for axis in range(3):
        flat *= dims[axis]
        flat += columns[axis].astype(np.int64) - key_lo[axis]
    return key_lo, dims, flat


def _ranges(first: NDArray[np.intp], count: NDArray[np.intp], keep: NDArray[np.bool_]) -> NDArray[np.intp]:
    """``first[i] … first[i] + count[i] - 1`` for the cubes i kept, concatenated (ascending)."""
    f, n = first[keep], count[keep]
    return np.repeat(f - np.cumsum(n) + n, n) + np.arange(int(n.sum()))
