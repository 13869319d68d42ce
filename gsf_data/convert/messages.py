"""The message stream every source yields, and the few field spellings that differ between
ROS 1, ROS 2 and the readers (mcap-ros2-support, mcap-ros1-support, rosbags)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

# Message types as "package/Name": ROS 2's "package/msg/Name" is folded onto it.
POINTCLOUD2 = "sensor_msgs/PointCloud2"
IMAGE = "sensor_msgs/Image"
COMPRESSED_IMAGE = "sensor_msgs/CompressedImage"
CAMERA_INFO = "sensor_msgs/CameraInfo"
TF_MESSAGE = "tf2_msgs/TFMessage"
ODOMETRY = "nav_msgs/Odometry"
MARKER_ARRAY = "visualization_msgs/MarkerArray"
HANDLED_TYPES = (
    POINTCLOUD2,
    IMAGE,
    COMPRESSED_IMAGE,
    CAMERA_INFO,
    TF_MESSAGE,
    ODOMETRY,
    MARKER_ARRAY,
)


def normalize_type(msgtype: str) -> str:
    """ "sensor_msgs/msg/PointCloud2" and "sensor_msgs/PointCloud2" -> "sensor_msgs/PointCloud2"."""
    parts = msgtype.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return f"{parts[0]}/{parts[2]}"
    return msgtype


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log: name, normalised message type, message count (None if unknown)."""

    topic: str
    msgtype: str
    count: int | None = None


@dataclass(frozen=True)
class LogMessage:
    """One message of a log, decoded only when `decode()` is called.

    log_time_ns: int64 ns the recorder stored it at; position: byte offset in the file of the
    record (or chunk) that held it, for error messages; None where the reader does not say.
    """

    topic: str
    msgtype: str
    log_time_ns: int
    decode: Callable[[], Any]
    position: int | None = None


def field(message: Any, *names: str) -> Any:
    """The first of `names` present on `message` (ROS 1 `K` vs ROS 2 `k` and the like)."""
    for name in names:
        if hasattr(message, name):
            return getattr(message, name)
    raise AttributeError(f"message has none of the fields {names}")


def time_ns(stamp: Any) -> int:
    """int64 ns of a ROS time (ROS 2 sec/nanosec, ROS 1 secs/nsecs, or a to_nsec() object)."""
    if hasattr(stamp, "sec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    if hasattr(stamp, "secs"):
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    if hasattr(stamp, "to_nsec"):
        return int(stamp.to_nsec())
    raise AttributeError(f"not a ROS time: {stamp!r}")


def stamp_ns(message: Any, log_time_ns: int) -> int:
    """The message's header stamp in ns, or the log time where the header is zero or absent."""
    header = getattr(message, "header", None)
    if header is None:
        return log_time_ns
    stamp = time_ns(header.stamp)
    return stamp if stamp > 0 else log_time_ns


def frame_id(message: Any) -> str:
    """header.frame_id without a leading '/' (ROS 1 tf names often carry one)."""
    return str(message.header.frame_id).lstrip("/")
