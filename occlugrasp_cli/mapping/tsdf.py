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
import zipfile
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import open3d as o3d
import open3d.core as o3c
from numpy.typing import ArrayLike, NDArray

from .. import checks
from ..errors import FusionError, InternalError
from ..transforms import invert
from .bounds import MAX_BOUNDS_SPAN, Bounds
from .frustum import blocks_in_view
from .surface import in_band, zero_crossings

if TYPE_CHECKING:
    from ..session import DepthFrame, Intrinsics

__all__ = [
    "BLOCK",
    "BYTES_PER_VOXEL",
    "FREE_TSDF",
    "MAX_BOUNDS_SPAN",
    "MAX_MAP_BYTES",
    "PEAK_BYTES_PER_VOXEL",
    "TRUNCATION_VOXELS",
    "Bounds",
    "TsdfMap",
    "check_map",
    "map_bytes_limit",
]

FREE_TSDF = 0.5
BLOCK = 8  # voxels a side of one block
# The blocks' tsdf and weight (float32, all reserved) and the dense mirror of both.
BYTES_PER_VOXEL = 16
# Peak while reading the grids: the above, the copies handed out and the previous ones a reader
# still holds; loading adds the file's arrays.
PEAK_BYTES_PER_VOXEL = 36
_DEPTH_MAX = 1e4  # [m] no return is dropped for its range here (the session's reader does that)
CODE_UNSEEN = -128  # codes(): a voxel never observed
CODE_SCALE = 100  # codes(): steps per unit of normalized tsdf
_OWN_REFS = 2  # sys.getrefcount of a mirror array that no view refers to (its dict, the call)
MAX_MAP_BYTES = 1 << 30  # refuse maps whose peak memory exceeds 1 GiB unless asked
TRUNCATION_VOXELS = 4.0  # default truncation [voxels]: a band a few voxels wide around each surface


def map_bytes_limit() -> int:
    """The map memory limit in force [B]: ``OCCLUGRASP_MAX_MAP_GIB`` GiB, else :data:`MAX_MAP_BYTES`."""
    from ..limits import MAP_GIB

    return int(MAP_GIB.value * 2**30)


def check_map(
    bounds: Bounds, voxel_size: float, truncation: float | None = None, *, max_bytes: int | None = None
) -> float:
    """Refuse what :class:`TsdfMap` would refuse, allocating nothing; the truncation in force [m].

    ``voxel_size`` and ``truncation`` [m] (default :data:`TRUNCATION_VOXELS` voxels); ``max_bytes``
    the memory limit [B] (default: the one in force, :func:`map_bytes_limit`).

    Raises:
        FusionError: a voxel size or truncation that is not a positive length, a truncation
            shorter than a voxel, or a map whose peak memory (:meth:`TsdfMap.bytes_needed`)
            exceeds ``max_bytes``.
    """
    max_bytes = map_bytes_limit() if max_bytes is None else max_bytes
    voxel = checks.number(voxel_size, "voxel size", FusionError, gt=0, unit="m")
    truncation = TRUNCATION_VOXELS * voxel if truncation is None else truncation
    truncation = checks.number(truncation, "truncation", FusionError, gt=0, unit="m")
    if truncation < voxel:
        raise FusionError(
            f"truncation {truncation} m is shorter than a voxel ({voxel} m); use at least one voxel"
        )
    need = TsdfMap.bytes_needed(bounds, voxel)
    if need > max_bytes:
        nx, ny, nz = TsdfMap.grid_shape(bounds, voxel)
        raise FusionError(
            f"the map would need {need / 2**30:.2f} GiB ({nx}×{ny}×{nz} voxels of {voxel * 1000:.3g} mm); "
            f"the limit is {max_bytes / 2**30:.2f} GiB: use a larger --voxel-size or smaller --bounds, "
            "or raise the limit with OCCLUGRASP_MAX_MAP_GIB=N"
        )
    return truncation


