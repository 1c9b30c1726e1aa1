"""The clearance test of handle detection (step 4 of :mod:`.handles`), batched over shells: a free
ring around each shell's axis, and how far around the axis its own surface was seen.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..geometry import perpendicular_basis
from .handle_options import HandleOptions

__all__ = ["arc_coverage", "clearance", "knn"]

_WORKERS = -1  # threads of the k-d tree queries (-1: all cores)


def knn(
    tree: cKDTree, queries: NDArray[np.float64], k: int, radius: float
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """The ``k`` nearest points within ``radius`` of each query: distances (Q, k) (inf = none) and
    ids (Q, k) (-1 = none), nearest first."""
    d, i = tree.query(queries, k=k, distance_upper_bound=radius, workers=_WORKERS)
    d = d.reshape(len(queries), k)
    i = np.where(np.isfinite(d), i.reshape(len(queries), k), -1)
    return d, i


def clearance(
    points: NDArray[np.float64],
    tree: cKDTree,
    centre: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: NDArray[np.float64],
    extent: NDArray[np.float64],
    options: HandleOptions,
    min_arc: float,
) -> NDArray[np.bool_]:
    """The clearance test of each shell (:mod:`.handles`, step 4), batched: (C,) accepted; the
    shell's own surface must span ``min_arc`` [rad] around its axis."""
    C = len(centre)
    if C == 0:
        return np.zeros(0, dtype=bool)
    step, gap, limit = options.clearance_step, options.handle_gap, options.clearance_limit
    reach = math.hypot(limit + gap, float(extent.max()))
    # The nearest clearance_points points within reach of each shell centre. Where that many are
    # found, points farther than the last one are missing: a ring whose slab reaches past it
    # can't be judged and counts as blocked (such a crowd has no free ring anyway).
    K = options.clearance_points
    d, ids = knn(tree, centre, K, reach)
    complete_to = np.where(np.isfinite(d[:, -1]), d[:, -1], np.inf)  # (C,) exact below this distance
    valid = ids >= 0
    rel = points[np.where(valid, ids, 0)] - centre[:, None, :]  # (C, K, 3)
    along = (rel @ axis[:, :, None])[..., 0]
    dist = np.sqrt(np.maximum(np.einsum("ckd,ckd->ck", rel, rel) - along * along, 0.0))
    in_slab = valid & (np.abs(along) < extent[:, None])
    # Ring k: r_k = radius + k·step. With u = dist − radius, "inside" counts u ≤ k·step and "gap"
    # counts k·step < u < k·step + gap: both are read off one cumulative histogram per shell over
    # the edges {k·step} ∪ {k·step + gap}.
    n_steps = int(math.floor((limit - float(radius.min())) / step + 1e-9)) + 1
    ks = np.arange(n_steps) * step
    edges = np.unique(np.concatenate([ks, ks + gap]))
    u = dist - radius[:, None]
    b = np.searchsorted(edges, u[in_slab], side="left")  # u ≤ edges[j] ⇔ b ≤ j
    nb = len(edges) + 1
    seg = np.nonzero(in_slab)[0]
    hist = np.bincount(seg * nb + b, minlength=C * nb).reshape(C, nb)
    cum = np.cumsum(hist, axis=1)  # cum[:, j] = #(u ≤ edges[j])
    i_in = np.searchsorted(edges, ks - 1e-12)  # index of k·step in edges
    i_gap = np.searchsorted(edges, ks + gap - 1e-12)
    inside = cum[:, i_in]  # (C, n_steps)
    in_gap = cum[:, i_gap] - inside
    r_k = radius[:, None] + ks[None, :]
    allowed = r_k <= limit + 1e-9
    allowed &= np.hypot(r_k + gap, extent[:, None]) <= complete_to[:, None]
    good = (in_gap < options.clearance_max_gap) & (inside > options.clearance_min_inside) & allowed
    passed: NDArray[np.bool_] = np.any(good, axis=1)
    # A quarter-cylinder of radius ~ the truncation is what a TSDF makes of a box edge whose faces
    # weren't seen (a silhouette edge): only the arc tells it from a cylinder, and it spans ≤ 90°.
    # The arc is never negative: measured only where it decides, for the shells with a free ring.
    if min_arc > 0 and passed.any():
        p = np.flatnonzero(passed)
        arc = arc_coverage(rel[p], along[p], dist[p], axis[p], radius[p], in_slab[p], 0.5 * gap)
        passed[p] = arc >= min_arc
    return passed


def arc_coverage(
    rel: NDArray[np.float64],
    along: NDArray[np.float64],
    dist: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: NDArray[np.float64],
    in_slab: NDArray[np.bool_],
    band: float,
) -> NDArray[np.float64]:
    """How far around each shell's axis its own surface was observed [rad] (C,): 2π minus the
    widest angular gap between the slab's points within ``band`` of the fitted radius."""
    C = len(radius)
    own = in_slab & (np.abs(dist - radius[:, None]) < band)
    u, v = perpendicular_basis(axis)
    perp = rel - along[..., None] * axis[:, None, :]
    ang = np.arctan2(np.einsum("ckd,cd->ck", perp, v), np.einsum("ckd,cd->ck", perp, u))
    ang = np.sort(np.where(own, ang, np.inf), axis=1)
    n = own.sum(axis=1)
    gaps = np.diff(np.where(np.isfinite(ang), ang, 0.0), axis=1)
    gaps[np.arange(gaps.shape[1])[None, :] >= (n - 1)[:, None]] = 0.0  # pairs past the last point
    rows = np.arange(C)
    last = ang[rows, np.maximum(n - 1, 0)]
    wrap = ang[:, 0] + 2 * math.pi - last
    widest = np.maximum(gaps.max(axis=1, initial=0.0), np.where(n > 0, wrap, 2 * math.pi))
    return np.where(n >= 2, 2 * math.pi - widest, 0.0)
