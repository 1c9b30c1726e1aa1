"""Depth rendering of a simulated scene by ray casting (open3d ``RaycastingScene``), with Kinect-like noise.

A :class:`DepthRenderer` holds the scene's triangle meshes (world frame) and a pinhole camera
(:class:`~occlugrasp_cli.session.depth.Intrinsics`). Given a camera pose ``T_world_camera`` (4, 4)
that maps points of the ROS optical camera frame (+z forward, +x right, +y down) to the world, it
gives:

- :meth:`DepthRenderer.cast`: exact first hits per pixel: z-depth [m], which mesh, and the cosine
  of the incidence angle;
- :meth:`DepthRenderer.render`: a depth image as a sensor returns it, (H, W) float32 [m] with
  0 = no return, after the :class:`NoiseModel`;
- :meth:`DepthRenderer.visible_counts`: how many pixels of each mesh are seen within range.

Pixel (u, v) is the ray through image coordinates (u, v) with ``u = 0 .. W-1`` at pixel centres
(the ROS / OpenCV convention: ``x = (u - cx) / fx``), the same convention depth back-projection
uses elsewhere in occlugrasp. (open3d's ``create_rays_pinhole`` shoots through ``u + 0.5``.)

Ray directions have camera-frame z = 1, so the hit distance open3d returns *is* the z-depth.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..errors import SimError
from ..readonly import ReadOnly
from ..session.depth import Intrinsics

__all__ = ["NOISE_KINDS", "DepthRenderer", "NoiseModel", "RayHits"]

NOISE_KINDS = ("kinect", "none")

# The error class raised for misuse (bad options, bad poses).
_Error = SimError

# Rows per small matrix product. Products over a whole image are big enough for OpenBLAS to
# start its worker threads, which then spin for a while after the call and take the cores that
# Embree's ray casting (TBB) needs next: on 2 cores that made frames several times slower. Products
# of this many rows stay single-threaded (and fit in L2).
_CHUNK = 8192


@dataclass(frozen=True)
class NoiseModel:
    """Kinect-like depth sensor model applied by :meth:`DepthRenderer.render`.

    ``kind="kinect"``, applied in this order to the exact z-depth ``z`` [m] of each pixel:

    1. grazing cutoff: no return where the angle between the ray and the surface normal exceeds
       ``grazing_deg`` [deg];
    2. axial Gaussian noise with standard deviation ``axial_coeff * z**2`` [m];
    3. disparity quantization: with disparity ``d = fx * baseline / z`` [px], the depth becomes
       ``fx * baseline / (round(d / disparity_step) * disparity_step)`` (skipped when
       ``baseline`` or ``disparity_step`` is 0);
    4. range cutoff: no return where the noisy depth is outside [``min_range``, ``max_range``] [m];
    5. dropout: each remaining pixel independently has no return with probability ``dropout``.

    ``kind="none"``: the exact z-depth within [``min_range``, ``max_range``], nothing else; deterministic.
    """

    kind: str = "kinect"
    min_range: float = 0.35
    """[m] no return nearer than this."""
    max_range: float = 1.4
    """[m] no return farther than this."""
    axial_coeff: float = 1.425e-3
    """[1/m] axial standard deviation = axial_coeff * z**2 [m]."""
    baseline: float = 0.075
    """[m] projector-camera baseline, for disparity quantization."""
    disparity_step: float = 0.125
    """[px] disparity quantum (Kinect: 1/8 px)."""
    grazing_deg: float = 80.0
    """[deg] no return where the ray meets the surface at a larger angle to its normal."""
    dropout: float = 0.0
    """Probability that a valid pixel randomly has no return."""

    def __post_init__(self) -> None:
        checks.choice(self.kind, "noise kind", NOISE_KINDS, _Error)
        checks.number(self.min_range, "noise min_range", _Error, gt=0, unit="m")
        checks.number(self.max_range, "noise max_range", _Error, gt=0, unit="m", finite=False)
        if self.min_range >= self.max_range:
            raise _Error(
                f"noise range [min_range={self.min_range}, max_range={self.max_range}] m is invalid; "
                "valid: 0 < min_range < max_range"
            )
        for name in ("axial_coeff", "baseline", "disparity_step"):
            checks.number(getattr(self, name), f"noise {name}", _Error, ge=0)
        checks.number(self.dropout, "noise dropout", _Error, ge=0, lt=1)
        checks.number(self.grazing_deg, "noise grazing_deg", _Error, gt=0, le=90, unit="deg")

    @property
    def is_random(self) -> bool:
        """Whether rendering with this model draws random numbers (so needs a generator)."""
        return self.kind == "kinect" and (self.axial_coeff > 0.0 or self.dropout > 0.0)

    @property
    def quantizes(self) -> bool:
        """Whether disparity quantization is applied."""
        return self.kind == "kinect" and self.baseline > 0.0 and self.disparity_step > 0.0

    def depth_quantum(self, z: ArrayLike, fx: float) -> NDArray[np.float64]:
        """Depth step [m] of the disparity quantization at depths ``z`` [m] (shape of ``z``) for focal length ``fx`` [px].

        ``q_z = z**2 * disparity_step / (fx * baseline)`` to first order; 0 when not quantizing.
        """
        z = np.asarray(z, dtype=float)
        if not self.quantizes:
            return np.zeros_like(z)
        return z * z * self.disparity_step / (fx * self.baseline)


class RayHits(NamedTuple):
    """Exact first hits of the camera's pixel rays (:meth:`DepthRenderer.cast`)."""

    depth: NDArray[np.float32]
    """(H, W) z-depth [m] in the camera frame; inf where the ray hits nothing."""
    geometry: NDArray[np.int32]
    """(H, W) index into the renderer's meshes of the mesh hit; -1 where nothing is hit."""
    cos_incidence: NDArray[np.float32]
    """(H, W) |cos| of the angle between the ray and the hit surface's normal, in [0, 1]; 0 where missed."""


