"""Geometry for Alg. 1: a RANSAC plane, oriented boxes (upright, minimal, PCA), box faces, frontiers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from occlugrasp_cli.choices import BOX_METHODS

__all__ = [
    "BOX_METHODS",
    "Frontier",
    "OrientedBox",
    "Plane",
    "fit_box",
    "fit_plane",
    "front_face",
    "project",
    "table_basis",
    "upright_box",
]


_X, _Y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
# The corners' signs along the box axes (8, 3), in OrientedBox.corners' order.
_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_CORNER_SIGNS.flags.writeable = False
_STANDING = 0.05  # [m] an upright box whose points start lower than this above the table stands on it


def project(points: NDArray[np.float64], vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    """``points @ vectors`` for points (N, 3) and vectors (3,) or (3, K), without BLAS.

    OpenBLAS runs these skinny products on all its threads; on a loaded machine the threads wait
    for cores and a 1500×3 by 3×128 product took 20 ms instead of 1 ms. numpy's own einsum loop
    (single-threaded; same sums as three broadcast terms) does not.
    """
    v = np.asarray(vectors, dtype=float)
    if v.ndim == 1:
        return points[:, 0] * v[0] + points[:, 1] * v[1] + points[:, 2] * v[2]
    return np.einsum("nk,km->nm", points, np.ascontiguousarray(v))


@dataclass(frozen=True)
class Plane:
    """The plane n·x + d = 0 with unit ``normal`` (3,) pointing up (away from the floor side) [m]."""

    normal: NDArray[np.float64]
    d: float
    inliers: int

    def height(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed height [m] of points (N, 3) above the plane."""
        return project(points, self.normal) + self.d

    def to_dict(self) -> dict[str, Any]:
        return {"normal": self.normal.tolist(), "d": self.d, "inliers": self.inliers}


