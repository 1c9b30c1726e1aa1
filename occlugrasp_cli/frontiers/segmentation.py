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
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..mapping import FREE_TSDF, TsdfMap
from .geometry import OrientedBox, Plane, fit_box, front_face, project, table_basis, upright_box
from .grids import flat_strides, flat_view

__all__ = ["Occluder", "SplitOptions", "face_support", "free_fraction", "split_cluster"]

_NORMAL_NEIGHBOURS = 12  # nearest points a normal is fitted to (a local plane, not the whole piece)
_NORMAL_REACH = 1.5  # normals from points within this many connectivity tolerances
_FEW_POINTS = 8  # up to this many points a skeleton is all of them (a hull would not be cheaper)
_ABSORB_PASSES = 3  # passes joining small pieces: a speck may touch only other specks at first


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
    (``support``), whether it is a part of a split cluster (``split``), and whether that face's
    centre has a point of it within the support distance (``centred``)."""

    points: NDArray[np.float64]
    box: OrientedBox | None
    free: float
    support: float
    split: bool
    centred: bool = True

    def observed(self, min_face_support: float) -> bool:
        """Whether its face toward the camera is a seen surface: always for a whole cluster; for a
        part, at least ``min_face_support`` of the face on its points, its centre among them (a
        part that stays hollow — a board's edge and a few points of another board — can have
        half its face on points and the centre, the frontier the planner gets, in mid-air)."""
        return not self.split or (self.support >= min_face_support and self.centred)


def free_fraction(
    m: TsdfMap, free: NDArray[np.bool_] | None, box: OrientedBox, margin: float = 0.01, step: float = 0.02
) -> float:
    """Share of the box's inside (its faces moved ``margin`` [m] inward, sampled every ``step`` [m])
    that the map observed free; 0 for a box too thin to have an inside, or outside the map.

    ``free`` is the map's observed-free grid (``m.free``), or None to read the lattice points'
    weight and tsdf alone (the same test, without building the grid).
    """
    half = np.maximum(0.5 * box.extent - margin, 0.0)
    axes = [np.arange(-h, h + 1e-9, step) + (h % step) / 2 if h > step else np.zeros(1) for h in half]
    if all(len(a) == 1 for a in axes):
        return 0.0
    # The lattice along the box's axes, one world coordinate at a time, broadcast (n0, n1, n2):
    # no list of points, no reductions over a length-3 axis; in one buffer, in place (the same
    # operations in the same order as (centre + offset - origin) / voxel, floored).
    ax, origin, shape = box.axes, m.origin, m.shape
    buf = np.empty((len(axes[0]), len(axes[1]), len(axes[2])))
    valid: NDArray[np.bool_] | None = None
    index = []
    for c in range(3):
        np.add(
            axes[0][:, None, None] * ax[c, 0] + axes[1][None, :, None] * ax[c, 1],
            axes[2][None, None, :] * ax[c, 2],
            out=buf,
        )
        buf += box.centre[c]
        buf -= origin[c]
        buf /= m.voxel_size
        i = np.floor(buf, out=buf).astype(np.int64)
        ok = i.view(np.uint64) < shape[c]  # 0 <= i < shape[c] in one test: a negative i wraps around
        valid = ok if valid is None else np.logical_and(valid, ok, out=valid)
        index.append(i)
    assert valid is not None
    n = int(np.count_nonzero(valid))
    if n == 0:
        return 0.0
    weight, tsdf = m.weight, m.tsdf
    st = (
        flat_strides(weight)
        if free is None and n >= _FLAT_GATHER and weight.strides == tsdf.strides
        else None
    )
    if st is not None:
        # One flat index into both grids' memory: a gather by one index array, not by three.
        flat = index[0] * st[0]
        for c in (1, 2):
            index[c] *= st[c]
            flat += index[c]
        at_flat = flat.reshape(-1) if n == valid.size else flat[valid]
        seen = flat_view(weight, st)[at_flat] > 0
        seen &= flat_view(tsdf, st)[at_flat] > FREE_TSDF
        return float(np.count_nonzero(seen) / n)
    # A box inside the map: every lattice point, no masking.
    at = tuple(i.reshape(-1) for i in index) if n == valid.size else tuple(i[valid] for i in index)
    if free is not None:
        return float(np.count_nonzero(free[at]) / n)
    seen = weight[at] > 0
    seen &= tsdf[at] > FREE_TSDF
    return float(np.count_nonzero(seen) / n)


_FLAT_GATHER = 1000  # lattice points from which one flat index pays for its views (fewer: three indices)


def _face_weights(n: int) -> tuple[NDArray[np.float64], ...]:
    """The bilinear weights (n², 1) of the 4 corners at the centres of an n×n grid over a face."""
    s = (np.arange(n) + 0.5) / n
    a, b = (x.reshape(-1, 1) for x in np.meshgrid(s, s, indexing="ij"))
    return (1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b


_FACE_WEIGHTS = {5: _face_weights(5)}


def face_support(
    corners: NDArray[np.float64], trees: list[cKDTree], distance: float = 0.02, n: int = 5
) -> float:
    """Share of an n×n grid over a face (corners (4, 3) in order) with a point of ``trees`` within
    ``distance`` [m]: near 1 for a face on the object's seen surface, near 0 for one in mid-air."""
    w = _FACE_WEIGHTS.get(n) or _face_weights(n)
    c = corners
    pts = w[0] * c[0] + w[1] * c[1] + w[2] * c[2] + w[3] * c[3]
    near = np.zeros(len(pts), dtype=bool)
    rest = np.arange(len(pts))
    for tree in trees:
        d, _ = tree.query(pts[rest], distance_upper_bound=distance)
        near[rest] = np.isfinite(d)
        rest = np.flatnonzero(~near)  # only the points no tree had near yet
        if not len(rest):
            break
    return float(np.mean(near))