def _mesh_arrays(mesh: object, index: int) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """(N, 3) float32 vertices [m] and (M, 3) uint32 triangles of a legacy or tensor open3d mesh."""
    if isinstance(mesh, o3d.geometry.TriangleMesh):
        vertices = np.asarray(mesh.vertices)
        triangles = np.asarray(mesh.triangles)
    elif isinstance(mesh, o3d.t.geometry.TriangleMesh):
        has_vertices = "positions" in mesh.vertex
        vertices = mesh.vertex.positions.cpu().numpy() if has_vertices else np.zeros((0, 3))
        has_triangles = "indices" in mesh.triangle
        triangles = mesh.triangle.indices.cpu().numpy() if has_triangles else np.zeros((0, 3), np.int64)
    else:
        raise _Error(f"mesh {index} is a {type(mesh).__name__}; valid: open3d.geometry.TriangleMesh")
    vertices = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
    triangles = np.ascontiguousarray(triangles).reshape(-1, 3)
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise _Error(f"mesh {index} has triangle indices outside its {len(vertices)} vertices")
    if not np.isfinite(vertices).all():
        raise _Error(f"mesh {index} has non-finite vertex coordinates")
    return vertices, triangles.astype(np.uint32)


def _standard_normal(rng: np.random.Generator, n: int) -> NDArray[np.float32]:
    """(n,) float32 standard normal samples by the Box-Muller transform of ``rng``'s float32 uniforms.

    About twice as fast as ``rng.standard_normal(n, dtype=np.float32)`` (vectorized log, sqrt,
    sin, cos); exact in distribution up to float32 resolution (|sample| <= 5.8).
    """
    half = (n + 1) // 2
    u = rng.random(2 * half, dtype=np.float32)
    radius, angle = u[:half], u[half:]
    np.subtract(np.float32(1.0), radius, out=radius)  # (0, 1]
    np.log(radius, out=radius)
    radius *= np.float32(-2.0)
    np.sqrt(radius, out=radius)
    angle *= np.float32(2.0 * math.pi)
    out = np.empty(2 * half, dtype=np.float32)
    np.cos(angle, out=out[:half])
    np.sin(angle, out=out[half:])
    out[:half] *= radius
    out[half:] *= radius
    return out[:n]


def _check_pose(T_world_camera: ArrayLike) -> NDArray[np.float64]:
    T = np.asarray(T_world_camera, dtype=float)
    if T.shape != (4, 4):
        raise _Error(f"camera pose T_world_camera has shape {T.shape}; valid: a (4, 4) rigid transform")
    if not np.isfinite(T).all():
        raise _Error("camera pose T_world_camera has non-finite entries")
    return T


