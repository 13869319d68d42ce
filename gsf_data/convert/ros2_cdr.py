"""Hand-written CDR readers for the ROS 2 messages a conversion reads most.

mcap-ros2-support decodes any message by walking its definition field by field and building a
Python object per nested type; for a MarkerArray (81 boxes: ~750 objects) or a PointCloud2
(whose 1-2 MB `data` it copies) that is most of the time conversion spends decoding. These
readers know their message's layout, read each run of fixed-size fields with one
`struct.unpack_from`, and return namedtuples with the same field names and values the generic
decoder gives (bool as bool, floats as Python floats, `uint8[]` as bytes), except that
PointCloud2 `data` is a memoryview on the message bytes: no copy.

`reader_for(schema_name, schema_text)` gives a reader only when the schema parses to exactly
the layout the reader was written for (`EXPECTED`); a reader raises `NotPlainCdr` for
anything but plain CDR (encapsulation kinds 0 and 1) and ValueError/struct.error for a
message shorter than its fields, so the caller can hand those to the generic decoder.

Wire format (CDR as ROS 2 writes it): a 4-byte encapsulation header (byte 1: 0 big-endian, 1
little-endian), then fields in order, each primitive aligned to its size counted from the end
of the header; strings and sequences are a uint32 count then the elements (strings: UTF-8
with a terminating NUL counted in the length).
"""

from __future__ import annotations

import struct
from collections import namedtuple
from collections.abc import Callable
from typing import Any

from gsf_data.convert.ros2_definitions import Layout, normalize_name, schema_layout

_new = tuple.__new__  # builds a namedtuple from a tuple without its Python-level __new__
Buffer = bytes | memoryview  # a message's bytes: MCAP messages come as views on their chunk

Time = namedtuple("Time", "sec nanosec")
Duration = namedtuple("Duration", "sec nanosec")
Header = namedtuple("Header", "stamp frame_id")
PointField = namedtuple("PointField", "name offset datatype count")
PointCloud2 = namedtuple(
    "PointCloud2",
    "header height width fields is_bigendian point_step row_step data is_dense",
)
CompressedImage = namedtuple("CompressedImage", "header format data")
Image = namedtuple("Image", "header height width encoding is_bigendian step data")
Vector3 = namedtuple("Vector3", "x y z")
Point = namedtuple("Point", "x y z")
Quaternion = namedtuple("Quaternion", "x y z w")
Pose = namedtuple("Pose", "position orientation")
ColorRGBA = namedtuple("ColorRGBA", "r g b a")
UVCoordinate = namedtuple("UVCoordinate", "u v")
MeshFile = namedtuple("MeshFile", "filename data")
# Marker as ROS 2 Humble and later define it (texture, UV coordinates, mesh file) ...
Marker = namedtuple(
    "Marker",
    "header ns id type action pose scale color lifetime frame_locked points colors "
    "texture_resource texture uv_coordinates text mesh_resource mesh_file "
    "mesh_use_embedded_materials",
)
# ... and as Foxy and Galactic (and gsf's export-mcap) do
MarkerFoxy = namedtuple(
    "MarkerFoxy",
    "header ns id type action pose scale color lifetime frame_locked points colors text "
    "mesh_resource mesh_use_embedded_materials",
)
MarkerArray = namedtuple("MarkerArray", "markers")
Transform = namedtuple("Transform", "translation rotation")
TransformStamped = namedtuple("TransformStamped", "header child_frame_id transform")
TFMessage = namedtuple("TFMessage", "transforms")


class NotPlainCdr(ValueError):
    """The message is not plain CDR (e.g. XCDR2, or a parameter list): decode it generically."""


