"""Handles from aligned shells (steps 5 and 6 of :mod:`.handles`): the greedy search for runs of
coaxial shells, the line of a run, and the free space behind it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..geometry import perpendicular_basis
from .handle_options import HandleOptions

__all__ = ["free_behind", "handle_line", "search_handles", "up_axis"]

_BEHIND_ANGLES = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])  # probe directions around "behind"
_PROBE_STEP = 0.005  # [m] spacing of the free-space probes along the axis and in depth


def up_axis(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` or ``-a``, whichever points up (z > 0; then y > 0, then x > 0 when level)."""
    for k in (2, 1, 0):
        if abs(a[k]) > 1e-12:
            return a if a[k] > 0 else -a
    return a


def search_handles(
    centre: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: NDArray[np.float64],
    options: HandleOptions,
    accept: Callable[[NDArray[np.intp]], bool] | None = None,
) -> list[NDArray[np.intp]]:
    """Inlier shell indices of each handle found (:mod:`.handles`, step 5), in discovery order;
    ``accept(members)`` may veto a hypothesis long enough to report (step 6)."""
    M = len(centre)
    if M == 0:
        return []
    # inlier[h, j]: shell j agrees with hypothesis h. Rows in chunks to bound memory.
    inlier = np.empty((M, M), dtype=bool)
    o2, d2 = options.alignment_orient**2, options.alignment_dist**2
    for s in range(0, M, 512):
        a = axis[s : s + 512]
        cos = a @ axis.T
        dev = 1.0 - cos * cos  # ‖(I − aaᵀ)a′‖² for unit vectors
        rel = centre[None, :, :] - centre[s : s + 512, None, :]
        along = np.einsum("hjd,hd->hj", rel, a)
        off2 = np.einsum("hjd,hjd->hj", rel, rel) - along * along
        dr = np.abs(radius[None, :] - radius[s : s + 512, None])
        inlier[s : s + 512] = (dev < o2) & (off2 < d2) & (dr < options.alignment_radius)
    alive = np.ones(M, dtype=bool)
    found: list[NDArray[np.intp]] = []
    # Each pass consumes ≥ min_inliers shells, so this ends; vetoed hypotheses don't use up a run.
    while len(found) < options.runs:
        counts = (inlier & alive[None, :]).sum(axis=1)
        counts[~alive] = -1
        best = int(np.argmax(counts))  # first on ties: deterministic
        if counts[best] < options.min_inliers:
            break
        members = np.flatnonzero(inlier[best] & alive)
        alive[members] = False
        # Shells whose centres lie inside the new handle's cylinder are fits of the same surface
        # whose axes missed the alignment tolerance; left alive they would make a second,
        # smaller handle on the same object.
        line_c, line_a, t_lo, t_hi, r = handle_line(centre[members], axis[members], radius[members])
        rel = centre - line_c
        t = rel @ line_a
        off = np.linalg.norm(rel - t[:, None] * line_a, axis=1)
        margin = 0.5 * options.neighbourhood_radius
        alive &= ~((off < r) & (t > t_lo - margin) & (t < t_hi + margin))
        # Too short to slide a grasp along (a rim, a cap, a stub), or longer than any object's
        # handle (a board's edge): consumed, not reported.
        length = t_hi - t_lo + options.neighbourhood_radius
        if options.min_length <= length <= options.max_length and (accept is None or accept(members)):
            found.append(members)
    return found


def handle_line(
    centre: NDArray[np.float64], axis: NDArray[np.float64], radius: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]:
    """The line of a group of shells: a point on it (the centres' mean), the unit mean axis
    (z ≥ 0), the range of the centres along it [m] and the median radius [m]."""
    # Mean axis: the principal direction of Σ a aᵀ (the signs of shell axes are arbitrary).
    _, vecs = np.linalg.eigh(axis.T @ axis)
    ax = up_axis(vecs[:, -1])
    mean = centre.mean(axis=0)
    t = (centre - mean) @ ax
    return mean, ax, float(t.min()), float(t.max()), float(np.median(radius))


def free_behind(
    centre: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: float,
    t_lo: float,
    t_hi: float,
    normals: NDArray[np.float64],
    is_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    options: HandleOptions,
) -> float:
    """Share of probes behind a handle that lie in observed free space (:mod:`.handles`, step 6).

    ``centre`` (3,) and unit ``axis`` (3,) give the handle's line, ``t_lo`` ≤ ``t_hi`` [m] its
    shells' range along it, ``normals`` (K, 3) its shells' outward normals.
    """
    n = normals.sum(axis=0)
    n -= (n @ axis) * axis
    norm = float(np.linalg.norm(n))
    if norm < 1e-9:  # normals all around the axis: any direction is "behind"
        n = perpendicular_basis(axis)[0]
    else:
        n /= norm
    side = np.cross(axis, n)
    dirs = -np.cos(_BEHIND_ANGLES)[:, None] * n + np.sin(_BEHIND_ANGLES)[:, None] * side  # (A, 3)
    t = np.arange(t_lo, t_hi + 1e-9, _PROBE_STEP)
    rho = radius + options.handle_gap + np.arange(0.0, options.behind_depth + 1e-9, _PROBE_STEP)
    probes = centre + t[:, None, None, None] * axis + rho[None, None, :, None] * dirs[None, :, None, :]
    free = np.asarray(is_free(probes.reshape(-1, 3)), dtype=bool)
    return float(free.mean())