class DepthRenderer:
    """Renders depth images of fixed world-frame meshes from a pinhole camera at any pose.

    Parameters
    ----------
    meshes
        Triangle meshes in the world frame [m] (``open3d.geometry.TriangleMesh``; tensor meshes
        are accepted too). Mesh ``i`` has geometry index ``i`` in :meth:`cast`. A mesh without
        triangles is allowed and never hit.
    intrinsics
        The camera: image size and pinhole parameters [px].
    noise
        The sensor model :meth:`render` applies.

    One renderer may be used from several threads; its calls are serialized.
    """

    def __init__(
        self,
        meshes: Sequence[o3d.geometry.TriangleMesh],
        intrinsics: Intrinsics,
        noise: NoiseModel | None = None,
    ) -> None:
        if not isinstance(intrinsics, Intrinsics):
            raise _Error(f"intrinsics is a {type(intrinsics).__name__}; valid: occlugrasp Intrinsics")
        noise = NoiseModel() if noise is None else noise
        if not isinstance(noise, NoiseModel):
            raise _Error(f"noise is a {type(noise).__name__}; valid: NoiseModel")
        self._intrinsics = intrinsics
        self._noise = noise
        self._n_meshes = len(meshes)

        self._scene = o3d.t.geometry.RaycastingScene()
        ids: list[tuple[int, int]] = []  # (open3d geometry id, mesh index)
        for index, mesh in enumerate(meshes):
            vertices, triangles = _mesh_arrays(mesh, index)
            if len(triangles) == 0:
                continue
            gid = self._scene.add_triangles(
                o3d.core.Tensor.from_numpy(vertices), o3d.core.Tensor.from_numpy(triangles)
            )
            ids.append((int(gid), index))
        # open3d numbers geometries 0, 1, ... in order: then its uint32 ids (INVALID_ID = 2**32 - 1)
        # viewed as int32 are the mesh indices, with -1 for a miss. Otherwise look them up.
        self._identity_ids = all(gid == index for gid, index in ids)
        lut_size = max((gid for gid, _ in ids), default=-1) + 1
        self._id_lut = np.full(lut_size + 1, -1, dtype=np.int32)  # last entry: any unknown id
        for gid, index in ids:
            self._id_lut[gid] = index

        W, H = intrinsics.width, intrinsics.height
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        # Camera-frame ray directions (H*W, 3) with z = 1: [x, y, 1].
        self._dirs = np.empty((H * W, 3), dtype=np.float32)
        self._dirs[:, 0] = ((u - intrinsics.cx) / intrinsics.fx).ravel()
        self._dirs[:, 1] = ((v - intrinsics.cy) / intrinsics.fy).ravel()
        self._dirs[:, 2] = 1.0
        self._x = np.ascontiguousarray(self._dirs[:, 0])  # (H*W,) x / z
        self._y = np.ascontiguousarray(self._dirs[:, 1])  # (H*W,) y / z
        norm = np.sqrt(np.einsum("ij,ij->i", self._dirs.astype(np.float64), self._dirs.astype(np.float64)))
        self._inv_norm = (1.0 / norm).astype(np.float32)  # (H*W,) 1 / |direction|
        # cos(angle) >= cos(grazing) <=> |n . d| >= cos(grazing) |d| (unit normals). A tiny floor keeps
        # misses (zero normals) and exactly tangent rays out when grazing_deg = 90.
        cos_grazing = max(math.cos(math.radians(noise.grazing_deg)), 1e-30)
        self._grazing_threshold = (cos_grazing * norm).astype(np.float32)  # (H*W,)

        # Rays (H*W, 6) = [x, y, 1] @ M with M (3, 6) = [[0, R[:, 0]], [0, R[:, 1]], [t, R[:, 2]]]:
        # float32 GEMMs per frame write origins and world directions into a buffer that the open3d
        # tensor shares (zero copy).
        self._M = np.zeros((3, 6), dtype=np.float32)
        self._rays = np.empty((H * W, 6), dtype=np.float32)
        self._rays_tensor = o3d.core.Tensor.from_numpy(self._rays)
        self._lock = threading.Lock()

        # Disparity quantization constant c = fx * baseline / step [m]: z_q = c / rint(c / z).
        self._quant_c = (
            np.float32(intrinsics.fx * noise.baseline / noise.disparity_step) if noise.quantizes else None
        )

    intrinsics = ReadOnly[Intrinsics]("The camera.")
    noise = ReadOnly[NoiseModel]("The sensor model :meth:`render` applies.")
    n_meshes = ReadOnly[int]("Number of meshes given (geometry indices are 0 .. n_meshes - 1).")

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W) [px]."""
        return self._intrinsics.height, self._intrinsics.width

    # -- casting ----------------------------------------------------------------------------------

    def _cast(self, T_world_camera: ArrayLike) -> tuple[dict[str, o3d.core.Tensor], NDArray[np.float32]]:
        """Casts every pixel ray: open3d's result (tensors of H*W rays) and R (3, 3) float32, the
        camera-to-world rotation."""
        T = _check_pose(T_world_camera)
        R = T[:3, :3].astype(np.float32)
        with self._lock:
            M = self._M
            M[0, 3:] = R[:, 0]
            M[1, 3:] = R[:, 1]
            M[2, 3:] = R[:, 2]
            M[2, :3] = T[:3, 3]
            rays, dirs = self._rays, self._dirs
            for s in range(0, rays.shape[0], _CHUNK):
                np.matmul(dirs[s : s + _CHUNK], M, out=rays[s : s + _CHUNK])
            result = self._scene.cast_rays(self._rays_tensor)
        return result, R

    def _abs_cos_times_norm(
        self, normals: NDArray[np.float32], R: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """(H*W,) |n . d| for world unit normals n (H*W, 3) and world directions d = R @ [x, y, 1]."""
        # n . (R d_cam) = (R^T n) . [x, y, 1], with R^T n as (3, k) GEMMs of k = _CHUNK pixels.
        n_pix = normals.shape[0]
        dot = np.empty(n_pix, dtype=np.float32)
        nc_buf = np.empty((3, min(_CHUNK, n_pix)), dtype=np.float32)
        Rt = np.ascontiguousarray(R.T)
        x, y = self._x, self._y
        for s in range(0, n_pix, _CHUNK):
            e = min(s + _CHUNK, n_pix)
            nc = nc_buf[:, : e - s]
            np.matmul(Rt, normals[s:e].T, out=nc)
            out = dot[s:e]
            np.multiply(nc[0], x[s:e], out=out)
            nc[1] *= y[s:e]
            out += nc[1]
            out += nc[2]
        return np.abs(dot, out=dot)

    def _geometry(self, ids: NDArray[np.uint32]) -> NDArray[np.int32]:
        if self._identity_ids:
            return ids.view(np.int32)
        return self._id_lut[np.minimum(ids, len(self._id_lut) - 1)]

    def cast(self, T_world_camera: ArrayLike) -> RayHits:
        """Exact first hits of all pixel rays from the camera at ``T_world_camera`` (4, 4) [m].

        Returns :class:`RayHits` of (H, W) arrays: z-depth [m] (inf = miss), mesh index (-1 = miss),
        and |cos| of the incidence angle (0 = miss). No noise, no range limits.
        """
        result, R = self._cast(T_world_camera)
        shape = self.shape
        depth = result["t_hit"].numpy()
        geometry = self._geometry(result["geometry_ids"].numpy())
        cos = self._abs_cos_times_norm(result["primitive_normals"].numpy(), R)
        cos *= self._inv_norm
        np.minimum(cos, 1.0, out=cos)
        return RayHits(depth.reshape(shape), geometry.reshape(shape), cos.reshape(shape))

    def render(
        self, T_world_camera: ArrayLike, rng: np.random.Generator | None = None
    ) -> NDArray[np.float32]:
        """Depth image (H, W) float32 [m] seen from ``T_world_camera`` (4, 4), 0 = no return.

        Applies :attr:`noise` (see :class:`NoiseModel`); ``rng`` supplies its randomness and is
        required when the model draws random numbers (kinect with axial noise or dropout).
        """
        noise = self._noise
        if noise.is_random and rng is None:
            raise _Error("a noisy render needs a random generator (rng); or use NoiseModel(kind='none')")
        result, R = self._cast(T_world_camera)
        z = result["t_hit"].numpy()  # (H*W,) float32, owned by this result: modified in place
        lo, hi = np.float32(noise.min_range), np.float32(noise.max_range)
        if noise.kind == "none":
            np.copyto(z, 0.0, where=~((z >= lo) & (z <= hi)))
            return z.reshape(self.shape)

        # 1. grazing cutoff (misses have zero normals and are cut here too)
        dot = self._abs_cos_times_norm(result["primitive_normals"].numpy(), R)
        np.copyto(z, 0.0, where=dot < self._grazing_threshold)
        # 2. axial noise, sigma = axial_coeff z^2 (0 stays 0)
        if noise.axial_coeff > 0.0:
            assert rng is not None
            n = _standard_normal(rng, z.shape[0])
            n *= np.float32(noise.axial_coeff)
            n *= z
            n *= z
            z += n
        # 3. disparity quantization z = c / rint(c / z) (0 -> inf -> 0)
        c = self._quant_c
        if c is not None:
            with np.errstate(divide="ignore"):
                q = np.divide(c, z)
                np.rint(q, out=q)
                np.divide(c, q, out=z)
        # 4. range cutoff on the noisy depth
        np.copyto(z, 0.0, where=~((z >= lo) & (z <= hi)))
        # 5. dropout
        if noise.dropout > 0.0:
            assert rng is not None
            np.copyto(z, 0.0, where=rng.random(z.shape[0], dtype=np.float32) < np.float32(noise.dropout))
        return z.reshape(self.shape)

    def visible_counts(self, T_world_camera: ArrayLike) -> NDArray[np.int64]:
        """(n_meshes,) number of pixels whose first hit is each mesh at an exact depth within
        [noise.min_range, noise.max_range] [m]."""
        result, _ = self._cast(T_world_camera)
        z = result["t_hit"].numpy()
        geometry = self._geometry(result["geometry_ids"].numpy())
        seen = (z >= np.float32(self._noise.min_range)) & (z <= np.float32(self._noise.max_range))
        seen &= geometry >= 0
        return np.bincount(geometry[seen], minlength=self._n_meshes).astype(np.int64)
