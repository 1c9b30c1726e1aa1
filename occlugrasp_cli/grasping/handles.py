"""Grasp handle detection after ten Pas & Platt (the ``handle_detector`` package the paper uses).

A *handle* is a run of coaxial cylindrical *shells*: small cylinder fits to local neighbourhoods
of the surface whose outside is free for the fingers. The steps (REFERENCE.md "Handle detection"):

1. **Sample** ``samples`` surface points; each gets the points within ``neighbourhood_radius``
   (at least ``min_neighbours`` of them; at most ``max_fit_points``, drawn at random, are fitted).
2. **Quadric**: a Taubin fit of an implicit quadric to the neighbourhood; the principal
   curvatures at up to ``curvature_points`` neighbourhood points, the point with the median
   largest |curvature| gives the normal and the principal direction; cylinder axis =
   principal direction × normal. Keep if ``1/|κ|`` lies within ``target_radius ± 2·radius_error``.
   With normals given, a neighbourhood whose fitted points' normals all agree (1 − |their mean|
   below ``flat_normals``) is flat and gets no fit (speed): most samples of a scene's surface
   (table, walls, box faces) are, and none becomes a shell (on the bench's clouds every patch that
   passed step 3 had a spread above 0.011; a few flat ones pass this step's curvature test only).
3. **Circle**: a Kåsa circle fit of the neighbourhood projected on the plane normal to the axis.
   Keep if the radius lies within [``min_shell_radius``, ``target_radius + radius_error``] and is
   at most ``max_radius``;
   with normals given, the circle's centre must also lie behind the surface (a convex patch).
4. **Clearance**: around the shell's axis, within its slab (axial offset from the shell centre
   below the shell's extent), grow a radius ``r`` from the fitted one in ``clearance_step``
   steps up to ``min(target_radius + radius_error, max_radius)``; the shell is accepted at the
   first ``r`` with fewer than ``clearance_max_gap`` points at a distance from the axis in
   ``(r, r + handle_gap)`` and more than ``clearance_min_inside`` points at a distance ≤ ``r``.
   "Within r" means the closed disc around the axis: the shell's own surface points (all of
   them once ``r`` passes their noise band) count, and the empty ring outside is the free space
   the fingers close through. A patch of a flat face, a box edge or a cylinder wider than the
   hand has surface crossing every ring, so it never passes. The shell's own surface (slab points
   within ``handle_gap / 2`` of its radius) must also have been seen at least ``min_arc`` around
   the axis (2π minus the widest angular gap between those points); ``mapped_min_arc`` instead
   when a free-space lookup ``is_free`` is given (step 6 is the stronger test then).
5. **Handles**: every shell is a hypothesis; its inliers are the shells with axis deviation
   ``‖(I − aaᵀ)a′‖² < alignment_orient²``, centre at a distance ``< alignment_dist`` from the
   hypothesis' axis line (the original compares squared distances with ``d²``, i.e. distances
   with ``d``) and radius difference ``< alignment_radius``. The best hypothesis (most inliers,
   first on ties) becomes a handle if it has ``≥ min_inliers``; its inliers are removed and the
   search repeats until ``runs`` handles are found or no hypothesis has ``min_inliers``. A
   hypothesis shorter than ``min_length``, longer than ``max_length`` or failing step 6 is
   consumed, not reported.
6. **Free space behind** (only with ``is_free``, a lookup of the map's observed free space): a
   handle is a body that ends a diameter behind its visible surface, so some of the space just
   behind it must have been observed free: of the probes on its far side (over its length, within
   ±20° of the direction opposite its shells' mean normal, at ``handle_gap`` to
   ``handle_gap + behind_depth`` beyond its far surface) at least ``min_free_behind`` must be free.
   A box or board edge that a TSDF rounds into a cylinder has the box's or board's unobserved
   inside behind it.

All geometry is in the cloud's frame [m]. The fits are batched over samples with numpy (no Python
loop over samples), so a call on ~100 k points takes well under a second: :mod:`.fitting` (steps 2
and 3), :mod:`.clearance` (step 4), :mod:`.alignment` (steps 5 and 6); the options are in
:mod:`.handle_options`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .. import checks
from ..geometry import cell_sums, unit, voxel_keys
from ..timing import Stopwatch
from .alignment import free_behind, handle_line, search_handles, up_axis
from .clearance import clearance, knn
from .fitting import CircleFits, fit_circles, fit_quadrics
from .handle_options import HandleError, HandleOptions

__all__ = [
    "Handle",
    "HandleDetection",
    "HandleError",
    "HandleOptions",
    "Shell",
    "detect_handles",
]

_COUNTS = (
    "points",
    "thinned",
    "samples",
    "neighbourhoods",
    "flat",
    "quadric-passed",
    "circle-passed",
    "shells",
    "handles",
)
_PADDING_KEY = 2.0  # sort key of a neighbourhood's padding: after every random key in [0, 1)

IsFree = Callable[[NDArray[np.float64]], NDArray[np.bool_]]


class Shell(NamedTuple):
    """A cylindrical shell: ``centre`` (3,) on its axis [m], unit ``axis`` (3,), ``radius`` [m],
    ``extent`` [m] (half its length along the axis: the neighbourhood's axial reach) and the unit
    outward surface ``normal`` (3,) at the patch it was fitted to."""

    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    extent: float
    normal: NDArray[np.float64]

    def to_dict(self) -> dict[str, Any]:
        return {
            "centre": self.centre.tolist(),
            "axis": self.axis.tolist(),
            "radius": float(self.radius),
            "extent": float(self.extent),
            "normal": self.normal.tolist(),
        }


@dataclass(frozen=True, eq=False)
class Handle:
    """A grasp handle: ``centre`` (3,) on the axis at the middle of the handle [m], unit ``axis``
    (3,) (z ≥ 0), ``radius`` [m] (median of its shells), ``length`` [m] (extent of the shell
    centres along the axis plus one neighbourhood radius, half a neighbourhood at each end) and
    the inlier ``shells``."""

    id: str
    centre: NDArray[np.float64]
    axis: NDArray[np.float64]
    radius: float
    length: float
    shells: tuple[Shell, ...]

    @property
    def inliers(self) -> int:
        """Number of aligned shells that make the handle."""
        return len(self.shells)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "centre": self.centre.tolist(),
            "axis": self.axis.tolist(),
            "radius": float(self.radius),
            "length": float(self.length),
            "inliers": self.inliers,
            "shells": [s.to_dict() for s in self.shells],
        }


@dataclass(frozen=True, eq=False)
class HandleDetection:
    """What :func:`detect_handles` found. ``handles`` are sorted by inlier count, largest first
    (ids ``h0``, ``h1``, …); ``shells`` are all accepted shells; ``reason`` says why nothing was
    found ("" when ``found``); ``counts`` and ``seconds`` [s] describe each step."""

    found: bool
    handles: tuple[Handle, ...]
    shells: tuple[Shell, ...]
    reason: str
    counts: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "found": self.found,
            "reason": self.reason,
            "handles": [h.to_dict() for h in self.handles],
            "counts": dict(self.counts),
            "seconds": dict(self.seconds),
        }


class _Samples(NamedTuple):
    """Step 1's output: the (thinned) cloud ``points`` (N, 3) and ``normals`` (N, 3) or None, its
    ``tree``, and the neighbour ids (S, K) of the samples with enough neighbours (-1 = padding), in
    random order within each row."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64] | None
    tree: cKDTree
    ids: NDArray[np.intp]


def _near(P: NDArray[np.float64], focus: tuple[ArrayLike, float]) -> NDArray[np.intp]:
    """Indices of the points (N, 3) within ``focus[1]`` [m] of some point of ``focus[0]`` (M, 3)."""
    F = np.asarray(focus[0], dtype=float).reshape(-1, 3)
    radius = float(focus[1])
    if not len(F):
        return np.zeros(0, dtype=np.intp)
    checks.number(radius, "focus radius", HandleError, ge=0, unit="m")
    d, _ = cKDTree(F).query(P, distance_upper_bound=radius)
    return np.flatnonzero(np.isfinite(d))


def _thin(
    points: NDArray[np.float64], normals: NDArray[np.float64] | None, voxel: float
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """One point per occupied cube of side ``voxel`` [m]: the mean of its points (and the unit mean
    of their normals), in the order of the cubes' first points (``geometry.voxel_filter`` orders
    them by cube)."""
    _, first, inverse, n = np.unique(
        voxel_keys(points, voxel), return_index=True, return_inverse=True, return_counts=True
    )
    order = np.argsort(first, kind="stable")  # keep the input's order: deterministic and local
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    inv = rank[inverse.ravel()]
    out = cell_sums(inv, points, len(first)) / n[order, None]
    if normals is None:
        return out, None
    return out, unit(cell_sums(inv, normals, len(first)))


def _cloud(
    points: ArrayLike, normals: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The input arrays checked, their non-finite rows dropped."""
    P = np.asarray(points, dtype=float)
    if P.size == 0:
        P = P.reshape(0, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        raise HandleError(f"points have shape {P.shape}; valid: (N, 3) [m]")
    Nrm: NDArray[np.float64] | None = None
    if normals is not None:
        Nrm = np.asarray(normals, dtype=float)
        if Nrm.size == 0:
            Nrm = Nrm.reshape(0, 3)
        if Nrm.shape != P.shape:
            raise HandleError(f"normals have shape {Nrm.shape}; valid: the points' shape {P.shape}")
    keep = np.isfinite(P).all(axis=1)
    if Nrm is not None:
        keep &= np.isfinite(Nrm).all(axis=1)
    if not keep.all():
        P = P[keep]
        Nrm = None if Nrm is None else Nrm[keep]
    return P, Nrm


def _sample(
    P: NDArray[np.float64],
    Nrm: NDArray[np.float64] | None,
    opt: HandleOptions,
    rng: np.random.Generator,
    focus: tuple[ArrayLike, float] | None,
    counts: dict[str, int],
) -> _Samples | None:
    """Step 1: thinning, samples and their neighbourhoods (None: no sample near the focus)."""
    if opt.thin_voxel > 0:
        P, Nrm = _thin(P, Nrm, opt.thin_voxel)
    counts["thinned"] = len(P)
    tree = cKDTree(P)
    pool = np.arange(len(P)) if focus is None else _near(P, focus)
    S = min(len(pool), math.ceil(opt.samples * len(pool) / len(P)))
    if S == 0:
        return None
    sample = np.sort(rng.choice(pool, size=S, replace=False))
    counts["samples"] = S
    _, nb = knn(tree, P[sample], opt.max_neighbours, opt.neighbourhood_radius)
    enough = (nb >= 0).sum(axis=1) >= opt.min_neighbours
    nb = nb[enough]
    counts["neighbourhoods"] = len(nb)
    # A random subset of max_fit_points of each neighbourhood is fitted (padding sorts last); with
    # all of them fitted, in random order all the same: the curvature points are its first ones.
    keys = rng.random(nb.shape)
    keys[nb < 0] = _PADDING_KEY
    order = np.argsort(keys, axis=1)
    if opt.max_neighbours > opt.max_fit_points:
        order = order[:, : opt.max_fit_points]
    return _Samples(P, Nrm, tree, np.take_along_axis(nb, order, axis=1))


def _skip_flat(samples: _Samples, opt: HandleOptions, counts: dict[str, int]) -> _Samples:
    """The samples without the flat neighbourhoods (with normals; ``flat_normals``): those whose
    fitted points' unit normals agree so well that 1 − |their mean| < ``flat_normals``."""
    if samples.normals is None or opt.flat_normals <= 0:
        return samples
    valid = samples.ids >= 0
    # Normal sums (S, 3) over each neighbourhood's fitted points, one coordinate at a time (no
    # (S, K, 3) array of all the samples' normals).
    ids = np.where(valid, samples.ids, 0)
    total = np.stack([np.where(valid, samples.normals[ids, a], 0.0).sum(axis=1) for a in range(3)], axis=1)
    spread = 1.0 - np.linalg.norm(total, axis=1) / valid.sum(axis=1)
    flat = spread < opt.flat_normals
    counts["flat"] = int(flat.sum())
    return samples._replace(ids=samples.ids[~flat])


def _clear(samples: _Samples, fits: CircleFits, opt: HandleOptions, min_arc: float) -> CircleFits:
    """Step 4: the good fits of step 3 that pass the clearance test: the shells."""
    g = np.flatnonzero(fits.good)
    c, a, r, e = fits.centre[g], fits.axis[g], fits.radius[g], fits.extent[g]
    g = g[clearance(samples.points, samples.tree, c, a, r, e, opt, min_arc)]
    return CircleFits(
        centre=fits.centre[g],
        axis=fits.axis[g],
        radius=fits.radius[g],
        extent=fits.extent[g],
        normal=fits.normal[g],
        good=np.ones(len(g), dtype=bool),
    )


def _handles(
    shells: CircleFits, found: tuple[Shell, ...], opt: HandleOptions, is_free: IsFree | None
) -> tuple[Handle, ...]:
    """Steps 5 and 6: handles from the aligned shells, largest first."""
    accept = None
    if is_free is not None and opt.min_free_behind > 0:
        lookup = is_free

        def accept(members: NDArray[np.intp]) -> bool:
            mean, line, t_lo, t_hi, r = handle_line(
                shells.centre[members], shells.axis[members], shells.radius[members]
            )
            free = free_behind(mean, line, r, t_lo, t_hi, shells.normal[members], lookup, opt)
            return free >= opt.min_free_behind

    groups = search_handles(shells.centre, shells.axis, shells.radius, opt, accept)
    # Sort by inlier count, largest first; discovery order breaks ties (stable sort).
    groups.sort(key=len, reverse=True)
    return tuple(_make_handle(i, members, found, shells, opt) for i, members in enumerate(groups))


def _make_handle(
    index: int,
    members: NDArray[np.intp],
    found: tuple[Shell, ...],
    shells: CircleFits,
    options: HandleOptions,
) -> Handle:
    mean, ax, t_lo, t_hi, r = handle_line(
        shells.centre[members], shells.axis[members], shells.radius[members]
    )
    return Handle(
        id=f"h{index}",
        centre=mean + 0.5 * (t_lo + t_hi) * ax,
        axis=ax,
        radius=r,
        length=t_hi - t_lo + options.neighbourhood_radius,
        shells=tuple(found[k] for k in members),
    )


def _too_small(n: int, opt: HandleOptions) -> str:
    """Why a cloud of ``n`` points holds no neighbourhood ("" when it may)."""
    if n == 0:
        return "no surface points"
    if n < opt.min_neighbours:
        return f"only {n} surface points, fewer than the {opt.min_neighbours} a neighbourhood needs"
    return ""


def _shells(fits: CircleFits) -> tuple[Shell, ...]:
    """The shells of step 4's fits, their axes pointing up."""
    return tuple(
        Shell(c.copy(), up_axis(a.copy()), float(r), float(e), n.copy())
        for c, a, r, e, n in zip(fits.centre, fits.axis, fits.radius, fits.extent, fits.normal, strict=True)
    )


def _nothing_found(counts: dict[str, int], opt: HandleOptions) -> str:
    """Why no handle was found: how many samples passed each step."""
    flat = f" ({counts['flat']} flat, not fitted)" if counts["flat"] else ""
    return (
        f"{counts['quadric-passed']} of {counts['samples']} samples{flat} passed the quadric test, "
        f"{counts['circle-passed']} the circle fit, {counts['shells']} the clearance test; "
        f"no handle with >= {opt.min_inliers} aligned shells"
    )


def detect_handles(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    options: HandleOptions | None = None,
    rng: np.random.Generator | None = None,
    *,
    is_free: IsFree | None = None,
    focus: tuple[ArrayLike, float] | None = None,
) -> HandleDetection:
    """Grasp handles in a surface cloud (module docstring).

    Parameters
    ----------
    points
        (N, 3) surface points [m]; non-finite rows are dropped.
    normals
        (N, 3) unit surface normals pointing out of the surface (toward the camera side), e.g.
        the TSDF gradient; or None, then each shell's normal is the PCA normal of its
        neighbourhood, turned away from the axis, and the convexity test is skipped.
    options
        :class:`HandleOptions` (the paper's values by default).
    rng
        Draws the samples and the fitted subsets; None means ``np.random.default_rng(0)``, so
        equal inputs always give equal handles.
    is_free
        Which points (K, 3) [m] lie in observed free space, (K,) bool: the map the cloud came
        from (e.g. ``grasping.score.free_space_lookup(tsdf_map)``). With it, a handle must have
        free space behind it (step 6) and shells use ``mapped_min_arc``; without, ``min_arc``.
    focus
        (points (M, 3) [m], radius [m]): draw the samples only among the cloud's points within
        ``radius`` of these, as densely as over the whole cloud (``samples`` times their share):
        a search of the part of a map that changed. Neighbourhoods and clearances still see the
        whole cloud.

    Returns a :class:`HandleDetection` (not found, with why, for a tiny cloud); bad arrays raise HandleError.
    """
    watch = Stopwatch()
    opt = HandleOptions() if options is None else options
    if not isinstance(opt, HandleOptions):
        raise HandleError(f"options is a {type(opt).__name__}; valid: HandleOptions")
    rng = np.random.default_rng(0) if rng is None else rng
    P, Nrm = _cloud(points, normals)
    counts = {**dict.fromkeys(_COUNTS, 0), "points": len(P)}

    def failed(reason: str, shells: tuple[Shell, ...] = ()) -> HandleDetection:
        return HandleDetection(
            found=False, handles=(), shells=shells, reason=reason, counts=counts, seconds=watch.total()
        )

    if reason := _too_small(len(P), opt):
        return failed(reason)
    watch.restart()  # step 1 starts here: the input checks above count in the total only
    samples = _sample(P, Nrm, opt, rng, focus, counts)
    if samples is None:
        return failed(f"no surface point within {float(focus[1]) if focus else 0:g} m of the focus")
    watch.lap("sample")
    if len(samples.ids) == 0:
        return failed(
            f"no sample of {counts['samples']} has {opt.min_neighbours} neighbours within "
            f"{opt.neighbourhood_radius} m (the cloud is too sparse)"
        )
    samples = _skip_flat(samples, opt, counts)  # may leave none: the steps below take empty arrays
    quadrics = fit_quadrics(samples.points, samples.ids, opt)
    counts["quadric-passed"] = int(quadrics.passed.sum())
    watch.lap("quadric")
    circles = fit_circles(quadrics, samples.ids, samples.normals, opt)
    counts["circle-passed"] = int(circles.good.sum())
    watch.lap("circle")
    fits = _clear(samples, circles, opt, opt.min_arc if is_free is None else opt.mapped_min_arc)
    shells = _shells(fits)
    counts["shells"] = len(shells)
    watch.lap("clearance")
    handles = _handles(fits, shells, opt, is_free)
    counts["handles"] = len(handles)
    watch.lap("handles")
    if not handles:
        return failed(_nothing_found(counts, opt), shells)
    return HandleDetection(
        found=True, handles=handles, shells=shells, reason="", counts=counts, seconds=watch.total()
    )
