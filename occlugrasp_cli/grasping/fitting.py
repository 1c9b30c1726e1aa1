"""Shells fitted to neighbourhoods (steps 2 and 3 of :mod:`.handles`): Taubin quadrics, their
principal curvatures and cylinder axes, then circles across the axes, each batched over the S
neighbourhoods (numpy, no Python loop over them). Point sets are padded to a common size K; a
weight 0 marks padding.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..geometry import perpendicular_basis, unit
from .handle_options import HandleOptions

__all__ = [
    "CircleFits",
    "QuadricFits",
    "circle_fits",
    "curvature_axes",
    "fit_circles",
    "fit_quadrics",
    "taubin_quadrics",
]


_BLOCK = 1024  # samples fitted at a time, at most
_WORKERS = min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


class QuadricFits(NamedTuple):
    """Step 2's output, per sample: the neighbourhood ``X`` (S, K, 3) [m], its weights ``w`` (S, K)
    (0 = padding), ``valid`` (S, K), ``centroid`` (S, 3), the cylinder ``axis`` (S, 3) and which
    samples ``passed`` the curvature test (S,)."""

    X: NDArray[np.float64]
    w: NDArray[np.float64]
    valid: NDArray[np.bool_]
    centroid: NDArray[np.float64]
    axis: NDArray[np.float64]
    passed: NDArray[np.bool_]


class CircleFits(NamedTuple):
    """Step 3's output, per sample that passed step 2 (S'): the shell's ``centre`` (S', 3) on its
    ``axis`` (S', 3), ``radius`` (S',) and ``extent`` (S',) [m], its outward ``normal`` (S', 3),
    and which fits are ``good`` (S',)."""

    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: NDArray[np.float64]
    extent: NDArray[np.float64]
    normal: NDArray[np.float64]
    good: NDArray[np.bool_]


def fit_quadrics(P: NDArray[np.float64], nb: NDArray[np.intp], opt: HandleOptions) -> QuadricFits:
    """Step 2 of :mod:`.handles`: Taubin quadrics → median curvature, normal, axis; the curvature radius test."""
    valid = nb >= 0
    X = P[np.where(valid, nb, 0)]  # (S, K, 3)
    w = valid.astype(float)
    n_pts = w.sum(axis=1)
    centroid = (w[:, None, :] @ X)[:, 0] / n_pts[:, None]
    h = opt.neighbourhood_radius
    Q = min(opt.curvature_points, nb.shape[1])
    kap_scaled = np.empty(len(nb))
    axis = np.empty((len(nb), 3))
    ok = np.empty(len(nb), dtype=bool)

    def fit_block(blk: slice) -> None:
        Y = (X[blk] - centroid[blk, None, :]) / h
        Y[~valid[blk]] = 0.0
        coef = taubin_quadrics(Y, w[blk])
        kap_scaled[blk], _, axis[blk], ok[blk] = curvature_axes(coef, Y[:, :Q], valid[blk, :Q])

    # Blocks of samples: the (B, 9, K) arrays stay in cache, and numpy's batched linear algebra
    # releases the GIL, so the blocks run on all cores. Each block writes its own rows.
    n_blocks = max(_WORKERS * -(-len(nb) // (_WORKERS * _BLOCK)), 1)  # a multiple of the workers
    size = max(-(-len(nb) // n_blocks), 1)  # no sample: no block
    blocks = [slice(b, b + size) for b in range(0, len(nb), size)]
    if len(blocks) > 1 and _WORKERS > 1:
        with ThreadPoolExecutor(_WORKERS) as pool:
            list(pool.map(fit_block, blocks))
    else:
        for b in blocks:
            fit_block(b)
    with np.errstate(divide="ignore"):
        curv_radius = h / kap_scaled  # 1 / |κ| in world units (κ scales with 1 / h)
    lo = opt.target_radius - 2 * opt.radius_error
    hi = opt.target_radius + 2 * opt.radius_error
    passed = ok & (curv_radius >= lo) & (curv_radius <= hi)
    return QuadricFits(X=X, w=w, valid=valid, centroid=centroid, axis=axis, passed=passed)


def fit_circles(
    fit: QuadricFits, nb: NDArray[np.intp], Nrm: NDArray[np.float64] | None, opt: HandleOptions
) -> CircleFits:
    """Step 3 of :mod:`.handles`: circles in the plane normal to the axis; the radius, RMS, convexity and normal tests."""
    sel = np.flatnonzero(fit.passed)
    ax = fit.axis[sel]
    u, v = perpendicular_basis(ax)
    X = fit.X[sel]
    rel = X - fit.centroid[sel, None, :]
    ws = fit.w[sel]
    P2 = rel @ np.stack([u, v], -1)  # (S', K, 2)
    c2, rad, rms, ok_c = circle_fits(P2, ws, opt.circle_iterations)
    centre = fit.centroid[sel] + c2[:, :1] * u + c2[:, 1:] * v
    radial = fit.centroid[sel] - centre
    radial -= np.einsum("sd,sd->s", radial, ax)[:, None] * ax
    outward = unit(radial)
    extent = np.max(np.abs((rel @ ax[:, :, None])[..., 0]) * ws, axis=1)
    good = ok_c & (rad >= opt.min_shell_radius) & (rad <= opt.target_radius + opt.radius_error)
    good &= (rad <= opt.max_radius) & (extent > 0) & (rms <= opt.max_circle_rms)
    if Nrm is not None:
        Ns = Nrm[np.where(fit.valid[sel], nb[sel], 0)]  # (S', K, 3)
        nbar = unit((ws[:, None, :] @ Ns)[:, 0])
        if opt.convex_only:
            good &= np.einsum("sd,sd->s", nbar, outward) > 0.0
        # On a cylinder the normals are radial: mean cosine between each point's normal and the
        # direction from the axis to it.
        radial_k = X - centre[:, None, :]
        radial_k -= (radial_k @ ax[:, :, None]) * ax[:, None, :]
        cos_k = np.einsum("skd,skd->sk", Ns, unit(radial_k))
        radial_fit = np.einsum("sk,sk->s", ws, cos_k) / ws.sum(axis=1)
        good &= radial_fit >= opt.min_normal_fit
        shell_normal = nbar
    else:
        # PCA normal of the neighbourhood (smallest eigenvector), turned away from the axis.
        cov = np.einsum("sk,ski,skj->sij", ws, rel, rel)
        _, vecs = np.linalg.eigh(cov)
        shell_normal = vecs[:, :, 0]
        shell_normal[np.einsum("sd,sd->s", shell_normal, outward) < 0] *= -1.0
    return CircleFits(centre=centre, axis=ax, radius=rad, extent=extent, normal=shell_normal, good=good)


def taubin_quadrics(Y: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Taubin fits of implicit quadrics to S point sets: Y (S, K, 3) (centred, scaled to ~1), weights
    w (S, K) (0 = padding). Returns (S, 10) coefficients of
    [x², y², z², xy, xz, yz, x, y, z, 1] minimizing Σ f² / Σ |∇f|²."""
    m = _monomials(Y)  # (S, 9, K)
    n = w.sum(axis=1)  # (S,)
    mw = m * w[:, None, :]
    M = np.matmul(mw, np.swapaxes(m, 1, 2))  # (S, 9, 9)
    s1 = mw.sum(axis=2)  # (S, 9): weighted monomial sums
    # Eliminate the constant coefficient c0 = -s1·c / n (it has no gradient).
    M -= s1[:, :, None] * s1[:, None, :] / n[:, None, None]
    # N = Σ J Jᵀ over points, J (9, 3) the monomials' gradients: its entries are first and second
    # moments, assembled directly (much cheaper than products of (S, K, 9, 3) arrays).
    Sxx, Syy, Szz, Sxy, Sxz, Syz, Sx, Sy, Sz = (s1[:, k] for k in range(9))
    entries = {
        (0, 0): 4 * Sxx, (0, 3): 2 * Sxy, (0, 4): 2 * Sxz, (0, 6): 2 * Sx,
        (1, 1): 4 * Syy, (1, 3): 2 * Sxy, (1, 5): 2 * Syz, (1, 7): 2 * Sy,
        (2, 2): 4 * Szz, (2, 4): 2 * Sxz, (2, 5): 2 * Syz, (2, 8): 2 * Sz,
        (3, 3): Sxx + Syy, (3, 4): Syz, (3, 5): Sxz, (3, 6): Sy, (3, 7): Sx,
        (4, 4): Sxx + Szz, (4, 5): Sxy, (4, 6): Sz, (4, 8): Sx,
        (5, 5): Syy + Szz, (5, 7): Sz, (5, 8): Sy,
        (6, 6): n, (7, 7): n, (8, 8): n,
    }  # fmt: skip
    N = np.zeros((len(n), 9, 9))
    for (i, j), value in entries.items():
        N[:, i, j] = value
        N[:, j, i] = value
    N += (1e-9 * np.trace(N, axis1=1, axis2=2))[:, None, None] * np.eye(9)
    # Generalized symmetric eigenproblem M c = λ N c via N = L Lᵀ.
    L = np.linalg.cholesky(N)
    Linv = np.linalg.inv(L)
    A = Linv @ M @ np.swapaxes(Linv, 1, 2)
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    _, V = np.linalg.eigh(A)
    c = np.einsum("sji,sj->si", Linv, V[:, :, 0])  # Linvᵀ v
    c0 = -np.einsum("si,si->s", s1, c) / n
    return np.concatenate([c, c0[:, None]], axis=1)


def _monomials(Y: NDArray[np.float64]) -> NDArray[np.float64]:
    """The monomials [x², y², z², xy, xz, yz, x, y, z] (S, 9, K) of the points Y (S, K, 3)."""
    Yt = np.ascontiguousarray(np.swapaxes(Y, 1, 2))  # (S, 3, K): contiguous rows per coordinate
    x, y, z = Yt[:, 0], Yt[:, 1], Yt[:, 2]
    m = np.empty((len(Y), 9, Y.shape[1]))
    np.multiply(Yt, Yt, out=m[:, 0:3])
    np.multiply(x, y, out=m[:, 3])
    np.multiply(x, z, out=m[:, 4])
    np.multiply(y, z, out=m[:, 5])
    m[:, 6:9] = Yt
    return m


def curvature_axes(
    coef: NDArray[np.float64], Y: NDArray[np.float64], valid: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """At the points Y (S, Q, 3) (``valid`` (S, Q)) of quadrics ``coef`` (S, 10): the median of the
    largest |principal curvature| per set, and at the point with that median the unit normal and the
    cylinder axis (principal direction × normal), each (S, 3). Returns (|κ| (S,), normal, axis, ok (S,))."""
    H = _hessians(coef)  # (S, 3, 3)
    grad = Y @ H + coef[:, None, 6:9]  # ∇f = H y + (g, h, i), H symmetric
    gnorm = np.sqrt(np.einsum("sqi,sqi->sq", grad, grad))  # (S, Q)
    ok_pt = valid & (gnorm > 1e-12)
    gs = np.where(gnorm > 1e-12, gnorm, 1.0)
    nrm = grad / gs[..., None]
    # The principal curvatures are the eigenvalues of the Hessian projected on the tangent plane,
    # over |∇f|: their sum is (tr H − nᵀHn) / |∇f|, their squares' sum ‖(I − nnᵀ) H (I − nnᵀ)‖² /
    # |∇f|² = (‖H‖² − 2‖Hn‖² + (nᵀHn)²) / |∇f|²; no tangent basis is needed until the median point.
    Hn = nrm @ H
    nHn = np.einsum("sqi,sqi->sq", nrm, Hn)
    trace = np.einsum("sii->s", H)[:, None]
    squares = np.einsum("sij,sij->s", H, H)[:, None] - 2.0 * np.einsum("sqi,sqi->sq", Hn, Hn) + nHn * nHn
    half_tr = 0.5 * (trace - nHn) / gs
    disc = np.sqrt(np.maximum(0.5 * squares / (gs * gs) - half_tr * half_tr, 0.0))
    kabs = np.where(ok_pt, np.abs(half_tr) + disc, np.inf)  # the largest |principal curvature|
    # The point with the median |κ| of each set (lower median).
    n_ok = ok_pt.sum(axis=1)
    rows = np.arange(len(coef))
    pick = _kth_smallest(kabs, np.maximum((n_ok - 1) // 2, 0))
    kap = kabs[rows, pick]
    n_pick = nrm[rows, pick]
    t1, t2 = perpendicular_basis(n_pick)
    g_pick = gs[rows, pick]
    Ht1, Ht2 = np.einsum("sij,sj->si", H, t1), np.einsum("sij,sj->si", H, t2)
    pp = np.einsum("si,si->s", t1, Ht1) / g_pick
    qq = np.einsum("si,si->s", t1, Ht2) / g_pick
    rr = np.einsum("si,si->s", t2, Ht2) / g_pick
    half, d = 0.5 * (pp + rr), np.sqrt(np.maximum(0.25 * (pp - rr) ** 2 + qq * qq, 0.0))
    kk = np.where(half >= 0, half + d, half - d)  # the principal curvature of largest |κ|
    # Eigenvector of [[p, q], [q, r]] for κ: (q, κ − p) or (κ − r, q), whichever is longer.
    v1 = np.stack([qq, kk - pp], -1)
    v2 = np.stack([kk - rr, qq], -1)
    v = np.where((np.linalg.norm(v1, axis=-1) >= np.linalg.norm(v2, axis=-1))[:, None], v1, v2)
    small = np.linalg.norm(v, axis=-1) < 1e-12  # umbilic: any direction is principal
    v[small] = (1.0, 0.0)
    v = unit(v)
    direction = v[:, :1] * t1 + v[:, 1:] * t2
    axis = unit(np.cross(direction, n_pick))
    ok = (n_ok > 0) & np.isfinite(kap)
    return kap, n_pick, axis, ok


def _hessians(coef: NDArray[np.float64]) -> NDArray[np.float64]:
    """The constant Hessians (S, 3, 3) of quadrics ``coef`` (S, 10) [x², y², z², xy, xz, yz, …]."""
    H = np.empty((len(coef), 3, 3))
    H[:, 0, 0], H[:, 1, 1], H[:, 2, 2] = 2 * coef[:, 0], 2 * coef[:, 1], 2 * coef[:, 2]
    H[:, 0, 1] = H[:, 1, 0] = coef[:, 3]
    H[:, 0, 2] = H[:, 2, 0] = coef[:, 4]
    H[:, 1, 2] = H[:, 2, 1] = coef[:, 5]
    return H


def _kth_smallest(values: NDArray[np.float64], kth: NDArray[np.intp]) -> NDArray[np.intp]:
    """Column (S,) of the ``kth[s]``-smallest value of each row of ``values`` (S, Q)."""
    pick = np.empty(len(values), dtype=np.intp)
    for k in np.unique(kth):  # one partition per distinct rank: mostly one
        rows = np.flatnonzero(kth == k)
        part = np.argpartition(values[rows], k, axis=1)
        pick[rows] = part[:, k]
    return pick


def circle_fits(
    P: NDArray[np.float64], w: NDArray[np.float64], iterations: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Circle fits to S planar point sets P (S, K, 2), weights w (S, K): the algebraic (Kåsa) fit,
    then ``iterations`` Gauss-Newton steps of the geometric fit (Σ (‖p − c‖ − r)²) from it.
    Returns centres (S, 2), radii (S,), RMS distances of the points to the circles (S,) and which
    fits are defined (S,)."""
    u, v = P[..., 0], P[..., 1]
    A = np.stack([u, v, np.ones_like(u)], -1) * w[..., None]
    rhs = -(u * u + v * v)
    AtA = np.matmul(np.swapaxes(A, 1, 2), A)
    Atb = np.einsum("ski,sk->si", A, rhs)
    det = np.linalg.det(AtA)
    scale = np.einsum("sii->s", AtA) ** 3
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    AtA[~ok] = np.eye(3)
    sol = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    centre = -0.5 * sol[:, :2]
    r2 = np.einsum("si,si->s", centre, centre) - sol[:, 2]
    ok &= r2 > 0
    radius = np.sqrt(np.maximum(r2, 0.0))
    # Kåsa's fit shrinks the radius on short noisy arcs (a 2.5 cm patch of a 3 cm cylinder with
    # 1 mm noise: 27 mm); the geometric fit started from it does not.
    for _ in range(iterations):
        d = P - centre[:, None, :]
        dist = np.linalg.norm(d, axis=-1)
        dist = np.where(dist > 1e-12, dist, 1e-12)
        res = (dist - radius[:, None]) * w
        J = np.concatenate([-d / dist[..., None], -np.ones_like(dist)[..., None]], axis=-1) * w[..., None]
        JtJ = np.matmul(np.swapaxes(J, 1, 2), J)
        Jtr = np.einsum("ski,sk->si", J, res)
        JtJ += 1e-12 * np.eye(3)
        JtJ[~ok] = np.eye(3)
        step = np.linalg.solve(JtJ, -Jtr[..., None])[..., 0]
        centre = centre + step[:, :2]
        radius = radius + step[:, 2]
    ok &= np.isfinite(radius) & (radius > 0)
    dist = np.linalg.norm(P - centre[:, None, :], axis=-1)
    rms = np.sqrt(np.einsum("sk,sk->s", w, (dist - radius[:, None]) ** 2) / np.maximum(w.sum(axis=1), 1.0))
    return centre, radius, rms, ok
