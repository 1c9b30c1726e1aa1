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
        are not hidden: nothing was seen in front of them."""
        import open3d as o3d

        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        hidden = np.zeros(len(p), dtype=bool)
        intr = self.intrinsics
        for T in np.asarray(self.T_world_camera, dtype=np.float32).reshape(-1, 4, 4):
            # Camera-frame coordinates of every point (float32: the cells number up to a million).
            # (p - t) @ R written out: a BLAS product this skinny pays for its thread pool.
            d = p - T[:3, 3]
            c = d[:, :1] * T[0, :3] + d[:, 1:2] * T[1, :3] + d[:, 2:3] * T[2, :3]
            z = c[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = c[:, 0] / z * intr.fx + intr.cx
                v = c[:, 1] / z * intr.fy + intr.cy
            ok = (
                (z > self.near)
                & (u >= -0.5)
                & (u <= intr.width - 0.5)
                & (v >= -0.5)
                & (v <= intr.height - 0.5)
            )
            ok &= ~hidden
            idx = np.flatnonzero(ok)
            if not len(idx):
                continue
            d = p[idx] - T[:3, 3]
            dist = np.linalg.norm(d, axis=1)
            rays = np.hstack([np.broadcast_to(T[:3, 3], d.shape), d / dist[:, None]])
            # open3d's stubs list Tensor(ndarray) only with a dtype and a device; both are inferred.
            tensor = o3d.core.Tensor(np.ascontiguousarray(rays))  # type: ignore[call-overload]
            t_hit = self._scene.cast_rays(tensor)["t_hit"].numpy()
            hidden[idx[t_hit < dist - margin]] = True
        return hidden