class _Order:
    """The struct readers of one byte order ("<" little-endian, ">" big-endian)."""

    def __init__(self, order: str) -> None:
        def unpacker(fmt: str) -> Callable[[Any, int], tuple[Any, ...]]:
            return struct.Struct(order + fmt).unpack_from

        self.order = order
        self.u32 = unpacker("I")
        self.time = unpacker("iI")
        self.u32x2 = unpacker("II")
        self.f64x7 = unpacker("7d")
        # A marker from id to its points and colors counts: id, type, action (int32), pose and
        # scale (10 float64, 8-aligned: 4 pad bytes or none, by where the int32s start), color
        # (4 float32), lifetime (int32, uint32), frame_locked (bool), 3 pad bytes, the uint32
        # count of points and (valid only when that is 0) of colors.
        self.marker_body = {
            0: struct.Struct(order + "iii10d4fiI?3xII"),
            4: struct.Struct(order + "iii4x10d4fiI?3xII"),
        }
        self.point_field_tail = unpacker("IB")
        self.u8 = struct.Struct("B").unpack_from
        self.bool = struct.Struct("?").unpack_from

    def floats(self, kind: str, count: int) -> Callable[[Any, int], tuple[Any, ...]]:
        return struct.Struct(f"{self.order}{count}{kind}").unpack_from


_LITTLE, _BIG = _Order("<"), _Order(">")

# Offsets are absolute in the message bytes; CDR aligns relative to the end of the 4-byte
# header, so 4-byte alignment is absolute and 8-byte alignment means offset % 8 == 4.


def _a4(o: int) -> int:
    return o + (-o & 3)


def _a8(o: int) -> int:
    return o + ((4 - o) & 7)


def _order(buf: Buffer) -> _Order:
    if len(buf) < 4:
        raise ValueError(f"CDR message of {len(buf)} bytes; expected a 4-byte header")
    kind = buf[1]
    if kind > 1 or buf[0] != 0:
        raise NotPlainCdr(f"encapsulation kind {buf[0]}.{kind}")
    return _LITTLE if kind == 1 else _BIG


def _string(c: _Order, buf: Buffer, o: int) -> tuple[str, int]:
    o += -o & 3
    (n,) = c.u32(buf, o)
    end = o + 4 + n
    if end > len(buf):
        raise ValueError("string runs past the end of the message")
    # serializers write "" as length 0 or 1 (just the NUL); both read as the generic reader
    return (str(buf[o + 4 : end - 1], "utf-8") if n > 1 else ""), end


def _bytes(c: _Order, buf: Buffer, o: int) -> tuple[bytes, int]:
    """A uint8[] sequence as bytes (a copy, as the generic reader makes)."""
    o = _a4(o)
    (n,) = c.u32(buf, o)
    o += 4
    if o + n > len(buf):
        raise ValueError("uint8[] runs past the end of the message")
    return bytes(buf[o : o + n]), o + n


def _header(c: _Order, buf: Buffer, o: int) -> tuple[Header, int]:
    o += -o & 3
    stamp = _new(Time, c.time(buf, o))
    frame_id, o = _string(c, buf, o + 8)
    return _new(Header, (stamp, frame_id)), o


def _count(c: _Order, buf: Buffer, o: int) -> tuple[int, int]:
    o = _a4(o)
    return c.u32(buf, o)[0], o + 4


def _float_records(
    c: _Order, buf: Buffer, o: int, kind: str, width: int, record: type, align: int
) -> tuple[list[Any], int]:
    """A sequence of records of `width` floats ("d" float64, "f" float32) each."""
    n, o = _count(c, buf, o)
    if not n:
        return [], o  # no element, so no alignment (as the generic reader)
    if align == 8:
        o = _a8(o)
    values = c.floats(kind, n * width)(buf, o)
    o += n * width * (8 if kind == "d" else 4)
    return [_new(record, values[i : i + width]) for i in range(0, n * width, width)], o


def read_point_cloud2(data: Buffer) -> PointCloud2:
    """sensor_msgs/PointCloud2; its `data` is a memoryview on the message's point bytes."""
    c = _order(data)
    header, o = _header(c, data, 4)
    o = _a4(o)
    height, width = c.u32x2(data, o)
    n, o = _count(c, data, o + 8)
    fields = []
    for _ in range(n):
        name, o = _string(c, data, o)
        o = _a4(o)
        offset, datatype = c.point_field_tail(data, o)
        o = _a4(o + 5)
        (count,) = c.u32(data, o)
        o += 4
        fields.append(_new(PointField, (name, offset, datatype, count)))
    (is_bigendian,) = c.bool(data, o)
    o = _a4(o + 1)
    point_step, row_step = c.u32x2(data, o)
    n, o = _count(c, data, o + 8)
    if o + n > len(data):
        raise ValueError("PointCloud2 data runs past the end of the message")
    points = memoryview(data)[o : o + n]
    (is_dense,) = c.bool(data, o + n)
    return _new(
        PointCloud2,
        (header, height, width, fields, is_bigendian, point_step, row_step, points, is_dense),
    )