@dataclass(frozen=True)
class OrientedBox:
    """A box: ``centre`` (3,) [m], ``axes`` (3, 3) with the box axes as columns, ``extent`` (3,) full sizes [m]."""

    centre: NDArray[np.float64]
    axes: NDArray[np.float64]
    extent: NDArray[np.float64]
    method: str

    def corners(self) -> NDArray[np.float64]:
        """The 8 corners (8, 3)."""
        return self.centre + (_CORNER_SIGNS * 0.5 * self.extent) @ self.axes.T

    def contains(self, points: NDArray[np.float64], margin: float = 0.0) -> NDArray[np.bool_]:
        """Whether points (N, 3) lie in the box grown by ``margin`` [m] on every side (N,)."""
        d = np.asarray(points, dtype=float) - self.centre
        half = 0.5 * self.extent + margin
        inside = np.abs(project(d, self.axes[:, 0])) <= half[0]
        for a in (1, 2):  # axis by axis: np.all over a length-3 axis is slow
            inside &= np.abs(project(d, self.axes[:, a])) <= half[a]
        return inside

    @property
    def volume(self) -> float:
        return float(np.prod(self.extent))

    def face(
        self, axis: int, sign: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(centre (3,), outward normal (3,), corners (4, 3) in order around it) of the face at
        ``sign`` (±1) along the box axis ``axis``."""
        u, v = [a for a in range(3) if a != axis]
        n = sign * self.axes[:, axis]
        c = self.centre + n * 0.5 * self.extent[axis]
        du = self.axes[:, u] * 0.5 * self.extent[u]
        dv = self.axes[:, v] * 0.5 * self.extent[v]
        corners = np.array([c - du - dv, c + du - dv, c + du + dv, c - du + dv])
        return c, n, corners

    def faces(self) -> list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
        """(centre (3,), outward normal (3,), corners (4, 3) in order around the face) for the 6 faces."""
        return [self.face(axis, sign) for axis in range(3) for sign in (-1.0, 1.0)]

    def to_dict(self) -> dict[str, Any]:
        return {
            "centre": self.centre.tolist(),
            "axes": self.axes.tolist(),
            "extent": self.extent.tolist(),
            "method": self.method,
            "corners": self.corners().tolist(),
        }


@dataclass(frozen=True)
class Frontier:
    """The face of an occluder's box toward the camera: ``corners`` (4, 3) around it, ``centre`` (3,),
    ``normal`` (3,) pointing toward the camera [m]."""

    corners: NDArray[np.float64]
    centre: NDArray[np.float64]
    normal: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        return {
            "corners": self.corners.tolist(),
            "centre": self.centre.tolist(),
            "normal": self.normal.tolist(),
        }


def front_face(
    box: OrientedBox, camera: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(centre (3,), outward normal (3,), corners (4, 3)) of the box face toward the camera (3,):
    the face whose axis is most aligned with the camera → box-centre ray, on the camera's side.

    The face of :meth:`OrientedBox.faces` (the first of equals, in its order), only that one built.
    """
    ray = box.centre - camera
    ray = ray / (np.linalg.norm(ray) or 1.0)
    best, pick = -np.inf, (0, -1.0)
    for axis in range(3):
        # -(n @ ray) for n = ±axis: the +1 face's exactly, the -1 face's its negation (exact too).
        d = float((1.0 * box.axes[:, axis]) @ ray)
        for sign, score in ((-1.0, d), (1.0, -d)):
            if score > best:
                best, pick = score, (axis, sign)
    return box.face(*pick)


def fit_plane(
    points: NDArray[np.float64],
    threshold: float,
    rng: np.random.Generator,
    *,
    up: NDArray[np.float64] | None = None,
    max_tilt_deg: float = 30.0,
    hypotheses: int = 400,
) -> Plane | None:
    """The plane with the most inliers (within ``threshold`` [m]) by RANSAC, refined by least squares.

    With ``up`` given, only planes tilted less than ``max_tilt_deg`` from horizontal count, and the
    normal is oriented toward ``up``. None when fewer than 3 points or no plane qualifies.
    """
    n_pts = len(points)
    if n_pts < 3:
        return None
    idx = rng.integers(0, n_pts, size=(hypotheses, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-9
    normals, a = normals[ok] / norm[ok, None], a[ok]
    if up is not None:
        flip = np.where(normals @ up < 0, -1.0, 1.0)
        normals = normals * flip[:, None]
        keep = normals @ up >= np.cos(np.radians(max_tilt_deg))
        normals, a = normals[keep], a[keep]
    if len(normals) == 0:
        return None
    d = -np.einsum("ij,ij->i", normals, a)
    # Score hypotheses in blocks to bound memory: |n·p + d| < threshold.
    scores = np.zeros(len(normals), dtype=np.int64)
    for s in range(0, len(normals), 64):
        dist = np.abs(project(points, normals[s : s + 64].T) + d[s : s + 64])
        scores[s : s + 64] = np.count_nonzero(dist < threshold, axis=0)
    best = int(np.argmax(scores))
    inl = points[np.abs(project(points, normals[best]) + d[best]) < threshold]
    if len(inl) < 3:
        return None
    centroid = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centroid, full_matrices=False)
    n = vt[2]
    ref = up if up is not None else normals[best]
    if n @ ref < 0:
        n = -n
    if up is not None and n @ up < np.cos(np.radians(max_tilt_deg)):
        # The refit leaned onto points of a wall the band cut through: keep the hypothesis' normal.
        n = normals[best]
    dd = -float(n @ centroid)
    count = int(np.count_nonzero(np.abs(project(points, n) + dd) < threshold))
    return Plane(n, dd, count)


def _min_area_rectangle(
    xy: NDArray[np.float64], hull: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """(centre (2,), angle [rad], size (2,)) of the smallest rectangle around 2-D points (rotating
    calipers); ``hull`` their convex hull's vertices (H, 2) in order, when already known."""
    if hull is None:
        try:
            hull = xy[ConvexHull(xy).vertices]
        except (QhullError, ValueError):
            hull = xy
    edges = np.concatenate([hull[1:], hull[:1]]) - hull  # each vertex to the next
    # Sorted (equal angles stay: they give equal areas, and the first smallest is the same angle).
    angles = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)
    angles.sort()
    if len(angles) == 0:
        angles = np.zeros(1)
    # Every caliper angle at once: the hull in each rectangle frame, (2, A, H): u = c·x + s·y and
    # v = (-s)·x + c·y, both coordinates in one product and one sum.
    c, s = np.cos(angles), np.sin(angles)
    frame = np.stack([np.stack([c, -s]), np.stack([s, c])])[:, :, :, None]  # (2, 2, A, 1)
    uv = frame[0] * hull[:, 0] + frame[1] * hull[:, 1]
    lo_all, hi_all = uv.min(axis=2), uv.max(axis=2)  # (2, A)
    k = int(np.argmin((hi_all[0] - lo_all[0]) * (hi_all[1] - lo_all[1])))
    t, lo, hi = float(angles[k]), lo_all[:, k], hi_all[:, k]
    R = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])  # world → rectangle frame
    centre = ((lo + hi) / 2) @ R
    return centre, float(t), hi - lo


