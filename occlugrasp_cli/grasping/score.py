"""How good a detected handle is to grasp: support, fit to the gripper, free space around it, how much
of it was seen, and whether the arm reaches a grasp pose for it.

The score (in [0, 1], higher is better) is

    score = 0.3 · reachable + 0.7 · (0.25 · support + 0.15 · radius_fit + 0.3 · clearance + 0.3 · observed)

- ``support``: half from the shell count (10 aligned shells or more give 1), half from the length
  (8 cm or more give 1: room to choose where the pads go);
- ``radius_fit``: 1 up to 1 cm below the largest radius the open fingers go around, falling
  linearly to 0 at it (a handle as wide as the opening leaves no margin for errors);
- ``clearance``: share of probe rings 2 and 4 cm outside the handle, over its length, that lie in
  observed free space (unknown space may hide an obstacle for the fingers);
- ``observed``: share of the handle's surface (24 sectors around the axis × 4 slices along it)
  holding fused surface points: a single view sees about half; the paper's misses came from
  partial views, where a fit to a sliver of surface is least trustworthy;
- ``reachable``: 1 when IK found a grasp and pre-grasp configuration for one of the candidate poses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry import horizontal_basis
from ..mapping import FREE_TSDF, TsdfMap
from .poses import Gripper

__all__ = ["HandleScore", "free_space_lookup", "handle_score"]

_WEIGHTS = {"support": 0.25, "radius_fit": 0.15, "clearance": 0.3, "observed": 0.3}
_REACH_WEIGHT = 0.3
_FULL_SHELLS = 10  # aligned shells that give full support
_FULL_LENGTH = 0.08  # [m] handle length that gives full support (room to choose where the pads go)
_RADIUS_MARGIN = 0.01  # [m] radius_fit falls from 1 to 0 over this margin below the widest radius
_RING_GAPS = (0.02, 0.04)  # [m] clearance rings this far outside the handle's surface
_RING_HEIGHTS = 5  # clearance rings along the handle, over the middle 80 % of its length
_SECTORS = 24  # observed: sectors around the axis ...
_SLICES = 4  # ... times slices along it
_SURFACE_BAND = (
    0.006  # [m] least half-width of the band around the radius that counts as the handle's surface
)


@dataclass(frozen=True)
class HandleScore:
    """The parts of a handle's score, each in [0, 1], and the total (module docstring)."""

    support: float
    radius_fit: float
    clearance: float
    observed: float
    reachable: bool

    @property
    def total(self) -> float:
        quality = sum(w * getattr(self, k) for k, w in _WEIGHTS.items())
        return _REACH_WEIGHT * float(self.reachable) + (1.0 - _REACH_WEIGHT) * quality

    def to_dict(self) -> dict[str, Any]:
        return {
            "score": round(self.total, 4),
            "support": round(self.support, 4),
            "radius_fit": round(self.radius_fit, 4),
            "clearance": round(self.clearance, 4),
            "observed": round(self.observed, 4),
            "reachable": self.reachable,
        }


def free_space_lookup(tsdf_map: TsdfMap) -> Callable[[NDArray[np.float64]], NDArray[np.bool_]]:
    """A function telling which points (K, 3) [m] lie in observed free voxels (outside the map: not free)."""
    # Looked up per point: building the whole free grid costs more than all lookups of a call.
    tsdf, weight = tsdf_map.tsdf, tsdf_map.weight
    shape = np.asarray(tsdf.shape)

    def is_free(points: NDArray[np.float64]) -> NDArray[np.bool_]:
        ijk = tsdf_map.world_to_index(points)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=-1)
        out = np.zeros(len(ijk), dtype=bool)
        i, j, k = ijk[inside].T
        out[inside] = (weight[i, j, k] > 0) & (tsdf[i, j, k] > FREE_TSDF)
        return out

    return is_free


def handle_score(
    centre: NDArray[np.float64],
    axis: NDArray[np.float64],
    radius: float,
    length: float,
    shells: int,
    *,
    gripper: Gripper,
    is_free: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
    surface_points: NDArray[np.float64],
    reachable: bool,
) -> HandleScore:
    """Score one handle (module docstring). ``surface_points`` (N, 3) [m] are the fused surface."""
    c = np.asarray(centre, dtype=float)
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    u, v = horizontal_basis(a)
    support = 0.5 * min(1.0, shells / float(_FULL_SHELLS)) + 0.5 * min(1.0, length / _FULL_LENGTH)
    radius_fit = float(np.clip((gripper.max_radius - radius) / _RADIUS_MARGIN, 0.0, 1.0))

    angles = np.linspace(0.0, 2 * np.pi, _SECTORS, endpoint=False)
    ring = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v  # (24, 3)
    heights = np.linspace(-0.4 * length, 0.4 * length, _RING_HEIGHTS)
    probes = [
        c + h * a + (radius + gap) * ring for gap in _RING_GAPS for h in heights
    ]  # rings around the handle
    clearance = float(np.mean(is_free(np.concatenate(probes))))

    d = np.asarray(surface_points, dtype=float) - c
    along = d @ a
    radial = d - along[:, None] * a
    r = np.linalg.norm(radial, axis=1)
    near = (np.abs(along) <= 0.5 * length) & (np.abs(r - radius) <= max(_SURFACE_BAND, 0.25 * radius))
    observed = 0.0
    if np.any(near):
        theta = np.arctan2(radial[near] @ v, radial[near] @ u)
        sector = np.floor((theta + np.pi) / (2 * np.pi) * _SECTORS).astype(int) % _SECTORS
        slab = np.clip(np.floor((along[near] / length + 0.5) * _SLICES).astype(int), 0, _SLICES - 1)
        observed = len(np.unique(sector * _SLICES + slab)) / float(_SECTORS * _SLICES)
    return HandleScore(float(support), radius_fit, clearance, float(observed), bool(reachable))