class TsdfMap:
    """A TSDF over ``bounds`` with cubic voxels of ``voxel_size`` [m] and ``truncation`` [m].

    Build it incrementally with :meth:`integrate`; read the voxel grids (x, y, z) with
    :attr:`tsdf`, :attr:`weight` and the class masks. ``max_bytes`` guards memory: a map that
    would need more is refused before anything is allocated (:func:`check_map` says so without a map).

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
        self.truncation = check_map(bounds, voxel_size, truncation, max_bytes=max_bytes)
        self.bounds = bounds
        self.voxel_size = float(voxel_size)
        self.shape = self.grid_shape(bounds, self.voxel_size)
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
            (o3c.SizeVector([1]), o3c.SizeVector([1])),  # one channel each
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
            _tensor(self._keys[view]),
            o3d.t.geometry.Image(o3c.Tensor.from_numpy(depth)),  # shares the array: no copy
            _tensor(K),
            _tensor(T_camera_grid),
            1.0,
            _DEPTH_MAX,
            self.truncation / self.voxel_size,
        )
        self._dirty |= view

    def _in_view(
        self, depth: NDArray[np.float32], intrinsics: Intrinsics, T_camera_grid: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Which blocks a frame can update (:func:`.frustum.blocks_in_view`)."""
        return blocks_in_view(
            depth,
            intrinsics,
            T_camera_grid,
            self._key_centres,
            self._corner_offsets,
            self._radius,
            self.truncation,
        )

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
        buf, found = self._volume.hashmap().find(_tensor(self._keys[flat]))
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

    def _box(self) -> o3d.geometry.AxisAlignedBoundingBox:
        return o3d.geometry.AxisAlignedBoundingBox(np.asarray(self.bounds.lo), np.asarray(self.bounds.hi))

    def surface_cloud(self) -> o3d.geometry.PointCloud:
        """Zero crossings of the tsdf, interpolated between voxels, with normals, inside the bounds.

        Between two observed neighbours (along x, y or z) whose distances lie within ±0.98 and
        differ in sign; the normal is the tsdf's central-difference gradient (toward free space),
        interpolated the same way.
        """
        points, normals = self._crossings(normals=True)
        cloud = o3d.geometry.PointCloud()
        cloud.points = o3d.utility.Vector3dVector(points)
        cloud.normals = o3d.utility.Vector3dVector(normals)
        return cloud

    def surface_points(self) -> NDArray[np.float64]:
        """(N, 3) [m] sub-voxel surface points: :meth:`surface_cloud`'s, without its normals (half the work)."""
        return self._crossings(normals=False)[0]

    def _crossings(self, normals: bool) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The zero crossings inside the bounds (inclusive, as open3d's crop): points (N, 3) [m] and,
        with ``normals``, their unit normals (N, 3) (else an empty array)."""
        self._sync()
        # On the padded mirror: its extra voxels are unseen.
        ijk, n = zero_crossings(self._mirror["tsdf"], self._mirror["band"], normals=normals)
        p = self.origin + (ijk + 0.5) * self.voxel_size
        inside = np.all((p >= np.asarray(self.bounds.lo)) & (p <= np.asarray(self.bounds.hi)), axis=1)
        return p[inside], (n[inside] if n is not None else np.empty((0, 3)))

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
        mesh = mesh.crop(self._box())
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
        arrays = {
            "tsdf": self.tsdf,
            "weight": self.weight,
            "origin": self.origin,
            "voxel_size": np.float64(self.voxel_size),
            "truncation": np.float64(self.truncation),
            "bounds": np.asarray(self.bounds.to_list()),
            "frames": np.int64(self.frames),
        }
        with open(path, "wb") as f:
            _savez(f, arrays)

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
            buf, ok = m._volume.hashmap().activate(_tensor(m._keys[seen]))
            if not ok.numpy().all():
                raise InternalError(f"{path}: the map's blocks could not be allocated")
            m._write_blocks(buf.numpy().astype(np.int64), m._keys[seen].astype(np.int64))
        return m


_NPZ_LEVEL = 1  # zlib level of tsdf.npz: 3x faster to write than numpy's default (6), 1.3x larger


def _savez(f: IO[bytes], arrays: dict[str, Any]) -> None:
    """What ``np.savez_compressed`` writes (read back by ``np.load``), at zlib level :data:`_NPZ_LEVEL`."""
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=_NPZ_LEVEL) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def _tensor(array: NDArray[Any]) -> o3c.Tensor:
    """A copy of ``array`` as an open3d tensor of its dtype, on the CPU."""
    # open3d's stubs make dtype and device required; at run time they default to the array's.
    return o3c.Tensor(array)  # type: ignore[call-overload]


def _derived(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> dict[str, NDArray[Any]]:
    """The mirror's arrays for grids (or blocks) ``tsdf`` and ``weight``: themselves, ``unknown``,
    ``solid``, ``band`` (:func:`.surface.in_band`) and ``codes`` (:func:`_codes`)."""
    unknown = weight <= 0
    return {
        "tsdf": tsdf,
        "weight": weight,
        "unknown": unknown,
        "solid": ~unknown & (tsdf <= 0),
        "band": in_band(tsdf, weight),
        "codes": _codes(tsdf, weight),
    }


def _codes(tsdf: NDArray[np.float32], weight: NDArray[np.float32]) -> NDArray[np.int8]:
    """One byte per voxel: tsdf·:data:`CODE_SCALE` rounded, or :data:`CODE_UNSEEN`."""
    return np.where(weight > 0, np.rint(tsdf * CODE_SCALE), CODE_UNSEEN).astype(np.int8)