def read_compressed_image(data: Buffer) -> CompressedImage:
    """sensor_msgs/CompressedImage."""
    c = _order(data)
    header, o = _header(c, data, 4)
    fmt, o = _string(c, data, o)
    payload, _ = _bytes(c, data, o)
    return _new(CompressedImage, (header, fmt, payload))


def read_image(data: Buffer) -> Image:
    """sensor_msgs/Image (`is_bigendian` is a uint8 there, so an int, as the generic reader)."""
    c = _order(data)
    header, o = _header(c, data, 4)
    o = _a4(o)
    height, width = c.u32x2(data, o)
    encoding, o = _string(c, data, o + 8)
    (is_bigendian,) = c.u8(data, o)
    o = _a4(o + 1)
    (step,) = c.u32(data, o)
    payload, _ = _bytes(c, data, o + 4)
    return _new(Image, (header, height, width, encoding, is_bigendian, step, payload))


def _marker(c: _Order, buf: Buffer, o: int, humble: bool) -> tuple[Any, int]:
    header, o = _header(c, buf, o)
    ns, o = _string(c, buf, o)
    o += -o & 3
    body = c.marker_body[o & 4]
    v = body.unpack_from(buf, o)
    pose = _new(Pose, (_new(Point, v[3:6]), _new(Quaternion, v[6:10])))
    scale, color, lifetime = (
        _new(Vector3, v[10:13]),
        _new(ColorRGBA, v[13:17]),
        _new(Duration, v[17:19]),
    )
    if v[20] == 0 and v[21] == 0:  # no points, no colors: the usual marker
        points: list[Any] = []
        colors: list[Any] = []
        o += body.size
    else:
        o += body.size - 8  # back to the points count
        points, o = _float_records(c, buf, o, "d", 3, Point, 8)
        colors, o = _float_records(c, buf, o, "f", 4, ColorRGBA, 4)
    if humble:
        texture_resource, o = _string(c, buf, o)
        texture_header, o = _header(c, buf, o)
        texture_format, o = _string(c, buf, o)
        texture_data, o = _bytes(c, buf, o)
        texture = _new(CompressedImage, (texture_header, texture_format, texture_data))
        uv_coordinates, o = _float_records(c, buf, o, "f", 2, UVCoordinate, 4)
    text, o = _string(c, buf, o)
    mesh_resource, o = _string(c, buf, o)
    if humble:
        filename, o = _string(c, buf, o)
        mesh_data, o = _bytes(c, buf, o)
        mesh_file = _new(MeshFile, (filename, mesh_data))
    (embedded,) = c.bool(buf, o)
    o += 1
    head = (header, ns, v[0], v[1], v[2], pose, scale, color, lifetime, v[19])
    if humble:
        tail = (points, colors, texture_resource, texture, uv_coordinates, text, mesh_resource)
        return _new(Marker, (*head, *tail, mesh_file, embedded)), o
    return _new(MarkerFoxy, (*head, points, colors, text, mesh_resource, embedded)), o


def _marker_array_reader(humble: bool) -> Callable[[Buffer], MarkerArray]:
    def read_marker_array(data: Buffer) -> MarkerArray:
        """visualization_msgs/MarkerArray."""
        c = _order(data)
        n, o = _count(c, data, 4)
        markers = []
        for _ in range(n):
            marker, o = _marker(c, data, o, humble)
            markers.append(marker)
        return _new(MarkerArray, (markers,))

    return read_marker_array


def read_tf_message(data: Buffer) -> TFMessage:
    """tf2_msgs/TFMessage."""
    c = _order(data)
    n, o = _count(c, data, 4)
    transforms = []
    for _ in range(n):
        header, o = _header(c, data, o)
        child, o = _string(c, data, o)
        o = _a8(o)
        v = c.f64x7(data, o)
        o += 56
        transform = _new(Transform, (_new(Vector3, v[0:3]), _new(Quaternion, v[3:7])))
        transforms.append(_new(TransformStamped, (header, child, transform)))
    return _new(TFMessage, (transforms,))


