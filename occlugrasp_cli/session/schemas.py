"""ROS 2 message definitions (``ros2msg`` text, as ``ros2 bag record`` stores them in MCAP schemas).

Only the types occlugrasp writes are here; reading uses whatever definition the recording carries.
A schema's text is the type's own definition followed by each dependency after a line of ``=``
and ``MSG: pkg/msg/Type`` (the layout rosbag2's MCAP storage plugin writes).
"""

from __future__ import annotations

__all__ = [
    "CAMERA_INFO",
    "COMPRESSED_IMAGE",
    "GRIPPER_COMMAND",
    "IMAGE",
    "JOINT_STATE",
    "JOINT_TRAJECTORY",
    "STRING",
    "TF_MESSAGE",
    "schema_text",
]

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
GRIPPER_COMMAND = "control_msgs/msg/GripperCommand"

_DEFS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/msg/Duration": "int32 sec\nuint32 nanosec\n",
    "trajectory_msgs/msg/JointTrajectoryPoint": (
        "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\nfloat64[] effort\n"
        "builtin_interfaces/Duration time_from_start\n"
    ),
    "trajectory_msgs/msg/JointTrajectory": (
        "std_msgs/Header header\nstring[] joint_names\nJointTrajectoryPoint[] points\n"
    ),
    "control_msgs/msg/GripperCommand": "float64 position\nfloat64 max_effort\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/msg/String": "string data\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
    ),
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/msg/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/msg/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
        "RegionOfInterest roi\n"
    ),
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    ),
}

_DEPS: dict[str, tuple[str, ...]] = {
    "std_msgs/msg/Header": ("builtin_interfaces/msg/Time",),
    "geometry_msgs/msg/Transform": ("geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"),
    "geometry_msgs/msg/TransformStamped": ("std_msgs/msg/Header", "geometry_msgs/msg/Transform"),
    "tf2_msgs/msg/TFMessage": ("geometry_msgs/msg/TransformStamped",),
    "sensor_msgs/msg/Image": ("std_msgs/msg/Header",),
    "sensor_msgs/msg/CompressedImage": ("std_msgs/msg/Header",),
    "sensor_msgs/msg/CameraInfo": ("std_msgs/msg/Header", "sensor_msgs/msg/RegionOfInterest"),
    "sensor_msgs/msg/JointState": ("std_msgs/msg/Header",),
    "trajectory_msgs/msg/JointTrajectoryPoint": ("builtin_interfaces/msg/Duration",),
    "trajectory_msgs/msg/JointTrajectory": (
        "std_msgs/msg/Header",
        "trajectory_msgs/msg/JointTrajectoryPoint",
    ),
}


def _closure(name: str, seen: list[str]) -> None:
    for dep in _DEPS.get(name, ()):
        if dep not in seen:
            seen.append(dep)
            _closure(dep, seen)


def schema_text(name: str) -> str:
    """The full ``ros2msg`` schema text of a message type, dependencies included."""
    if name not in _DEFS:
        raise KeyError(name)
    deps: list[str] = []
    _closure(name, deps)
    parts = [_DEFS[name]]
    for dep in deps:
        parts.append("=" * 80 + f"\nMSG: {dep}\n" + _DEFS[dep])
    return "".join(parts)
