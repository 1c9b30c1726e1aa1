"""Mapping: TSDF fusion of posed depth frames, voxel classes, workspace bounds, exports."""

from .fusion import FuseOptions, FuseResult, choose_voxel_size, fuse_session, session_bounds
from .tsdf import FREE_TSDF, MAX_MAP_BYTES, Bounds, TsdfMap

__all__ = [
    "FREE_TSDF",
    "MAX_MAP_BYTES",
    "Bounds",
    "FuseOptions",
    "FuseResult",
    "TsdfMap",
    "choose_voxel_size",
    "fuse_session",
    "session_bounds",
]
