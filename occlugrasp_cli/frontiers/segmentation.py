"""Occluders from clusters: a cluster that its box does not model is split into parts that it does.

A Euclidean cluster is taken as one occluder when its box models it: the box is **solid** (its
inside holds little observed free space, as for an object seen from one side, whose inside the
camera cannot see) and its face toward the camera is **observed** (surface points of the cluster
lie on most of that face). A shelf holding an object, two boxes side by side or an open box's rims
make one cluster whose box the camera sees into, with its front face in the open front, in mid-air.

Such a cluster is over-segmented — planes peeled off by RANSAC (inliers near the plane *and*
with normals along it, so that the tops of three walls are not one horizontal plane), each plane
split into its connected pieces, then the rest into its connected pieces — and the pieces are
merged back greedily: of the adjacent pairs whose merged box is solid and observed, the least
hollow first. A box's front and top merge back into the box; a board and the object on it, or the
two sides of a shelf, do not. Only the table frame's upright box needs every point's footprint,
so parts carry a *skeleton* (their footprint hull's vertices and their lowest and highest points)
that gives the same upright box as all their points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..mapping import TsdfMap
from .geometry import OrientedBox, Plane, fit_box, front_face

__all__ = ["Occluder", "SplitOptions", "face_support", "free_fraction", "split_cluster"]


@dataclass(frozen=True)
class SplitOptions:
    """How clusters become occluders (lengths [m]); ``FrontierOptions`` validates its copies.

    ``max_free_fraction`` the largest share of observed-free voxels inside a solid box (sampled
    every ``free_step``, ``free_margin`` inside its faces, whose own truncation band is not free);
    ``min_face_support`` the least share of the face toward the camera with a point of the part
    within ``support_distance``; ``plane_threshold`` and ``normal_tolerance_deg`` the inlier tests
    of the peeled planes, of at least ``min_plane_points`` points, at most ``max_planes`` per cluster;
    ``tolerance`` the connectivity of pieces; ``min_points`` the fewest points of a part.
    """

    max_free_fraction: float = 0.25
    min_face_support: float = 0.5
    support_distance: float = 0.02
    free_margin: float = 0.01
    free_step: float = 0.02
    plane_threshold: float = 0.01
    normal_tolerance_deg: float = 25.0
    min_plane_points: int = 30
    max_planes: int = 12
    tolerance: float = 0.02
    min_points: int = 20


@dataclass(frozen=True)
class Occluder:
    """One occluder: its ``points`` (K, 3) [m], its ``box`` (None when none fits), the share of its
    box's inside observed free (``free``) and of its face toward the camera on its points
    (``support``), and whether it is a part of a split cluster (``split``)."""

    points: NDArray[np.float64]
    box: OrientedBox | None
    free: float
    support: float
    split: bool


def free_fraction(
    m: TsdfMap, free: NDArray[np.bool_], box: OrientedBox, margin: float = 0.01, step: float = 0.02
) -> float:
    """Share of the box's inside (its faces moved ``margin`` [m] inward, sampled every ``step`` [m])
    that the map observed free; 0 for a box too thin to have an inside, or outside the map."""
    half = np.maximum(0.5 * box.extent - margin, 0.0)
    axes = [np.arange(-h, h + 1e-9, step) + (h % step) / 2 if h > step else np.zeros(1) for h in half]
    if all(len(a) == 1 for a in axes):
        return 0.0
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ijk = m.world_to_index(box.centre + grid @ box.axes.T)
    ijk = ijk[m.in_map(ijk)]
    if len(ijk) == 0:
        return 0.0
    return float(np.mean(free[ijk[:, 0], ijk[:, 1], ijk[:, 2]]))


def face_support(
    corners: NDArray[np.float64], trees: list[cKDTree], distance: float = 0.02, n: int = 5
) -> float:
    """Share of an n×n grid over a face (corners (4, 3) in order) with a point of ``trees`` within
    ``distance`` [m]: near 1 for a face on the object's seen surface, near 0 for one in mid-air."""
    s = (np.arange(n) + 0.5) / n
    a, b = (x.reshape(-1, 1) for x in np.meshgrid(s, s, indexing="ij"))
    c = corners
    pts = (1 - a) * (1 - b) * c[0] + a * (1 - b) * c[1] + a * b * c[2] + (1 - a) * b * c[3]
    near = np.zeros(len(pts), dtype=bool)
    for tree in trees:
        d, _ = tree.query(pts, distance_upper_bound=distance)
        near |= np.isfinite(d)
    return float(np.mean(near))


