"""The table under the objects, found on a fused surface as Alg. 1 searches for it: :func:`table_plane`."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..frontiers.geometry import Plane

__all__ = ["table_plane"]

_TABLE_VOXEL = 0.01  # [m] voxel_down_sample's voxel before the table search: fewer points for RANSAC
_TABLE_LEAST_POINTS = 30  # fewer points left after thinning: no table


def table_plane(points: NDArray[np.float64], rng: np.random.Generator) -> Plane | None:
    """The table of a fused surface (N, 3) [m] by Alg. 1's table search, or None.

    The search (:func:`~occlugrasp_cli.frontiers.extract.find_table`, default
    :class:`~occlugrasp_cli.frontiers.FrontierOptions`, z up) runs on the surface thinned by
    open3d's ``voxel_down_sample`` at ``_TABLE_VOXEL``: one mean point per voxel of a grid anchored
    half a voxel below the cloud's lowest corner. That is not Alg. 1's own voxel-mean filter (world-aligned cells
    of its options' size), so the points, and the plane found, may differ slightly from Alg. 1's.
    None when fewer than ``_TABLE_LEAST_POINTS`` points are left or no table is found.
    """
    import open3d as o3d

    from ..frontiers import FrontierOptions
    from ..frontiers.extract import find_table

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    pts = np.asarray(cloud.voxel_down_sample(_TABLE_VOXEL).points)
    if len(pts) < _TABLE_LEAST_POINTS:
        return None
    return find_table(pts, FrontierOptions(), rng, np.array([0.0, 0.0, 1.0]))