def _components(
    subset: NDArray[np.intp], pairs: NDArray[np.intp], n_points: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The connected pieces of the points ``subset`` (ascending indices) of a cloud of ``n_points``
    whose neighbour pairs (P, 2) are ``pairs``: per point of ``subset`` its piece's rank (largest
    first, ties in order of their lowest point), and the pieces' sizes in rank order."""
    if len(subset) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    # The graph of the subset alone, its nodes in point order, so that components are labelled in
    # the order of their lowest point, as on the whole cloud's graph; built as CSR directly.
    where = np.full(n_points, -1, dtype=np.intp)
    where[subset] = np.arange(len(subset))
    e = where[pairs]
    e = e[(e[:, 0] >= 0) & (e[:, 1] >= 0)]
    if len(e) > 1 and np.any(e[1:, 0] < e[:-1, 0]):
        e = e[np.argsort(e[:, 0], kind="stable")]
    indptr = np.zeros(len(subset) + 1, dtype=np.intp)
    np.cumsum(np.bincount(e[:, 0], minlength=len(subset)), out=indptr[1:])
    graph = csr_matrix((np.ones(len(e)), e[:, 1], indptr), shape=(len(subset), len(subset)))
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[comp], sizes[order]


def _normals(points: NDArray[np.float64], radius: float) -> NDArray[np.float64]:
    """Unit normals (N, 3) of points (N, 3) from their neighbours within ``radius`` (sign arbitrary)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=_NORMAL_NEIGHBOURS))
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
    dist = project(points[sub], n.T)  # (M, S), then in place: |p·n - seed·n| < threshold
    dist -= np.einsum("sk,sk->s", p, n)
    ok = np.abs(dist, out=dist) < options.plane_threshold
    along = project(normals[sub], n.T)
    ok &= np.abs(along, out=along) >= cos_tol
    best = int(np.argmax(np.count_nonzero(ok, axis=0)))
    inl = (np.abs(project(points - p[best], n[best])) < options.plane_threshold) & (
        np.abs(project(normals, n[best])) >= cos_tol
    )
    if inl.sum() >= 3:
        q = points[inl]
        centroid = q.mean(axis=0)
        normal = np.linalg.svd(q - centroid, full_matrices=False)[2][2]
        inl = (np.abs(project(points - centroid, normal)) < options.plane_threshold) & (
            np.abs(project(normals, normal)) >= cos_tol
        )
    return inl


def _pieces(
    points: NDArray[np.float64], pairs: NDArray[np.intp], options: SplitOptions, rng: np.random.Generator
) -> NDArray[np.intp]:
    """Over-segmentation of points (N, 3) with neighbour pairs (P, 2): a piece label per point (the
    connected pieces of the peeled planes, then the connected pieces of the rest)."""
    normals = _normals(points, _NORMAL_REACH * options.tolerance)
    labels = np.full(len(points), -1, dtype=np.intp)
    rest = np.arange(len(points))
    n = 0
    for _ in range(options.max_planes):
        if len(rest) < options.min_plane_points:
            break
        on = rest[_plane_inliers(points[rest], normals[rest], options, rng)]
        rank, sizes = _components(on, pairs, len(points))
        big = int(np.count_nonzero(sizes >= options.min_plane_points))  # the first ones: largest first
        if big == 0:
            break  # the best plane's inliers are scattered bits: no board or face left to peel
        labels[on[rank < big]] = n + rank[rank < big]
        n += big
        rest = np.flatnonzero(labels < 0)
    rank, _ = _components(rest, pairs, len(points))
    labels[rest] = n + rank
    return labels


def _skeleton(local: NDArray[np.float64]) -> NDArray[np.intp]:
    """Which points fix the upright box of points given in :func:`.geometry.table_basis` coordinates
    (N, 3): the vertices of their footprint's convex hull on the table and their lowest and highest
    points (indices, ascending); all of them for a few points or a degenerate footprint."""
    if len(local) <= _FEW_POINTS:
        return np.arange(len(local))
    try:
        hull = ConvexHull(local[:, :2]).vertices
    except (QhullError, ValueError):
        return np.arange(len(local))
    return np.unique(np.concatenate((hull, [local[:, 2].argmin(), local[:, 2].argmax()])))


def _absorb_small(labels: NDArray[np.intp], pairs: NDArray[np.intp], smallest: int) -> NDArray[np.intp]:
    """Labels with every piece of fewer than ``smallest`` points joined to the adjacent piece it
    touches most (edges and specks between boards, not objects); ``pairs`` (P, 2) are the adjacent
    point pairs."""
    labels = labels.copy()
    for _ in range(_ABSORB_PASSES):
        sizes = np.bincount(labels)
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        cross = a != b
        a, b = np.concatenate((a[cross], b[cross])), np.concatenate((b[cross], a[cross]))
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


# A box, the share of its inside observed free, the share of its face toward the camera on points.
_Verdict = tuple[OrientedBox | None, float, float]


class _Judge:
    """Rates boxes seen from ``camera``: how hollow (share of the inside observed free) and how
    observed (share of the face toward the camera on the part's points) each is."""

    def __init__(
        self, m: TsdfMap, free: NDArray[np.bool_] | None, camera: NDArray[np.float64], options: SplitOptions
    ) -> None:
        self.m, self.free, self.camera, self.options = m, free, camera, options

    def rate(self, box: OrientedBox | None, trees: list[cKDTree], merge: bool) -> _Verdict:
        if box is None:
            return None, 1.0, 0.0
        o = self.options
        hollow = free_fraction(self.m, self.free, box, o.free_margin, o.free_step)
        if hollow > o.max_free_fraction and merge:
            return box, hollow, 0.0  # a rejected merge: its support does not matter
        return box, hollow, face_support(front_face(box, self.camera)[2], trees, o.support_distance)

    def solid(self, verdict: _Verdict) -> bool:
        box, f, s = verdict
        return box is not None and f <= self.options.max_free_fraction and s >= self.options.min_face_support

    def centred(self, box: OrientedBox | None, trees: list[cKDTree]) -> bool:
        """Whether the centre of the box's face toward the camera has a point of ``trees`` near."""
        return box is not None and any(
            np.isfinite(
                t.query(front_face(box, self.camera)[0], distance_upper_bound=self.options.support_distance)[
                    0
                ]
            )
            for t in trees
        )


class _Parts:
    """The pieces of a cluster (N, 3) as they merge: their point indices, the KD-trees of the pieces
    each merged (the same points), and for upright boxes their skeletons in table coordinates."""

    def __init__(
        self, points: NDArray[np.float64], labels: NDArray[np.intp], table: Plane, box_method: str
    ) -> None:
        self.points, self.table, self.box_method = points, table, box_method
        self.upright = box_method == "upright"
        self.idx = {k: np.flatnonzero(labels == k) for k in range(int(labels.max(initial=-1)) + 1)}
        self.trees = {k: [cKDTree(points[v])] for k, v in self.idx.items()}
        if self.upright:
            # Boxes from the parts' skeletons (point indices) in table coordinates, projected once.
            self.basis = table_basis(table)
            self.local = project(points, self.basis)
            self.skeleton = {k: v[_skeleton(self.local[v])] for k, v in self.idx.items()}

    def _upright_box(self, u: NDArray[np.intp]) -> OrientedBox | None:
        """The upright box of the points ``u`` (indices) — of a skeleton, or two joined."""
        lu = self.local[u]
        hull: NDArray[np.float64] | None = None
        sk = np.arange(len(u))
        if len(u) > _FEW_POINTS:
            try:
                vertices = ConvexHull(lu[:, :2]).vertices
            except (QhullError, ValueError):
                pass
            else:
                # The skeleton's footprint hull is this one: give it, not computed again.
                hull = lu[vertices, :2]
                sk = np.unique(np.concatenate((vertices, [lu[:, 2].argmin(), lu[:, 2].argmax()])))
        if len(sk) < 4:
            return None
        return upright_box(lu[sk, :2], lu[sk, 2] + self.table.d, self.table, hull=hull, basis=self.basis)

    def merged_box(self, i: int, j: int) -> OrientedBox | None:
        """The box of pieces ``i`` and ``j`` together."""
        if self.upright:
            return self._upright_box(np.concatenate([self.skeleton[i], self.skeleton[j]]))
        return fit_box(self.points[np.concatenate([self.idx[i], self.idx[j]])], self.box_method, self.table)

    def own_box(self, k: int) -> OrientedBox | None:
        """The box of piece ``k`` as it was cut (needed only if it merges with nothing)."""
        if not self.upright:
            return fit_box(self.points[self.idx[k]], self.box_method, self.table)
        lk = self.local[self.skeleton[k]]  # the box of the skeleton's points, as fit_box gives it
        return (
            None
            if len(lk) < 4
            else upright_box(lk[:, :2], lk[:, 2] + self.table.d, self.table, basis=self.basis)
        )

    def merge(self, i: int, j: int) -> None:
        """Piece ``j`` joins piece ``i``."""
        self.idx[i] = np.concatenate([self.idx[i], self.idx.pop(j)])
        if self.upright:
            self.skeleton[i] = self.idx[i][_skeleton(self.local[self.idx[i]])]
            del self.skeleton[j]
        self.trees[i] = self.trees[i] + self.trees.pop(j)


def _adjacent(labels: NDArray[np.intp], pairs: NDArray[np.intp]) -> set[tuple[int, int]]:
    """The pairs (lo, hi) of pieces with some pair of their points within the tolerance."""
    a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
    cross = a != b
    lo, hi = np.minimum(a, b)[cross], np.maximum(a, b)[cross]
    span = int(labels.max(initial=-1)) + 1
    keys = np.unique(lo.astype(np.int64) * span + hi)  # the (lo, hi) pairs in lexicographic order
    return {(int(x), int(y)) for x, y in zip(keys // span, keys % span, strict=True)}


def _merge(parts: _Parts, judge: _Judge, adjacent: set[tuple[int, int]]) -> dict[int, _Verdict]:
    """Merges adjacent pieces greedily while some merged box is solid and observed, the least hollow
    first; the verdicts of the parts that merged."""
    verdict: dict[int, _Verdict] = {}
    merged: dict[tuple[int, int], _Verdict] = {}
    while True:
        for i, j in adjacent - merged.keys():
            merged[i, j] = judge.rate(parts.merged_box(i, j), parts.trees[i] + parts.trees[j], merge=True)
        good = [p for p in adjacent if judge.solid(merged[p])]
        if not good:
            return verdict
        i, j = min(good, key=lambda p: (merged[p][1], -merged[p][2]))
        parts.merge(i, j)
        verdict[i] = merged[i, j]
        verdict.pop(j, None)
        adjacent = {
            (min(i if x == j else x, i if y == j else y), max(i if x == j else x, i if y == j else y))
            for x, y in adjacent
        }
        adjacent = {p for p in adjacent if p[0] != p[1]}
        merged = {p: v for p, v in merged.items() if i not in p and j not in p}


def split_cluster(
    points: NDArray[np.float64],
    m: TsdfMap,
    free: NDArray[np.bool_] | None,
    table: Plane,
    camera: NDArray[np.float64],
    box_method: str,
    options: SplitOptions,
    rng: np.random.Generator,
) -> list[Occluder]:
    """The occluders of one cluster (N, 3) seen from ``camera`` (3,): the cluster itself when its box
    is solid and observed, else its parts (see the module), each with its box and the two shares.

    ``free`` is the map's observed-free voxel grid (``m.free``), or None to read the map's grids at
    the few points tested (the same answers, without building the grid). Parts with fewer than
    ``min_points`` points are left out; a part may still be hollow or unobserved when no merge
    makes it better (the caller decides what to keep).
    """
    judge = _Judge(m, free, camera, options)
    tree = cKDTree(points)
    whole = judge.rate(fit_box(points, box_method, table), [tree], merge=False)
    if judge.solid(whole):
        return [Occluder(points, *whole, split=False)]
    pairs = tree.query_pairs(options.tolerance, output_type="ndarray")
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]  # by first point: graphs are built as CSR
    labels = _absorb_small(_pieces(points, pairs, options, rng), pairs, options.min_plane_points)
    parts = _Parts(points, labels, table, box_method)
    verdict = _merge(parts, judge, _adjacent(labels, pairs))
    out = []
    for k, v in parts.idx.items():
        if len(v) < options.min_points:
            continue
        own = verdict[k] if k in verdict else judge.rate(parts.own_box(k), parts.trees[k], merge=False)
        box, hollow, support = own
        centred = judge.centred(box, parts.trees[k])
        out.append(Occluder(points[v], box, hollow, support, split=True, centred=centred))
    return out