# The layouts the readers are written for, as .msg text: each type's fields (constants and
# comments aside, which do not reach the wire), then `_schema` appends the dependencies.
_FIELDS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "sensor_msgs/PointField": "string name\nuint32 offset\nuint8 datatype\nuint32 count",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
}
_MARKER_HEAD = (
    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
    "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
    "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
    "std_msgs/ColorRGBA[] colors\n"
)
_MARKER_FOXY = _MARKER_HEAD + "string text\nstring mesh_resource\nbool mesh_use_embedded_materials"
_MARKER_HUMBLE = _MARKER_HEAD + (
    "string texture_resource\nsensor_msgs/CompressedImage texture\n"
    "visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n"
    "visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials"
)
_HEADER_TYPES = ("std_msgs/Header", "builtin_interfaces/Time")
_MARKER_TYPES = (
    *_HEADER_TYPES,
    "geometry_msgs/Pose",
    "geometry_msgs/Point",
    "geometry_msgs/Quaternion",
    "geometry_msgs/Vector3",
    "std_msgs/ColorRGBA",
    "builtin_interfaces/Duration",
)


def _schema(fields: str, *dependencies: str | tuple[str, str]) -> str:
    """A ros2msg schema: `fields`, then each dependency (a name in _FIELDS, or (name, fields))."""
    sections = [fields]
    for dependency in dependencies:
        name, text = (
            (dependency, _FIELDS[dependency]) if isinstance(dependency, str) else dependency
        )
        sections.append(f"{'=' * 80}\nMSG: {name}\n{text}")
    return "\n".join(sections) + "\n"


_READERS: dict[str, list[tuple[str, Callable[[Buffer], Any]]]] = {
    "sensor_msgs/PointCloud2": [
        (
            _schema(
                "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
                "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\n"
                "bool is_dense",
                *_HEADER_TYPES,
                "sensor_msgs/PointField",
            ),
            read_point_cloud2,
        )
    ],
    "sensor_msgs/CompressedImage": [
        (_schema(_FIELDS["sensor_msgs/CompressedImage"], *_HEADER_TYPES), read_compressed_image)
    ],
    "sensor_msgs/Image": [
        (
            _schema(
                "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                "uint8 is_bigendian\nuint32 step\nuint8[] data",
                *_HEADER_TYPES,
            ),
            read_image,
        )
    ],
    "visualization_msgs/MarkerArray": [
        (
            _schema(
                "visualization_msgs/Marker[] markers",
                ("visualization_msgs/Marker", _MARKER_FOXY),
                *_MARKER_TYPES,
            ),
            _marker_array_reader(humble=False),
        ),
        (
            _schema(
                "visualization_msgs/Marker[] markers",
                ("visualization_msgs/Marker", _MARKER_HUMBLE),
                *_MARKER_TYPES,
                "sensor_msgs/CompressedImage",
                "visualization_msgs/UVCoordinate",
                "visualization_msgs/MeshFile",
            ),
            _marker_array_reader(humble=True),
        ),
    ],
    "tf2_msgs/TFMessage": [
        (
            _schema(
                "geometry_msgs/TransformStamped[] transforms",
                "geometry_msgs/TransformStamped",
                *_HEADER_TYPES,
                "geometry_msgs/Transform",
                "geometry_msgs/Vector3",
                "geometry_msgs/Quaternion",
            ),
            read_tf_message,
        )
    ],
}


def _expected() -> dict[str, list[tuple[Layout, Callable[[Buffer], Any]]]]:
    expected: dict[str, list[tuple[Layout, Callable[[Buffer], Any]]]] = {}
    for name, variants in _READERS.items():
        for text, reader in variants:
            found = schema_layout(name, text)
            assert found is not None, f"{name}: the expected schema does not parse"
            expected.setdefault(name, []).append((found, reader))
    return expected


# message type -> [(layout, its reader)]: a schema must have one of these layouts exactly
EXPECTED = _expected()


def reader_for(schema_name: str, schema_text: str) -> Callable[[Buffer], Any] | None:
    """The hand-written reader of a ros2msg schema, or None unless its layout is one we read."""
    variants = EXPECTED.get(normalize_name(schema_name))
    if not variants:
        return None
    found = schema_layout(schema_name, schema_text)
    return next((reader for expected, reader in variants if expected == found), None)
