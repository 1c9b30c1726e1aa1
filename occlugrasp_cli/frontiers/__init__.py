"""Frontiers and occluded regions (Alg. 1): table plane, clusters, boxes, frontier faces, Gaussians."""

from .extract import (
    Frontier,
    FrontierError,
    FrontierOptions,
    FrontierSet,
    Region,
    extract_regions,
    frontier_set_from_dict,
    frontier_set_to_dict,
)
from .geometry import BOX_METHODS, OrientedBox, Plane, fit_box, fit_plane

__all__ = [
    "BOX_METHODS",
    "Frontier",
    "FrontierError",
    "FrontierOptions",
    "FrontierSet",
    "OrientedBox",
    "Plane",
    "Region",
    "extract_regions",
    "fit_box",
    "fit_plane",
    "frontier_set_from_dict",
    "frontier_set_to_dict",
]
