"""The TSDF map: KinectFusion-style fusion of posed depth into voxels (open3d's dense volume).

Voxel classes (every voxel is exactly one):

- ``unknown``: never observed (weight 0) — behind surfaces, outside every frustum, beyond range;
- ``free``: observed empty space, weight > 0 and tsdf > ``FREE_TSDF`` (more than half a
  truncation distance in front of a surface);
- ``surface``: weight > 0 and tsdf ≤ ``FREE_TSDF``: the band around measured surfaces.

The tsdf is normalized to [-1, 1] (signed distance / truncation, the distance along the optical
axis), positive in front of the surface. The volume is open3d's ``VoxelBlockGrid`` over the blocks
that cover ``bounds`` (not a cube around them: open3d's ``UniformTSDFVolume`` is one, and updates
every voxel of it for every frame), mirrored in dense (x, y, z) grids for reading.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import open3d as o3d
import open3d.core as o3c
from numpy.typing import ArrayLike, NDArray

from ..errors import FusionError, InternalError
from ..transforms import invert

if TYPE_CHECKING:
    from ..session import DepthFrame, Intrinsics

__all__ = [
    "BLOCK",
    "BYTES_PER_VOXEL",
    "FREE_TSDF",
    "MAX_MAP_BYTES",
    "PEAK_BYTES_PER_VOXEL",
    "Bounds",
    "TsdfMap",
]

FREE_TSDF = 0.5
BLOCK = 8  # voxels a side of one block
# The blocks' tsdf and weight (float32, all reserved) and the dense mirror of both.
BYTES_PER_VOXEL = 16
# Peak while reading the grids: the above, the copies handed out and the previous ones a reader
# still holds; loading adds the file's arrays.
PEAK_BYTES_PER_VOXEL = 36
_TILE = 8  # [px] the tiles in which the farthest return is looked up, to pick the blocks a frame updates
_DEPTH_MAX = 1e4  # [m] no return is dropped for its range here (the session's reader does that)
CODE_UNSEEN = -128  # codes(): a voxel never observed
CODE_SCALE = 100  # codes(): steps per unit of normalized tsdf
_OWN_REFS = 2  # sys.getrefcount of a mirror array that no view refers to (its dict, the call)
MAX_MAP_BYTES = 1 << 30  # refuse maps whose peak memory exceeds 1 GiB unless asked
MAX_BOUNDS_SPAN = 1000.0  # [m] a side; more is a typo (or 1e308), never a workspace


def map_bytes_limit() -> int:
    """The map memory limit in force [B]: ``OCCLUGRASP_MAX_MAP_GIB`` GiB, else :data:`MAX_MAP_BYTES`."""
    from ..limits import MAP_GIB

    return int(MAP_GIB.value * 2**30)


@dataclass(frozen=True)
class Bounds:
    """An axis-aligned box in the world: ``lo`` (3,) and ``hi`` (3,) corners [m]."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise FusionError("bounds need 6 finite numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]")
        with np.errstate(over="ignore"):
            span = hi - lo
        if not np.all(span <= MAX_BOUNDS_SPAN):  # inf (an overflow) too
            raise FusionError(
                f"bounds span {np.array2string(span, precision=3)} m; a map is at most {MAX_BOUNDS_SPAN:g} m a side "
                "(give xmin,ymin,zmin,xmax,ymax,zmax [m] around the workspace)"
            )
        bad = [a for a, lo_a, hi_a in zip("xyz", lo, hi, strict=True) if hi_a <= lo_a]
        if bad:
            raise FusionError(
                f"bounds are empty or inverted along {', '.join(bad)}: "
                f"min {tuple(lo.round(3).tolist())} must be below max {tuple(hi.round(3).tolist())}"
            )

    @classmethod
    def parse(cls, text: str) -> Bounds:
        """From ``"xmin,ymin,zmin,xmax,ymax,zmax"`` [m]."""
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError as err:
            raise FusionError(
                f"bounds {text!r} must be 6 numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]"
            ) from err
        if len(values) != 6:
            raise FusionError(f"bounds {text!r} must be 6 numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]")
        return cls(tuple(values[:3]), tuple(values[3:]))  # type: ignore[arg-type]

    @property
    def extent(self) -> NDArray[np.float64]:
        return np.subtract(self.hi, self.lo)

    def to_list(self) -> list[float]:
        return [*map(float, self.lo), *map(float, self.hi)]


