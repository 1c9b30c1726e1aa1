"""The parameters of handle detection (:func:`.handles.detect_handles`) and its error."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from .. import checks
from ..errors import OcclugraspError

__all__ = ["HandleError", "HandleOptions"]


class HandleError(OcclugraspError):
    """Handle detection asked for with impossible options or malformed input arrays."""


# Options that are lengths > 0 [m].
_LENGTHS = (
    "target_radius",
    "radius_error",
    "handle_gap",
    "alignment_dist",
    "alignment_radius",
    "neighbourhood_radius",
    "max_radius",
    "clearance_step",
    "max_circle_rms",
    "min_length",
    "max_length",
    "min_shell_radius",
    "behind_depth",
)
# Counts with their least valid value.
_COUNTS = (
    ("runs", 1),
    ("min_inliers", 1),
    ("samples", 1),
    ("min_neighbours", 3),
    ("curvature_points", 1),
    ("clearance_max_gap", 1),
    ("clearance_min_inside", 0),
    ("clearance_points", None),
    ("max_neighbours", None),
    ("circle_iterations", None),
)
_QUADRIC_COEFFICIENTS = 10  # a neighbourhood needs at least this many points to fit a quadric


@dataclass(frozen=True)
class HandleOptions:
    """Parameters of :func:`.handles.detect_handles` (its docstring names the steps). Lengths [m],
    angles [rad]; counts are numbers of points or shells. The paper's values are the defaults except
    where a line says otherwise; ``docs/handles.md`` has the measurements behind each deviation.

    Attributes:
        target_radius: r*, the handle radius searched for (paper).
        radius_error: e, the radius tolerance around r* (paper).
        handle_gap: width of the free ring the fingers close through (paper 0.002: TSDF clouds' point spacing).
        runs: most handles reported (paper).
        min_inliers: fewest aligned shells that make a handle (paper).
        alignment_dist: d, largest distance of a shell centre from a handle's axis line (paper).
        alignment_orient: o, sine of the largest axis deviation of an aligned shell (paper).
        alignment_radius: ρ_r, largest radius difference of an aligned shell (paper).
        samples: surface points drawn as neighbourhood centres (paper).
        neighbourhood_radius: radius of each sample's neighbourhood (paper).
        min_neighbours: fewest points a neighbourhood needs (paper).
        max_radius: widest shell the Panda's 8 cm opening goes around.
        curvature_points: neighbourhood points whose curvature is measured (paper).
        max_fit_points: points of a neighbourhood fitted, drawn at random (enough for 10 coefficients).
        clearance_step: growth step of the clearance ring (original code).
        clearance_max_gap: a ring is free with fewer points than this in it (original code).
        clearance_min_inside: a shell needs more points than this inside the ring (original 40: sparse TSDF clouds).
        clearance_points: nearest points of a shell the clearance test reads (memory bound).
        convex_only: with normals, the axis must lie behind the surface (rejects pipes' insides, corners).
        flat_normals: with normals, a neighbourhood whose fitted points' unit normals agree so well
            that 1 − |their mean| is below this is flat and gets no quadric (speed; 0 = fit all).
        thin_voxel: cube side of the mean-per-cube thinning first applied (0 = none): speed, density-free counts.
        max_neighbours: nearest points gathered per neighbourhood (a 4 mm-thinned 2.5 cm disc holds ~120).
        circle_iterations: Gauss-Newton steps after Kåsa's circle fit (Kåsa shrinks short arcs' radii).
        max_circle_rms: largest RMS distance of a patch to its circle (rejects rounded box edges).
        min_normal_fit: with normals, least mean cosine between normals and radial directions (same).
        min_length: shorter handles (rims, caps, stubs) are consumed, not reported.
        max_length: longer handles are consumed, not reported: no object a hand lifts by one grip
            is held by a cylinder so long, but a board's front edge or a rail, rounded by the map,
            passes every other test (a shelf board's edge between its walls, 46 cm).
        min_shell_radius: smallest shell radius (paper r* − e: coarse voxels fit thin handles small).
        min_arc: least arc of its axis a shell's surface spans (rejects TSDF-rounded silhouette edges).
        mapped_min_arc: ``min_arc`` when a free-space lookup is given (step 6 then rejects those edges).
        min_free_behind: least share of free probes behind a handle, with a free-space lookup (0 = no test).
        behind_depth: how deep behind a handle's far surface the free-space probes reach.
    """

    target_radius: float = 0.035
    radius_error: float = 0.025
    handle_gap: float = 0.006
    runs: int = 5
    min_inliers: int = 4
    alignment_dist: float = 0.005
    alignment_orient: float = 0.3
    alignment_radius: float = 0.003
    samples: int = 5000
    neighbourhood_radius: float = 0.025
    min_neighbours: int = 10
    max_radius: float = 0.04
    curvature_points: int = 50
    max_fit_points: int = 64
    clearance_step: float = 0.001
    clearance_max_gap: int = 5
    clearance_min_inside: int = 20
    clearance_points: int = 1024
    convex_only: bool = True
    thin_voxel: float = 0.004
    flat_normals: float = 0.002
    max_neighbours: int = 128
    circle_iterations: int = 3
    max_circle_rms: float = 0.0015
    min_normal_fit: float = 0.9
    min_length: float = 0.05
    max_length: float = 0.30
    min_shell_radius: float = 0.0075
    min_arc: float = math.radians(110.0)
    mapped_min_arc: float = 0.0
    min_free_behind: float = 0.05
    behind_depth: float = 0.04

    def __post_init__(self) -> None:
        for name in _LENGTHS:
            checks.number(getattr(self, name), f"handle option {name}", HandleError, gt=0, unit="m")
        checks.number(
            self.thin_voxel, "handle option thin_voxel (0 = no thinning)", HandleError, ge=0, unit="m"
        )
        checks.number(
            self.flat_normals,
            "handle option flat_normals (0 = fit every neighbourhood)",
            HandleError,
            ge=0,
            lt=1,
        )
        checks.number(
            self.alignment_orient, "handle option alignment_orient (a sine)", HandleError, gt=0, le=1
        )
        checks.number(self.min_normal_fit, "handle option min_normal_fit (a cosine)", HandleError, gt=0)
        for name in ("min_arc", "mapped_min_arc"):
            what = f"handle option {name} (0 = no test)"
            checks.number(getattr(self, name), what, HandleError, ge=0, le=2 * math.pi, unit="rad")
        checks.number(
            self.min_free_behind, "handle option min_free_behind (0 = no test)", HandleError, ge=0, le=1
        )
        for name, low in _COUNTS:
            checks.integer(getattr(self, name), f"handle option {name}", HandleError, ge=low)
        fit_low = max(self.min_neighbours, _QUADRIC_COEFFICIENTS)
        checks.integer(self.max_fit_points, "handle option max_fit_points", HandleError, ge=fit_low)
        checks.flag(self.convex_only, "handle option convex_only", HandleError)
        if self.min_radius <= 0:
            raise HandleError(
                f"handle option radius_error must be below target_radius = {self.target_radius} m "
                f"(the smallest radius r* - e = {self.min_radius:.4g} m), got {self.radius_error!r}"
            )
        if self.max_radius <= self.min_radius:
            raise HandleError(
                "handle option max_radius must be above target_radius - radius_error = "
                f"{self.min_radius:.4g} m, got {self.max_radius!r}"
            )
        if self.max_length <= self.min_length:
            raise HandleError(
                f"handle option max_length must be above min_length = {self.min_length} m, "
                f"got {self.max_length!r}"
            )
        if self.min_shell_radius >= self.max_radius:
            raise HandleError(
                f"handle option min_shell_radius must be below max_radius = {self.max_radius} m, "
                f"got {self.min_shell_radius!r}"
            )

    @property
    def min_radius(self) -> float:
        """Smallest shell radius r* − e [m]."""
        return self.target_radius - self.radius_error

    @property
    def clearance_limit(self) -> float:
        """Largest ring radius tried by the clearance test [m]: min(r* + e, max_radius)."""
        return min(self.target_radius + self.radius_error, self.max_radius)

    def params(self) -> dict[str, Any]:
        """The options as JSON-ready cache parameters."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
