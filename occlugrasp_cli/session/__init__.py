"""Sessions: rosbag2 (MCAP) recordings read as posed depth frames, and written by the simulator and recorder."""

from .bag import Bag, TopicInfo, Truncation, open_bag
from .depth import Intrinsics, decode_compressed_depth, decode_image
from .reader import DepthFrame, PoseTable, Session, SessionOptions, open_session
from .tf import TransformBuffer, TransformLookupError
from .writer import DEFAULT_TOPICS, SessionWriter

__all__ = [
    "DEFAULT_TOPICS",
    "Bag",
    "DepthFrame",
    "Intrinsics",
    "PoseTable",
    "Session",
    "SessionOptions",
    "SessionWriter",
    "TopicInfo",
    "TransformBuffer",
    "TransformLookupError",
    "Truncation",
    "decode_compressed_depth",
    "decode_image",
    "open_bag",
    "open_session",
]