class TsdfMap:
    """A TSDF over ``bounds`` with cubic voxels of ``voxel_size`` [m] and ``truncation`` [m].

    Build it incrementally with :meth:`integrate`; read the voxel grids (x, y, z) with
    :attr:`tsdf`, :attr:`weight` and the class masks. ``max_bytes`` guards memory: a map that
    would need more is refused before anything is allocated.

    Voxels live in blocks of :data:`BLOCK`³ over the bounds (open3d's ``VoxelBlockGrid``, all
    blocks reserved up front): a frame updates only the blocks in its view frustum, and reading
    the grids copies only the blocks changed since the last read into the dense mirror.
    """

    def __init__(
        self,
        bounds: Bounds,
        voxel_size: float,
        truncation: float | None = None,
        *,
        max_bytes: int | None = None,
    ) -> None:
        max_bytes = map_bytes_limit() if max_bytes is None else max_bytes
        if not (voxel_size > 0 and math.isfinite(voxel_size)):
            raise FusionError(f"voxel size must be a positive length [m], got {voxel_size}")
        truncation = 4.0 * voxel_size if truncation is None else truncation
        if not (truncation > 0 and math.isfinite(truncation)):
            raise FusionError(f"truncation must be a positive distance [m], got {truncation}")
        if truncation < voxel_size:
            raise FusionError(
                f"truncation {truncation} m is shorter than a voxel ({voxel_size} m); use at least one voxel"
            )
        self.bounds = bounds
        self.voxel_size = float(voxel_size)
        self.truncation = float(truncation)
        self.shape = self.grid_shape(bounds, self.voxel_size)
        need = self.bytes_needed(bounds, self.voxel_size)
        if need > max_bytes:
            nx, ny, nz = self.shape
            raise FusionError(
                f"the map would need {need / 2**30:.2f} GiB ({nx}×{ny}×{nz} voxels of {voxel_size * 1000:.3g} mm); "
                f"the limit is {max_bytes / 2**30:.2f} GiB: use a larger --voxel-size or smaller --bounds, "
                "or raise the limit with OCCLUGRASP_MAX_MAP_GIB=N"
            )
        self.origin = np.asarray(bounds.lo, dtype=float)
        self.frames = 0
        self.blocks: tuple[int, int, int] = tuple(-(-n // BLOCK) for n in self.shape)  # type: ignore[assignment]
        self._padded = tuple(b * BLOCK for b in self.blocks)  # the mirror's shape: whole blocks
        # The block grid's voxel (i, j, k) sits at (i, j, k)·voxel in its own frame; this puts it
        # at the centre of the map's voxel (i, j, k).
        self._T_world_grid = np.eye(4)
        self._T_world_grid[:3, 3] = self.origin + 0.5 * self.voxel_size
        keys = np.indices(self.blocks).reshape(3, -1).T
        self._keys = np.ascontiguousarray(keys, dtype=np.int32)
        self._key_centres = (keys * BLOCK + 0.5 * (BLOCK - 1)) * self.voxel_size  # grid frame [m]
        # A block's 8 corners from its centre (its voxels' centres and half a voxel more) [m].
        self._corner_offsets = (np.indices((2, 2, 2)).reshape(3, -1).T - 0.5) * BLOCK * self.voxel_size
        self._radius = 0.5 * math.sqrt(3.0) * BLOCK * self.voxel_size  # a block's bounding sphere [m]
        self._new_volume()

    @staticmethod
    def grid_shape(bounds: Bounds, voxel_size: float) -> tuple[int, int, int]:
        """(nx, ny, nz) voxels of ``voxel_size`` [m] that cover ``bounds``."""
        counts = [float(e) / voxel_size for e in bounds.extent]
        if not all(math.isfinite(c) for c in counts):  # a voxel so small the count overflows
            raise FusionError(f"a voxel size of {voxel_size:g} m is too small for these bounds")
        return tuple(max(1, math.ceil(c - 1e-9)) for c in counts)  # type: ignore[return-value]

    @staticmethod
    def bytes_needed(bounds: Bounds, voxel_size: float) -> int:
        """Peak memory [B] of a map over ``bounds`` with voxels of ``voxel_size`` [m] (whole blocks)."""
        return (
            math.prod(-(-s // BLOCK) * BLOCK for s in TsdfMap.grid_shape(bounds, voxel_size))
            * PEAK_BYTES_PER_VOXEL
        )

    def _new_volume(self) -> None:
        n_blocks = len(self._keys)
        self._volume = o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight"),
            (o3c.float32, o3c.float32),
            ((1), (1)),
            self.voxel_size,
            BLOCK,
            n_blocks,
            o3c.Device("CPU:0"),
        )
        # The dense mirror: the grids and what is derived from them, kept per changed block.
        zero = np.zeros(self._padded, dtype=np.float32)
        self._mirror = _derived(zero, zero.copy())
        self._dirty = np.zeros(n_blocks, dtype=bool)
        self._views: dict[str, NDArray[Any]] = {}  # read-only views handed out since the last change

    # -- building ----------------------------------------------------------------------

    def integrate(self, frame: DepthFrame) -> None:
        """Fuse one posed depth frame."""
        self.integrate_depth(frame.depth, frame.intrinsics, frame.T_world_camera)

    def integrate_depth(
        self, depth: NDArray[np.float32], intrinsics: Intrinsics, T_world_camera: ArrayLike
    ) -> None:
        """Fuse depth (H, W) float32 [m] (0 = no return) seen from ``T_world_camera`` (4, 4)."""
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        T_camera_grid = invert(np.asarray(T_world_camera, dtype=float)) @ self._T_world_grid
        view = self._in_view(depth, intrinsics, T_camera_grid)
        self.frames += 1
        if not view.any():  # no return reaches the map: nothing changes
            return
        i = intrinsics
        K = np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])
        self._volume.integrate(
            o3c.Tensor(self._keys[view]),
            o3d.t.geometry.Image(o3c.Tensor(depth)),
            o3c.Tensor(K),
            o3c.Tensor(T_camera_grid),
            1.0,
            _DEPTH_MAX,
            self.truncation / self.voxel_size,
        )
        self._dirty |= view

    def _in_view(
        self, depth: NDArray[np.float32], intrinsics: Intrinsics, T_camera_grid: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Which blocks a frame can update: a return in the image rectangle of the block's corners
        farther than the block's nearest corner less the truncation (blocks across the camera's
        plane: any return). Conservative: a voxel is updated only where these hold."""
        out = np.zeros(len(self._keys), dtype=bool)
        table = _RangeMax(depth)
        if not table.top > 0:
            return out
        R, t = T_camera_grid[:3, :3], T_camera_grid[:3, 3]
        i, r = intrinsics, self._radius
        # First on bounding spheres (cheap, the most blocks), then on the corners of the rest.
        c = self._key_centres @ R.T + t
        cand = np.flatnonzero(_sphere_in_view(c, r, i) & (c[:, 2] - r < table.top + self.truncation))
        p = c[cand, None, :] + (self._corner_offsets @ R.T)[None]  # (K, 8, 3)
        z = p[..., 2]
        near = z.min(axis=1)
        ahead = near > 1e-3
        zs = np.where(ahead[:, None], z, 1.0)
        u, v = i.fx * p[..., 0] / zs + i.cx, i.fy * p[..., 1] / zs + i.cy
        # A voxel reads the pixel nearest its projection: one pixel of slack on either side.
        x0, x1 = np.floor(u.min(axis=1)) - 1, np.ceil(u.max(axis=1)) + 1
        y0, y1 = np.floor(v.min(axis=1)) - 1, np.ceil(v.max(axis=1)) + 1
        # Across the camera's plane the corners' images mean nothing: the sphere test stands.
        seen = ~ahead | ((x1 >= 0) & (x0 <= i.width - 1) & (y1 >= 0) & (y0 <= i.height - 1))
        far = np.full(len(cand), table.top)
        far[ahead] = table.query(x0[ahead], x1[ahead], y0[ahead], y1[ahead])
        out[cand] = seen & (far > 0) & (near < far + self.truncation)
        return out

    def reset(self) -> None:
        """Forget everything observed (the paper resets the map after each grasp)."""
        self._new_volume()
        self.frames = 0

    def forget(self, lo: ArrayLike, hi: ArrayLike) -> int:
        """Make every voxel whose centre lies in the box ``lo``–``hi`` (3,) [m] unknown again (weight 0).

        For space whose content has changed (an object grasped and carried away): what was seen
        there no longer holds, so it must be observed anew. Returns how many voxels were reset.
        """
        lo_i = np.ceil((np.asarray(lo, float) - self.origin) / self.voxel_size - 0.5).astype(int)
        hi_i = np.floor((np.asarray(hi, float) - self.origin) / self.voxel_size - 0.5).astype(int)
        lo_i = np.clip(lo_i, 0, np.asarray(self.shape))
        hi_i = np.clip(hi_i + 1, 0, np.asarray(self.shape))
        if np.any(hi_i <= lo_i):
            return 0
        self._sync()
        self._unshare()
        box = (slice(lo_i[0], hi_i[0]), slice(lo_i[1], hi_i[1]), slice(lo_i[2], hi_i[2]))
        n = int(np.count_nonzero(self._mirror["weight"][box]))
        zero = np.zeros(tuple(hi_i - lo_i), dtype=np.float32)
        for name, value in _derived(zero, zero).items():
            self._mirror[name][box] = value
        # The same voxels in the blocks, so later frames average from nothing there.
        b_lo, b_hi = lo_i // BLOCK, (hi_i - 1) // BLOCK + 1
        nb = np.asarray(self.blocks)
        flat = np.ravel_multi_index(np.indices(b_hi - b_lo).reshape(3, -1) + b_lo[:, None], nb)
        self._write_blocks(*self._allocated(flat))
        return n

    # -- reading -----------------------------------------------------------------------

    def _block_view(self, dense: NDArray[np.float32]) -> NDArray[np.float32]:
        bx, by, bz = self.blocks
        return dense.reshape(bx, BLOCK, by, BLOCK, bz, BLOCK)

    @staticmethod
    def _at(keys: NDArray[np.int64]) -> tuple[Any, ...]:
        """Index of the blocks ``keys`` (K, 3) in a :meth:`_block_view`: (K, 8, 8, 8) in x, y, z."""
        return keys[:, 0], slice(None), keys[:, 1], slice(None), keys[:, 2], slice(None)

    def _store(self, name: str) -> NDArray[np.float32]:
        # A block stores its voxels z-major ([z, y, x]); the mirror is (x, y, z).
        return self._volume.attribute(name).numpy().reshape(-1, BLOCK, BLOCK, BLOCK)

    def _allocated(self, flat: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The volume's buffer indices (K,) and keys (K, 3) of those blocks ``flat`` that it holds."""
        buf, found = self._volume.hashmap().find(o3c.Tensor(self._keys[flat]))
        found = found.numpy()
        return buf.numpy()[found].astype(np.int64), self._keys[flat[found]].astype(np.int64)

    def _write_blocks(self, buf: NDArray[np.int64], keys: NDArray[np.int64]) -> None:
        """The mirror's blocks ``keys`` (K, 3) into the volume's buffers ``buf`` (K,)."""
        for name in ("tsdf", "weight"):
            self._store(name)[buf] = self._block_view(self._mirror[name])[self._at(keys)].transpose(
                0, 3, 2, 1
            )

    def _unshare(self) -> None:
        """Before the mirror changes: copy each array a reader still holds a view of (what a
        reader was given never changes), change the others in place."""
        names, self._views = list(self._views), {}  # the map's own views first
        for name in names:
            # Every view (and view of a view) refers to the array that owns the memory, so the
            # owner's reference count tells whether one is left: here only the dict and the call.
            if sys.getrefcount(self._mirror[name]) > _OWN_REFS:
                self._mirror[name] = self._mirror[name].copy()

    def _sync(self) -> None:
        """Copy the blocks changed since the last read into the dense mirror."""
        if not self._dirty.any():
            return
        self._unshare()
        buf, keys = self._allocated(np.flatnonzero(self._dirty))
        t = self._store("tsdf")[buf].transpose(0, 3, 2, 1)
        w = self._store("weight")[buf].transpose(0, 3, 2, 1)
        for name, value in _derived(t, w).items():
            self._block_view(self._mirror[name])[self._at(keys)] = value
        self._dirty[:] = False

    def _view(self, name: str) -> NDArray[Any]:
        """A read-only (nx, ny, nz) view of a mirrored array, valid until the map changes."""
        self._sync()  # a change first drops the views handed out
        if name not in self._views:
            nx, ny, nz = self.shape
            view = self._mirror[name][:nx, :ny, :nz]
            view.flags.writeable = False
            self._views[name] = view
        return self._views[name]

    @property
    def tsdf(self) -> NDArray[np.float32]:
        """(nx, ny, nz) normalized signed distance in [-1, 1], positive in front of surfaces."""
        return self._view("tsdf")

    @property
    def weight(self) -> NDArray[np.float32]:
        """(nx, ny, nz) integration weight; 0 = never observed."""
        return self._view("weight")

    def codes(self) -> NDArray[np.int8]:
        """(nx, ny, nz) the map's state in one byte per voxel, a copy to keep while the map goes
        on (a quarter of the grids): the tsdf in steps of 1/:data:`CODE_SCALE`, rounded, or
        :data:`CODE_UNSEEN` where never observed. Kept per changed block, so it costs one copy."""
        self._sync()
        nx, ny, nz = self.shape
        return self._mirror["codes"][:nx, :ny, :nz].copy()

    @property
    def unknown(self) -> NDArray[np.bool_]:
        """(nx, ny, nz) never observed (weight 0), read-only."""
        return self._view("unknown")

    @property
    def free(self) -> NDArray[np.bool_]:
        return (self.weight > 0) & (self.tsdf > FREE_TSDF)

    @property
    def surface(self) -> NDArray[np.bool_]:
        return (self.weight > 0) & (self.tsdf <= FREE_TSDF)

    @property
    def solid(self) -> NDArray[np.bool_]:
        """Observed voxels on or behind a measured surface (tsdf ≤ 0): the band's half that is
        matter, not the free space just in front of it (what collision checks count); read-only."""
        return self._view("solid")

    def class_counts(self) -> dict[str, int]:
        w, t = self.weight, self.tsdf
        seen = w > 0
        free = int(np.count_nonzero(seen & (t > FREE_TSDF)))
        n_seen = int(np.count_nonzero(seen))
        return {"unknown": int(w.size - n_seen), "free": free, "surface": n_seen - free}

    def index_to_world(self, ijk: ArrayLike) -> NDArray[np.float64]:
        """World centres (N, 3) [m] of voxel indices (N, 3)."""
        return self.origin + (np.asarray(ijk, dtype=float) + 0.5) * self.voxel_size

    def world_to_index(self, points: ArrayLike) -> NDArray[np.int64]:
        """Voxel indices (N, 3) holding world points (N, 3); may lie outside ``shape``."""
        return np.floor((np.asarray(points, dtype=float) - self.origin) / self.voxel_size).astype(np.int64)

    def in_map(self, ijk: ArrayLike) -> NDArray[np.bool_]:
        ijk = np.asarray(ijk)
        return np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=-1)

    def _crop(self, geometry: o3d.geometry.Geometry3D) -> o3d.geometry.Geometry3D:
        box = o3d.geometry.AxisAlignedBoundingBox(np.asarray(self.bounds.lo), np.asarray(self.bounds.hi))
        return geometry.crop(box)

    def surface_cloud(self) -> o3d.geometry.PointCloud:
        """Zero crossings of the tsdf, interpolated between voxels, with normals, inside the bounds.

        Between two observed neighbours (along x, y or z) whose distances lie within ±0.98 and
        differ in sign; the normal is the tsdf's central-difference gradient (toward free space),
        interpolated the same way.
        """
        self._sync()
        # On the padded mirror: its extra voxels are unseen.
        points, normals = _zero_crossings(self._mirror["tsdf"], self._mirror["band"])
        cloud = o3d.geometry.PointCloud()
        cloud.points = o3d.utility.Vector3dVector(self.origin + (points + 0.5) * self.voxel_size)
        cloud.normals = o3d.utility.Vector3dVector(normals)
        return self._crop(cloud)

    def surface_points(self) -> NDArray[np.float64]:
        """(N, 3) [m] sub-voxel surface points."""
        return np.asarray(self.surface_cloud().points)

    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The marching-cubes mesh of the tsdf zero level, inside the bounds."""
        self._sync()
        try:
            mesh = self._volume.extract_triangle_mesh(weight_threshold=0.5).to_legacy()
        except RuntimeError:
            # open3d raises on a volume with no triangle to extract (no active block; or a few
            # zero crossings, as at 0.3 m voxels, that make no triangle) instead of returning an
            # empty mesh. An empty map is a result: it gets an empty mesh.
            return o3d.geometry.TriangleMesh()
        mesh.transform(self._T_world_grid)
        mesh = self._crop(mesh)
        mesh.compute_vertex_normals()
        return mesh

    @property
    def nbytes(self) -> int:
        """Memory of the volume and its dense mirror [B] (the peak while reading grids is :meth:`bytes_needed`)."""
        n = len(self._keys) * BLOCK**3
        return n * BYTES_PER_VOXEL

    # -- files ---------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write ``tsdf``, ``weight``, ``origin``, ``voxel_size``, ``truncation``, ``bounds``, ``frames`` (npz)."""
        tsdf, weight = self.tsdf, self.weight
        with open(path, "wb") as f:
            np.savez_compressed(
                f,
                tsdf=tsdf,
                weight=weight,
                origin=self.origin,
                voxel_size=np.float64(self.voxel_size),
                truncation=np.float64(self.truncation),
                bounds=np.asarray(self.bounds.to_list()),
                frames=np.int64(self.frames),
            )

    @classmethod
    def load(cls, path: str | Path, *, max_bytes: int | None = None) -> TsdfMap:
        """A map saved by :meth:`save`; it can go on integrating."""
        try:
            with np.load(path) as z:
                b = z["bounds"]
                m = cls(
                    Bounds(tuple(b[:3]), tuple(b[3:])),
                    float(z["voxel_size"]),
                    float(z["truncation"]),
                    max_bytes=max_bytes,
                )
                tsdf, weight = z["tsdf"].astype(np.float32), z["weight"].astype(np.float32)
                m.frames = int(z["frames"])
        except (OSError, KeyError, ValueError) as err:
            raise FusionError(f"{path} is not a saved TSDF map: {err}") from err
        if tsdf.shape != m.shape or weight.shape != m.shape:
            raise FusionError(f"{path}: grids of shape {tsdf.shape} don't match the bounds ({m.shape})")
        nx, ny, nz = m.shape
        full = np.zeros(m._padded, dtype=np.float32), np.zeros(m._padded, dtype=np.float32)
        full[0][:nx, :ny, :nz], full[1][:nx, :ny, :nz] = tsdf, weight
        m._mirror = _derived(*full)
        seen = ~m._block_view(m._mirror["unknown"]).all(axis=(1, 3, 5)).reshape(-1)
        if seen.any():
            buf, ok = m._volume.hashmap().activate(o3c.Tensor(m._keys[seen]))
            if not ok.numpy().all():
                raise InternalError(f"{path}: the map's blocks could not be allocated")
            m._write_blocks(buf.numpy().astype(np.int64), m._keys[seen].astype(np.int64))
        return m


