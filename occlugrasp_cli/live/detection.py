"""Handle detection on a map that grows: each search covers what changed since the last one.

The loop looks for handles after every execution (the paper's design), on a map that the last
execution changed only in part. A :class:`HandleTracker` keeps the grids and handles of its last
search. The next search draws its samples only near surface points, now or then, whose voxel changed —
newly seen, moved by more than :data:`CHANGE_TSDF` of the truncation, or forgotten — at the
detector's usual density, and keeps the handles found before that lie away from every change. Handles near a
change are searched again over their whole length. The first search covers the whole map.

:func:`isolated` then drops what only looks like a handle in a loop's map (edges).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..grasping import HandleOptions, detect_handles
from ..grasping.handles import Handle, HandleDetection
from ..grasping.score import free_space_lookup
from ..mapping import TsdfMap
from ..mapping.tsdf import CODE_SCALE, CODE_UNSEEN

__all__ = ["CHANGE_TSDF", "FOCUS_RADIUS", "HandleTracker", "isolated"]

CHANGE_TSDF = 0.25  # normalized tsdf change that moves a surface (a quarter of the truncation)
FOCUS_RADIUS = 0.08  # [m] around a change: samples are drawn there (a neighbourhood and more)
_FOCUS_GRID = 0.01  # [m] changed voxels are thinned to one per cube of this size
_END = 0.10  # [m] beyond a handle's ends where its surface must not go on
_SHELL = 0.006  # [m] beyond a handle's radius: still on its shell
_RING = (0.012, 0.04)  # [m] beyond its radius: the side ring where a handle has almost no surface
_RING_MOST = 3  # a side ring with more than 1/_RING_MOST of the shell's points: a surface going on
_GOES_ON = 0.5  # surface beyond both ends at this share of the shell's density: an edge going on
# Both signs at once, each weaker: a side ring above this share of the shell's points and surface
# beyond both ends at this share of its density. A shelf board's front edge, half seen, showed 0.29
# and 0.44; the soap dispenser standing on the board below its nozzle 0 and 0.31.
_BOTH = (1 / 6, 0.25)


class HandleTracker:
    """Handle detection over the successive states of one map (module docstring)."""

    def __init__(self) -> None:
        self._last: tuple[TsdfMap, NDArray[np.int8], NDArray[np.float64], tuple[Handle, ...]] | None = None

    def detect(
        self,
        tsdf_map: TsdfMap,
        points: NDArray[np.float64],
        normals: NDArray[np.float64] | None,
        options: HandleOptions,
        rng: np.random.Generator,
    ) -> HandleDetection:
        """Handles on the map's surface ``points`` (N, 3) [m] (with ``normals``, or None), the
        unchanged ones kept from the last search; ids ``h0``, ``h1``, … by inlier count."""
        state = tsdf_map.codes()
        focus: tuple[NDArray[np.float64], float] | None = None
        kept: tuple[Handle, ...] = ()
        changes = -1
        if self._last is not None and self._last[0] is tsdf_map:
            _, state0, points0, before = self._last
            # Surface points now or then whose voxel was unseen at the other time or whose
            # distance moved: where the surface appeared, moved or vanished.
            where = np.vstack(
                [
                    points[_changed(tsdf_map, points, state0, state)],
                    points0[_changed(tsdf_map, points0, state, state0)],
                ]
            )
            where = _thinned(where)
            changes = len(where)
            near = _near_changes(before, where)
            kept = tuple(h for h, n in zip(before, near, strict=True) if not n)
            again = [s.centre for h, n in zip(before, near, strict=True) if n for s in h.shells]
            focus = (np.vstack([where, *again]) if again else where, FOCUS_RADIUS)
        if focus is not None and not len(focus[0]):
            found = HandleDetection(False, (), (), "the map's surface did not change since the last search")
        else:
            found = detect_handles(
                points, normals, options, rng, is_free=free_space_lookup(tsdf_map), focus=focus
            )
        handles = sorted(kept + found.handles, key=lambda h: -h.inliers)
        handles = [replace(h, id=f"h{i}") for i, h in enumerate(handles)]
        self._last = (tsdf_map, state, np.asarray(points, dtype=float), tuple(handles))
        counts = {**found.counts, "kept": len(kept), "changed": changes}
        shells = found.shells + tuple(s for h in kept for s in h.shells)
        reason = "" if handles else found.reason
        return HandleDetection(bool(handles), tuple(handles), shells, reason, counts, found.seconds)


def _changed(
    m: TsdfMap, points: NDArray[np.float64], other: NDArray[np.int8], own: NDArray[np.int8]
) -> NDArray[np.bool_]:
    """Which surface points (N, 3) [m] of state ``own`` have a voxel that state ``other`` (both
    :meth:`TsdfMap.codes`) did not see or saw more than :data:`CHANGE_TSDF` away."""
    ijk = m.world_to_index(points)
    inside = m.in_map(ijk)
    out = np.zeros(len(points), dtype=bool)
    i, j, k = ijk[inside].T
    a, b = own[i, j, k].astype(np.int16), other[i, j, k].astype(np.int16)
    out[inside] = (b == CODE_UNSEEN) | ((a != CODE_UNSEEN) & (np.abs(a - b) > CHANGE_TSDF * CODE_SCALE))
    return out


def _thinned(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """One point (the first) per :data:`_FOCUS_GRID` cube."""
    if not len(points):
        return points.reshape(0, 3)
    _, first = np.unique(np.floor(points / _FOCUS_GRID).astype(np.int64), axis=0, return_index=True)
    return points[np.sort(first)]


def _near_changes(handles: tuple[Handle, ...], where: NDArray[np.float64]) -> list[bool]:
    """Per handle: whether a shell lies within :data:`FOCUS_RADIUS` of a changed point (3-D)."""
    if not handles or not len(where):
        return [False] * len(handles)
    tree = cKDTree(where)
    out = []
    for h in handles:
        d, _ = tree.query(np.asarray([s.centre for s in h.shells]), distance_upper_bound=FOCUS_RADIUS)
        out.append(bool(np.isfinite(d).any()))
    return out


def isolated(detection: Any, points: NDArray[np.float64]) -> Any:
    """The detection without what only looks like a handle in a loop's map: edges.

    A box's rim or a board's front edge, rounded by the map to a few millimetres, can pass the
    detector's cylinder tests once the loop has seen its faces from several sides. Two things give
    it away: its faces go on sideways (a handle has almost no surface 1.2–4 cm outside its radius
    along its length), or the same "cylinder" goes on beyond both its ends (a handle ends at
    least on one side: its object's top, a cap narrower than it, the table). A handle is dropped
    when its side ring holds more than a third as many points as its shell, or when the surface
    within its radius continues over the 10 cm beyond each end at half the shell's density or more,
    or when both hold weaker (:data:`_BOTH`: a sixth, a quarter), as for a board edge half seen.
    """
    kept: list[Handle] = []
    dropped: list[Handle] = []
    for h in detection.handles:
        d = points - h.centre
        s = d @ h.axis
        r = np.linalg.norm(d - s[:, None] * h.axis, axis=1)
        along = np.abs(s) <= 0.5 * h.length
        shell = int(np.count_nonzero(along & (r <= h.radius + _SHELL)))
        ring = int(np.count_nonzero(along & (r > h.radius + _RING[0]) & (r < h.radius + _RING[1])))
        # Counted as the shell is (inside its radius too): a rim's wall lies on the plane through
        # the fitted axis, inside the "cylinder", not on it.
        inside = r <= h.radius + _SHELL
        beyond = [
            int(np.count_nonzero(inside & (sign * s > 0.5 * h.length) & (sign * s < 0.5 * h.length + _END)))
            for sign in (1.0, -1.0)
        ]
        density = shell / max(h.length, 1e-6)
        going_on = min(beyond) / _END / max(density, 1e-9)
        edge = ring > shell / _RING_MOST or going_on >= _GOES_ON
        edge |= ring > shell * _BOTH[0] and going_on >= _BOTH[1]
        (dropped if edge else kept).append(h)
    if not dropped:
        return detection
    why = f"{len(dropped)} handle(s) continue into a surface or past both ends (an edge, not a handle)"
    return replace(detection, handles=tuple(kept), found=bool(kept), reason=detection.reason if kept else why)