def _components(subset: NDArray[np.intp], pairs: NDArray[np.intp], n_points: int) -> list[NDArray[np.intp]]:
    """The connected pieces (point indices) of the points ``subset`` of a cloud of ``n_points``
    whose neighbour pairs (P, 2) are ``pairs``, largest first."""
    if len(subset) == 0:
        return []
    inside = np.zeros(n_points, dtype=bool)
    inside[subset] = True
    e = pairs[inside[pairs[:, 0]] & inside[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_points, n_points))
    _, comp = connected_components(graph, directed=False)
    comp = comp[subset]
    order = np.argsort(comp, kind="stable")
    cuts = np.flatnonzero(np.diff(comp[order])) + 1
    pieces = np.split(subset[order], cuts)
    return sorted(pieces, key=len, reverse=True)


def _normals(points: NDArray[np.float64], radius: float) -> NDArray[np.float64]:
    """Unit normals (N, 3) of points (N, 3) from their neighbours within ``radius`` (sign arbitrary)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=12))
    return np.asarray(cloud.normals)


def _plane_inliers(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    options: SplitOptions,
    rng: np.random.Generator,
    hypotheses: int = 128,
    score_points: int = 1500,
) -> NDArray[np.bool_]:
    """Inliers (N,) of the best plane by RANSAC on (point, normal) seeds: near the plane and with
    their normal along its normal. Refined once by least squares."""
    cos_tol = np.cos(np.radians(options.normal_tolerance_deg))
    seeds = rng.choice(len(points), size=min(hypotheses, len(points)), replace=False)
    n, p = normals[seeds], points[seeds]
    # Scored on a subsample: the counts only rank the hypotheses.
    sub = rng.choice(len(points), size=min(score_points, len(points)), replace=False)
    dist = np.abs(points[sub] @ n.T - np.einsum("sk,sk->s", p, n))  # (M, S)
    ok = (dist < options.plane_threshold) & (np.abs(normals[sub] @ n.T) >= cos_tol)
    best = int(np.argmax(ok.sum(axis=0)))
    inl = (np.abs((points - p[best]) @ n[best]) < options.plane_threshold) & (
        np.abs(normals @ n[best]) >= cos_tol
    )
    if inl.sum() >= 3:
        q = points[inl]
        centroid = q.mean(axis=0)
        normal = np.linalg.svd(q - centroid, full_matrices=False)[2][2]
        inl = (np.abs((points - centroid) @ normal) < options.plane_threshold) & (
            np.abs(normals @ normal) >= cos_tol
        )
    return inl


def _pieces(
    points: NDArray[np.float64], pairs: NDArray[np.intp], options: SplitOptions, rng: np.random.Generator
) -> NDArray[np.intp]:
    """Over-segmentation of points (N, 3) with neighbour pairs (P, 2): a piece label per point (the
    connected pieces of the peeled planes, then the connected pieces of the rest)."""
    normals = _normals(points, 1.5 * options.tolerance)
    labels = np.full(len(points), -1, dtype=np.intp)
    rest = np.arange(len(points))
    n = 0
    for _ in range(options.max_planes):
        if len(rest) < options.min_plane_points:
            break
        on = rest[_plane_inliers(points[rest], normals[rest], options, rng)]
        took = False
        for comp in _components(on, pairs, len(points)):
            if len(comp) < options.min_plane_points:
                break  # largest first
            labels[comp] = n
            n += 1
            took = True
        if not took:
            break  # the best plane's inliers are scattered bits: no board or face left to peel
        rest = np.flatnonzero(labels < 0)
    for comp in _components(rest, pairs, len(points)):
        labels[comp] = n
        n += 1
    return labels


def _skeleton(points: NDArray[np.float64], basis: NDArray[np.float64]) -> NDArray[np.float64]:
    """The points (K, 3) that fix the upright box of points (N, 3): the vertices of their footprint's
    convex hull on the table and their lowest and highest points. ``basis`` (3, 3) has two axes
    along the table and its normal as columns."""
    if len(points) <= 8:
        return points
    local = points @ basis
    try:
        hull = ConvexHull(local[:, :2]).vertices
    except (QhullError, ValueError):
        return points
    return points[np.unique(np.r_[hull, np.argmin(local[:, 2]), np.argmax(local[:, 2])])]


def _absorb_small(labels: NDArray[np.intp], pairs: NDArray[np.intp], smallest: int) -> NDArray[np.intp]:
    """Labels with every piece of fewer than ``smallest`` points joined to the adjacent piece it
    touches most (edges and specks between boards, not objects); ``pairs`` (P, 2) are the adjacent
    point pairs."""
    labels = labels.copy()
    for _ in range(3):  # a speck may touch only other specks at first
        sizes = np.bincount(labels)
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        cross = a != b
        a, b = np.r_[a[cross], b[cross]], np.r_[b[cross], a[cross]]
        small = sizes[a] < smallest
        if not small.any():
            break
        target: dict[int, int] = {}
        for x in np.unique(a[small]):
            nb = b[a == x]
            nb = nb[sizes[nb] >= sizes[x]]
            if len(nb):
                target[int(x)] = int(np.bincount(nb).argmax())
        if not target:
            break
        for x, y in target.items():
            labels[labels == x] = y
    _, labels = np.unique(labels, return_inverse=True)
    return labels.astype(np.intp)


def split_cluster(
    points: NDArray[np.float64],
    m: TsdfMap,
    free: NDArray[np.bool_],
    table: Plane,
    camera: NDArray[np.float64],
    box_method: str,
    options: SplitOptions,
    rng: np.random.Generator,
) -> list[Occluder]:
    """The occluders of one cluster (N, 3) seen from ``camera`` (3,): the cluster itself when its box
    is solid and observed, else its parts (see the module), each with its box and the two shares.

    ``free`` is the map's observed-free voxel grid (``m.free``). Parts with fewer than
    ``min_points`` points are left out; a part may still be hollow or unobserved when no merge
    makes it better (the caller decides what to keep).
    """
    upright = box_method == "upright"
    n = table.normal
    e1 = np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(n, e1), n], axis=1)

    def judge(pts: NDArray[np.float64], trees: list[cKDTree]) -> tuple[OrientedBox | None, float, float]:
        box = fit_box(pts, box_method, table)
        if box is None:
            return None, 1.0, 0.0
        hollow = free_fraction(m, free, box, options.free_margin, options.free_step)
        if hollow > options.max_free_fraction and len(trees) > 1:
            return box, hollow, 0.0  # a rejected merge: its support does not matter
        return box, hollow, face_support(front_face(box, camera)[2], trees, options.support_distance)

    def solid(verdict: tuple[OrientedBox | None, float, float]) -> bool:
        box, f, s = verdict
        return box is not None and f <= options.max_free_fraction and s >= options.min_face_support

    whole = judge(points, [cKDTree(points)])
    if solid(whole):
        return [Occluder(points, *whole, split=False)]
    pairs = cKDTree(points).query_pairs(options.tolerance, output_type="ndarray")
    labels = _absorb_small(_pieces(points, pairs, options, rng), pairs, options.min_plane_points)
    idx = {k: np.flatnonzero(labels == k) for k in range(int(labels.max(initial=-1)) + 1)}
    trees = {k: cKDTree(points[v]) for k, v in idx.items()}
    shape = {k: _skeleton(points[v], basis) if upright else points[v] for k, v in idx.items()}
    verdict = {k: judge(shape[k], [trees[k]]) for k in idx}
    # Adjacent pieces: some pair of their points within the tolerance.
    a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
    lo, hi = np.minimum(a, b)[a != b], np.maximum(a, b)[a != b]
    adjacent = {(int(x), int(y)) for x, y in np.unique(np.stack([lo, hi], axis=1), axis=0)}
    merged: dict[tuple[int, int], tuple[OrientedBox | None, float, float]] = {}
    while True:
        for i, j in adjacent - merged.keys():
            both = np.concatenate([shape[i], shape[j]])
            merged[i, j] = judge(_skeleton(both, basis) if upright else both, [trees[i], trees[j]])
        good = [p for p in adjacent if solid(merged[p])]
        if not good:
            break
        i, j = min(good, key=lambda p: (merged[p][1], -merged[p][2]))
        idx[i] = np.concatenate([idx[i], idx.pop(j)])
        shape[i] = _skeleton(points[idx[i]], basis) if upright else points[idx[i]]
        trees[i] = cKDTree(points[idx[i]])
        verdict[i] = merged[i, j]
        del trees[j], shape[j], verdict[j]
        adjacent = {
            (min(i if x == j else x, i if y == j else y), max(i if x == j else x, i if y == j else y))
            for x, y in adjacent
        }
        adjacent = {p for p in adjacent if p[0] != p[1]}
        merged = {p: v for p, v in merged.items() if i not in p and j not in p}
    return [
        Occluder(points[v], *verdict[k], split=True) for k, v in idx.items() if len(v) >= options.min_points
    ]