def _sphere_in_view(centres: NDArray[np.float64], radius: float, i: Intrinsics) -> NDArray[np.bool_]:
    """Which spheres (centres (N, 3) in the camera frame [m]) reach within ``radius`` of the
    wedge the image's four sides bound (pixels −0.5 … size − 0.5)."""
    x, y, z = centres.T
    out = np.ones(len(centres), dtype=bool)
    for a, b, f, c, n in ((x, z, i.fx, i.cx, i.width), (y, z, i.fy, i.cy, i.height)):
        lo, hi = (-0.5 - c) / f, (n - 0.5 - c) / f  # the sides: a = lo·z and a = hi·z
        out &= (a - lo * b) / math.hypot(1.0, lo) >= -radius
        out &= (hi * b - a) / math.hypot(1.0, hi) >= -radius
    return out


class _RangeMax:
    """The farthest return [m] in any rectangle of pixels, to the next :data:`_TILE`: a sparse
    table over tiles (the max of 2^a × 2^b tiles at every tile), four look-ups per rectangle."""

    def __init__(self, depth: NDArray[np.float32]) -> None:
        h, w = depth.shape
        ny, nx = -(-h // _TILE), -(-w // _TILE)
        padded = np.zeros((ny * _TILE, nx * _TILE), dtype=np.float32)
        padded[:h, :w] = depth
        # Max over strided slices: numpy reduces small inner axes slowly (0.4 vs 1.8 ms at VGA).
        cols = padded[:, 0::_TILE].copy()
        for k in range(1, _TILE):
            np.maximum(cols, padded[:, k::_TILE], out=cols)
        tiles = cols[0::_TILE].copy()
        for k in range(1, _TILE):
            np.maximum(tiles, cols[k::_TILE], out=tiles)
        self.top = float(tiles.max())
        self.shape = (ny, nx)
        # Windows past the last tile keep what they cover; a query never reads one.
        rows = [tiles]
        for a in range(1, max(1, (ny - 1).bit_length()) + 1):
            step, row = 1 << (a - 1), rows[-1].copy()
            row[:-step] = np.maximum(row[:-step], rows[-1][step:])
            rows.append(row)
        table = []
        for row in rows:
            cols = [row]
            for b in range(1, max(1, (nx - 1).bit_length()) + 1):
                step, col = 1 << (b - 1), cols[-1].copy()
                col[:, :-step] = np.maximum(col[:, :-step], cols[-1][:, step:])
                cols.append(col)
            table.append(np.stack(cols))
        self._table = np.stack(table)  # (A, B, ny, nx)

    def query(
        self,
        x0: NDArray[np.float64],
        x1: NDArray[np.float64],
        y0: NDArray[np.float64],
        y1: NDArray[np.float64],
    ) -> NDArray[np.float32]:
        """Max over pixel rectangles [x0, x1] × [y0, y1] (N,) each, clipped to the image."""
        ny, nx = self.shape
        tx0 = np.clip(x0 // _TILE, 0, nx - 1).astype(np.int64)
        tx1 = np.clip(x1 // _TILE, 0, nx - 1).astype(np.int64)
        ty0 = np.clip(y0 // _TILE, 0, ny - 1).astype(np.int64)
        ty1 = np.clip(y1 // _TILE, 0, ny - 1).astype(np.int64)
        a = np.floor(np.log2(ty1 - ty0 + 1)).astype(np.int64)
        b = np.floor(np.log2(tx1 - tx0 + 1)).astype(np.int64)
        ya, xb = ty1 - (1 << a) + 1, tx1 - (1 << b) + 1
        t = self._table
        return np.maximum.reduce([t[a, b, ty0, tx0], t[a, b, ya, tx0], t[a, b, ty0, xb], t[a, b, ya, xb]])


def _derived(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> dict[str, NDArray[Any]]:
    """The mirror's arrays for grids (or blocks) ``tsdf`` and ``weight``: themselves, ``unknown``,
    ``solid``, ``band`` (:func:`_in_band`) and ``codes`` (:func:`_codes`)."""
    unknown = weight <= 0
    return {
        "tsdf": tsdf,
        "weight": weight,
        "unknown": unknown,
        "solid": ~unknown & (tsdf <= 0),
        "band": _in_band(tsdf, weight),
        "codes": _codes(tsdf, weight),
    }


def _codes(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> NDArray[np.int8]:
    """One byte per voxel: tsdf·:data:`CODE_SCALE` rounded, or :data:`CODE_UNSEEN`."""
    return np.where(weight > 0, np.rint(tsdf * CODE_SCALE), CODE_UNSEEN).astype(np.int8)


def _in_band(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> NDArray[np.bool_]:
    """Voxels a zero crossing may start or end at: observed, the distance within ±0.98."""
    return (weight > 0) & (tsdf < 0.98) & (tsdf >= -0.98)


def _zero_crossings(
    tsdf: NDArray[np.float32], band: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sub-voxel zero crossings (N, 3) [voxel index units] and unit normals (N, 3) between
    neighbours in the ``band`` (:func:`_in_band`; see :meth:`TsdfMap.surface_cloud`)."""
    t, ok = tsdf.reshape(-1), band.reshape(-1)
    band = np.flatnonzero(ok)  # the few voxels near a surface: the rest is never touched
    strides = np.cumprod((1, *tsdf.shape[:0:-1]))[::-1]  # C order: (ny·nz, nz, 1)
    points, normals = [], []
    for axis in range(3):
        i0 = band[(band // strides[axis]) % tsdf.shape[axis] < tsdf.shape[axis] - 1]
        i1 = i0 + strides[axis]
        f0, f1 = t[i0], t[i1]
        cross = ok[i1] & (f0 * f1 < 0)
        i0, i1 = i0[cross], i1[cross]
        r0, r1 = np.abs(f0[cross]).astype(np.float64), np.abs(f1[cross]).astype(np.float64)
        s = r0 / (r0 + r1)
        p = np.stack(np.unravel_index(i0, tsdf.shape), axis=1).astype(np.float64)
        p[:, axis] += s
        points.append(p)
        normals.append(
            (1 - s)[:, None] * _gradient(t, i0, tsdf.shape) + s[:, None] * _gradient(t, i1, tsdf.shape)
        )
    p, n = np.concatenate(points), np.concatenate(normals)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return p, np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _gradient(t: NDArray[np.float32], flat: NDArray[np.int64], shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Central differences of the flat tsdf ``t`` at flat voxel indices (N,) (one-sided at the grid's faces)."""
    ijk = np.unravel_index(flat, shape)
    strides = np.cumprod((1, *shape[:0:-1]))[::-1]
    g = np.empty((len(flat), 3))
    for axis in range(3):
        c = ijk[axis]
        lo = flat - strides[axis] * (c > 0)
        hi = flat + strides[axis] * (c < shape[axis] - 1)
        g[:, axis] = t[hi].astype(np.float64) - t[lo]
    return g