def table_basis(table: Plane) -> NDArray[np.float64]:
    """(3, 3) with two axes along the table and its normal as columns: the frame of upright boxes."""
    n = table.normal
    e1 = _cross(n, _X)
    if np.linalg.norm(e1) < 1e-6:
        e1 = _cross(n, _Y)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, _cross(n, e1), n], axis=1)


def upright_box(
    xy: NDArray[np.float64],
    h: NDArray[np.float64],
    table: Plane,
    hull: NDArray[np.float64] | None = None,
    min_size: float = 0.005,
    basis: NDArray[np.float64] | None = None,
) -> OrientedBox:
    """The upright box (see :func:`fit_box`) of points given by their footprint ``xy`` (N, 2) on the
    first two axes of ``basis`` (:func:`table_basis`, computed when not given) and their heights
    ``h`` (N,) above the table [m]; ``hull`` the footprint's convex hull vertices (H, 2) in order,
    when already known."""
    basis = table_basis(table) if basis is None else basis
    e1, e2, n = basis[:, 0], basis[:, 1], basis[:, 2]
    centre2, t, size2 = _min_area_rectangle(xy, hull)
    top = float(h.max())
    bottom = max(0.0, float(h.min()))
    bottom = 0.0 if bottom < _STANDING else bottom  # standing on the table: reach down to it
    a1 = np.cos(t) * e1 + np.sin(t) * e2
    a2 = _cross(n, a1)
    axes = np.stack([a1, a2, n], axis=1)
    foot = centre2[0] * e1 + centre2[1] * e2
    base = foot - (foot @ n + table.d) * n  # on the table plane
    centre = base + n * (bottom + top) / 2
    extent = np.maximum(np.array([size2[0], size2[1], top - bottom]), min_size)
    return OrientedBox(centre, axes, extent, "upright")


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a × b of two 3-vectors, as np.cross computes it, without its per-call overhead."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def fit_box(
    points: NDArray[np.float64], method: str, table: Plane | None, min_size: float = 0.005
) -> OrientedBox | None:
    """An oriented box around a cluster (N, 3).

    ``upright``: the table normal is an axis, the footprint is the smallest rectangle around the
    points projected on the table, and the box reaches down to the table (objects stand on it) —
    the best on partial views, where only the faces toward the camera were seen. ``minimal``:
    open3d's smallest-volume box. ``pca``: open3d's principal-axes box.
    """
    if len(points) < 4:
        return None
    if method == "upright" and table is not None:
        basis = table_basis(table)
        xy = np.stack([project(points, basis[:, 0]), project(points, basis[:, 1])], axis=1)
        return upright_box(xy, table.height(points), table, min_size=min_size)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    try:
        obb = (
            cloud.get_minimal_oriented_bounding_box()
            if method == "minimal"
            else cloud.get_oriented_bounding_box()
        )
    except RuntimeError:
        return None
    R = np.asarray(obb.R).copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return OrientedBox(
        np.asarray(obb.center).copy(),
        R,
        np.maximum(np.asarray(obb.extent).copy(), min_size),
        "minimal" if method == "minimal" else "pca",
    )
