"""The rosbridge protocol (rosbridge_suite's WebSocket JSON): ROS 2 messages as JSON, for the
robot backend and the simulator's server (docs/notes/rosbridge.md).

The package's API is :mod:`.messages`' (its ``__all__``), re-exported here name by name.
"""

from . import messages
from .messages import MessageError as MessageError
from .messages import camera_info as camera_info
from .messages import depth_image as depth_image
from .messages import depth_of as depth_of
from .messages import intrinsics_of as intrinsics_of
from .messages import joint_state as joint_state
from .messages import joints_of as joints_of
from .messages import stamp_of as stamp_of
from .messages import tf_message as tf_message
from .messages import time as time
from .messages import transforms_of as transforms_of

__all__ = messages.__all__
