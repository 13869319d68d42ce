"""ROS 2 message definitions (.msg text, dependencies appended) of the types export-mcap writes.

MCAP's ros2msg schema encoding is the top-level definition followed by each dependency as
`MSG: package/Name` after a line of '=' signs, so readers without a ROS installation (Foxglove,
mcap-ros2-support) decode the messages.
"""

from __future__ import annotations

_SEPARATOR = "=" * 80

_TYPES: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/PointField": (
        "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
        "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
        "string name\nuint32 offset\nuint8 datatype\nuint32 count"
    ),
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nRegionOfInterest roi"
    ),
    "visualization_msgs/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 ADD=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
        "std_msgs/ColorRGBA[] colors\nstring text\nstring mesh_resource\n"
        "bool mesh_use_embedded_materials"
    ),
    "visualization_msgs/MarkerArray": "Marker[] markers",
}

_DEPENDENCIES: dict[str, tuple[str, ...]] = {
    "tf2_msgs/TFMessage": (
        "geometry_msgs/TransformStamped", "std_msgs/Header", "builtin_interfaces/Time",
        "geometry_msgs/Transform", "geometry_msgs/Vector3", "geometry_msgs/Quaternion",
    ),
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/PointField",
    ),
    "sensor_msgs/CompressedImage": ("std_msgs/Header", "builtin_interfaces/Time"),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/RegionOfInterest",
    ),
    "visualization_msgs/MarkerArray": (
        "visualization_msgs/Marker", "std_msgs/Header", "builtin_interfaces/Time",
        "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion",
        "geometry_msgs/Vector3", "std_msgs/ColorRGBA", "builtin_interfaces/Duration",
    ),
}  # fmt: skip


def schema_name(msgtype: str) -> str:
    """ "sensor_msgs/PointCloud2" -> "sensor_msgs/msg/PointCloud2" (the ROS 2 schema name)."""
    package, name = msgtype.split("/")
    return f"{package}/msg/{name}"


def definition(msgtype: str) -> str:
    """The ros2msg schema text of `msgtype` ("package/Name") with its dependencies."""
    parts = [_TYPES[msgtype]]
    for dependency in _DEPENDENCIES.get(msgtype, ()):
        parts += [_SEPARATOR, f"MSG: {dependency}", _TYPES[dependency]]
    return "\n".join(parts) + "\n"
