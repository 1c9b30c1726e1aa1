"""Mapping: TSDF fusion of posed depth frames, voxel classes, hidden space, workspace bounds, exports."""

from .fusion import FuseOptions, FuseResult, choose_voxel_size, fuse_session, session_bounds
from .shadow import ShadowMap
from .tsdf import FREE_TSDF, MAX_MAP_BYTES, Bounds, TsdfMap, check_map

__all__ = [
    "FREE_TSDF",
    "MAX_MAP_BYTES",
    "Bounds",
    "FuseOptions",
    "FuseResult",
    "ShadowMap",
    "TsdfMap",
    "check_map",
    "choose_voxel_size",
    "fuse_session",
    "session_bounds",
]
