"""The hand-written ROS 2 CDR readers give what mcap-ros2-support's generic decoder gives.

Messages are drawn by hypothesis, serialised by rosbags (a third implementation) in either
byte order with the Foxy or Humble definitions, and decoded both ways; strings of every
length move the alignment padding of what follows them.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from gsf_data.convert import ros2_cdr
from gsf_data.convert.pointcloud2 import decode_cloud, encode_points
from gsf_data.convert.ros2_definitions import schema_layout
from gsf_data.convert.sources.mcap_source import _with_fast_path
from gsf_data.geometry.quaternion import quaternion_to_matrix, quaternions_to_matrices

STORES = {"foxy": get_typestore(Stores.ROS2_FOXY), "humble": get_typestore(Stores.ROS2_HUMBLE)}
TYPES = (
    "sensor_msgs/msg/PointCloud2",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/Image",
    "visualization_msgs/msg/MarkerArray",
    "tf2_msgs/msg/TFMessage",
)


def _definition(store: str, typename: str) -> str:
    return STORES[store].generate_msgdef(typename, ros_version=2)[0]


def _generic(typename: str, text: str):
    schema = Schema(id=1, name=typename, encoding="ros2msg", data=text.encode())
    return DecoderFactory().decoder_for("cdr", schema)


def plain(value):
    """Nested dicts/lists/bytes of a decoded message, whichever decoder made it."""
    if hasattr(value, "_fields"):  # our namedtuples
        return {name: plain(getattr(value, name)) for name in value._fields}
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, bytes | memoryview):
        return bytes(value)
    if hasattr(type(value), "__slots__") and not isinstance(value, str | int | float):
        return {name: plain(getattr(value, name)) for name in type(value).__slots__}
    return value


# ---- messages drawn with rosbags' classes ---------------------------------------------------

text = st.text(st.characters(exclude_categories=("Cs",)), max_size=9)
int32 = st.integers(-(2**31), 2**31 - 1)
uint32 = st.integers(0, 2**32 - 1)
float64 = st.floats(allow_nan=False)
float32 = st.floats(allow_nan=False, width=32)
payload = st.binary(max_size=40).map(lambda b: np.frombuffer(b, dtype=np.uint8))


def _t(ts, name: str):
    return ts.types[name]


@st.composite
def headers(draw, ts):
    stamp = _t(ts, "builtin_interfaces/msg/Time")(sec=draw(int32), nanosec=draw(uint32))
    return _t(ts, "std_msgs/msg/Header")(stamp=stamp, frame_id=draw(text))


@st.composite
def point_clouds(draw, ts):
    field = _t(ts, "sensor_msgs/msg/PointField")
    fields = draw(
        st.lists(
            st.builds(field, name=text, offset=uint32, datatype=st.integers(0, 255), count=uint32),
            max_size=4,
        )
    )
    return _t(ts, "sensor_msgs/msg/PointCloud2")(
        header=draw(headers(ts)),
        height=draw(uint32),
        width=draw(uint32),
        fields=fields,
        is_bigendian=draw(st.booleans()),
        point_step=draw(uint32),
        row_step=draw(uint32),
        data=draw(payload),
        is_dense=draw(st.booleans()),
    )


@st.composite
def compressed_images(draw, ts):
    return _t(ts, "sensor_msgs/msg/CompressedImage")(
        header=draw(headers(ts)), format=draw(text), data=draw(payload)
    )


@st.composite
def images(draw, ts):
    return _t(ts, "sensor_msgs/msg/Image")(
        header=draw(headers(ts)),
        height=draw(uint32),
        width=draw(uint32),
        encoding=draw(text),
        is_bigendian=draw(st.integers(0, 255)),
        step=draw(uint32),
        data=draw(payload),
    )


@st.composite
def marker_arrays(draw, ts, humble: bool):
    point = _t(ts, "geometry_msgs/msg/Point")
    color = _t(ts, "std_msgs/msg/ColorRGBA")
    points = st.builds(point, x=float64, y=float64, z=float64)
    colors = st.builds(color, r=float32, g=float32, b=float32, a=float32)
    markers = []
    for _ in range(draw(st.integers(0, 3))):
        fields = {
            "header": draw(headers(ts)),
            "ns": draw(text),
            "id": draw(int32),
            "type": draw(int32),
            "action": draw(int32),
            "pose": _t(ts, "geometry_msgs/msg/Pose")(
                position=draw(points),
                orientation=_t(ts, "geometry_msgs/msg/Quaternion")(
                    x=draw(float64), y=draw(float64), z=draw(float64), w=draw(float64)
                ),
            ),
            "scale": _t(ts, "geometry_msgs/msg/Vector3")(
                x=draw(float64), y=draw(float64), z=draw(float64)
            ),
            "color": draw(colors),
            "lifetime": _t(ts, "builtin_interfaces/msg/Duration")(
                sec=draw(int32), nanosec=draw(uint32)
            ),
            "frame_locked": draw(st.booleans()),
            "points": draw(st.lists(points, max_size=2)),
            "colors": draw(st.lists(colors, max_size=2)),
            "text": draw(text),
            "mesh_resource": draw(text),
            "mesh_use_embedded_materials": draw(st.booleans()),
        }
        if humble:
            uv = _t(ts, "visualization_msgs/msg/UVCoordinate")
            fields |= {
                "texture_resource": draw(text),
                "texture": draw(compressed_images(ts)),
                "uv_coordinates": draw(st.lists(st.builds(uv, u=float32, v=float32), max_size=2)),
                "mesh_file": _t(ts, "visualization_msgs/msg/MeshFile")(
                    filename=draw(text), data=draw(payload)
                ),
            }
        markers.append(_t(ts, "visualization_msgs/msg/Marker")(**fields))
    return _t(ts, "visualization_msgs/msg/MarkerArray")(markers=markers)


@st.composite
def tf_messages(draw, ts):
    transforms = []
    for _ in range(draw(st.integers(0, 3))):
        vector = _t(ts, "geometry_msgs/msg/Vector3")(
            x=draw(float64), y=draw(float64), z=draw(float64)
        )
        rotation = _t(ts, "geometry_msgs/msg/Quaternion")(
            x=draw(float64), y=draw(float64), z=draw(float64), w=draw(float64)
        )
        transforms.append(
            _t(ts, "geometry_msgs/msg/TransformStamped")(
                header=draw(headers(ts)),
                child_frame_id=draw(text),
                transform=_t(ts, "geometry_msgs/msg/Transform")(
                    translation=vector, rotation=rotation
                ),
            )
        )
    return _t(ts, "tf2_msgs/msg/TFMessage")(transforms=transforms)


@st.composite
def messages(draw):
    """(typename, ros2msg schema text, CDR bytes) of one drawn message."""
    store = draw(st.sampled_from(sorted(STORES)))
    ts = STORES[store]
    typename = draw(st.sampled_from(TYPES))
    strategy = {
        "sensor_msgs/msg/PointCloud2": point_clouds(ts),
        "sensor_msgs/msg/CompressedImage": compressed_images(ts),
        "sensor_msgs/msg/Image": images(ts),
        "visualization_msgs/msg/MarkerArray": marker_arrays(ts, humble=store == "humble"),
        "tf2_msgs/msg/TFMessage": tf_messages(ts),
    }[typename]
    message = draw(strategy)
    little = draw(st.booleans())
    data = bytes(ts.serialize_cdr(message, typename, little_endian=little))
    return typename, _definition(store, typename), data


@settings(max_examples=300, deadline=None)
@given(messages())
def test_readers_match_the_generic_decoder(drawn):
    typename, text_, data = drawn
    reader = ros2_cdr.reader_for(typename, text_)
    assert reader is not None
    assert plain(reader(data)) == plain(_generic(typename, text_)(data))


def test_point_cloud_data_is_a_view_on_the_message():
    fields, step, packed = encode_points({"x": np.arange(5, dtype=np.float32)})
    ts = STORES["humble"]
    field = _t(ts, "sensor_msgs/msg/PointField")
    message = _t(ts, "sensor_msgs/msg/PointCloud2")(
        header=_t(ts, "std_msgs/msg/Header")(
            stamp=_t(ts, "builtin_interfaces/msg/Time")(sec=1, nanosec=2), frame_id="l"
        ),
        height=1,
        width=5,
        fields=[field(name=f.name, offset=f.offset, datatype=f.datatype, count=1) for f in fields],
        is_bigendian=False,
        point_step=step,
        row_step=5 * step,
        data=np.frombuffer(packed, dtype=np.uint8),
        is_dense=True,
    )
    data = bytes(ts.serialize_cdr(message, "sensor_msgs/msg/PointCloud2"))
    decoded = ros2_cdr.read_point_cloud2(data)
    assert isinstance(decoded.data, memoryview) and decoded.data.obj is data
    assert bytes(decoded.data) == packed


@pytest.mark.parametrize("big_endian", [False, True])
def test_decoded_cloud_is_the_same_through_either_decoder(big_endian):
    rng = np.random.default_rng(0)
    columns = {
        "x": rng.normal(size=50).astype(np.float32),
        "y": rng.normal(size=50).astype(np.float32),
        "z": rng.normal(size=50).astype(np.float32),
        "intensity": rng.uniform(size=50).astype(np.float32),
        "ring": rng.integers(0, 32, size=50).astype(np.uint16),
    }
    fields, step, packed = encode_points(columns, big_endian=big_endian, point_step=24)
    ts = STORES["foxy"]
    field = _t(ts, "sensor_msgs/msg/PointField")
    message = _t(ts, "sensor_msgs/msg/PointCloud2")(
        header=_t(ts, "std_msgs/msg/Header")(
            stamp=_t(ts, "builtin_interfaces/msg/Time")(sec=1, nanosec=2), frame_id="lidar"
        ),
        height=2,
        width=25,
        fields=[field(name=f.name, offset=f.offset, datatype=f.datatype, count=1) for f in fields],
        is_bigendian=big_endian,
        point_step=step,
        row_step=25 * step,
        data=np.frombuffer(packed, dtype=np.uint8),
        is_dense=True,
    )
    typename = "sensor_msgs/msg/PointCloud2"
    data = bytes(ts.serialize_cdr(message, typename, little_endian=not big_endian))
    fast = decode_cloud(ros2_cdr.read_point_cloud2(data), "t")
    slow = decode_cloud(_generic(typename, _definition("foxy", typename))(data), "t")
    for name in ("xyz", "intensity", "ring"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name))
    np.testing.assert_array_equal(fast.xyz[:, 0], columns["x"])


# ---- which schemas get a reader ------------------------------------------------------------


def test_schemas_of_every_ros2_distribution_get_a_reader():
    for store in (Stores.ROS2_FOXY, Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY, Stores.ROS2_KILTED):
        ts = get_typestore(store)
        for typename in TYPES:
            text_ = ts.generate_msgdef(typename, ros_version=2)[0]
            assert ros2_cdr.reader_for(typename, text_) is not None, (store, typename)


def test_comments_constants_and_defaults_do_not_change_the_layout():
    text_ = _definition("humble", "sensor_msgs/msg/CompressedImage")
    decorated = (
        "# a comment line\nuint8 FORMAT_JPEG = 1   # constant with spaces\n"
        + text_.replace("string format", "string format 'jpeg'  # default value, comment")
        .replace("int32 sec", "int32 sec\t# seconds")
        .replace("std_msgs/Header header", "Header header")
    )
    assert schema_layout("sensor_msgs/msg/CompressedImage", decorated) == schema_layout(
        "sensor_msgs/msg/CompressedImage", text_
    )
    assert ros2_cdr.reader_for("sensor_msgs/CompressedImage", decorated) is not None


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("uint8[] data", "uint8[] data\nuint32 extra"),  # a field more
        ("string format", "string<=8 format"),  # a bounded string
        ("uint32 nanosec", "int64 nanosec"),  # another type
        ("string frame_id", "string frame"),  # another name
    ],
)
def test_other_layouts_get_no_reader(old, new):
    text_ = _definition("humble", "sensor_msgs/msg/CompressedImage")
    assert old in text_
    assert ros2_cdr.reader_for("sensor_msgs/msg/CompressedImage", text_.replace(old, new)) is None


def test_unhandled_types_and_missing_dependencies_get_no_reader():
    text_ = _definition("humble", "sensor_msgs/msg/CameraInfo")
    assert ros2_cdr.reader_for("sensor_msgs/msg/CameraInfo", text_) is None
    cut = _definition("humble", "tf2_msgs/msg/TFMessage").split("=" * 80)[0]
    assert ros2_cdr.reader_for("tf2_msgs/msg/TFMessage", cut) is None


# ---- the fast path hands what it cannot read to the generic decoder -------------------------


def _compressed(little: bool = True) -> tuple[Schema, bytes]:
    ts = STORES["humble"]
    typename = "sensor_msgs/msg/CompressedImage"
    message = _t(ts, typename)(
        header=_t(ts, "std_msgs/msg/Header")(
            stamp=_t(ts, "builtin_interfaces/msg/Time")(sec=3, nanosec=4), frame_id="cam"
        ),
        format="jpeg",
        data=np.arange(10, dtype=np.uint8),
    )
    schema = Schema(
        id=1, name=typename, encoding="ros2msg", data=_definition("humble", typename).encode()
    )
    return schema, bytes(ts.serialize_cdr(message, typename, little_endian=little))


def test_fast_path_falls_back_on_what_it_does_not_read():
    schema, data = _compressed()
    calls = []

    def generic(payload: bytes) -> str:
        calls.append(payload)
        return "generic"

    decode = _with_fast_path(generic, schema, "cdr")
    assert plain(decode(data))["format"] == "jpeg" and not calls
    assert decode(data[:1] + b"\x07" + data[2:]) == "generic"  # XCDR2 little-endian
    assert decode(data[:-3]) == "generic"  # cut short
    assert decode(data[:3]) == "generic"  # no header
    assert len(calls) == 3


def test_cut_message_raises_the_generic_decoders_error():
    schema, data = _compressed()
    generic = DecoderFactory().decoder_for("cdr", schema)
    decode = _with_fast_path(generic, schema, "cdr")
    with pytest.raises(Exception) as fast_error:
        decode(data[:20])
    with pytest.raises(Exception) as generic_error:
        generic(data[:20])
    assert type(fast_error.value) is type(generic_error.value)


def test_empty_strings_of_length_zero_read_as_the_generic_decoder_reads_them():
    # some serializers write "" as length 0 (rosbags writes 1, the NUL): both must work
    schema, _ = _compressed()
    data = b"\x00\x01\x00\x00" + struct.pack("<iI", 5, 6) + struct.pack("<III", 0, 0, 2) + b"ab"
    generic = DecoderFactory().decoder_for("cdr", schema)
    assert plain(ros2_cdr.read_compressed_image(data)) == plain(generic(data))
    assert plain(generic(data))["data"] == b"ab"


def test_reader_rejects_non_plain_encapsulations():
    _, data = _compressed(little=False)
    assert plain(ros2_cdr.read_compressed_image(data))["header"]["frame_id"] == "cam"
    with pytest.raises(ros2_cdr.NotPlainCdr):
        ros2_cdr.read_compressed_image(b"\x00\x03" + data[2:])  # a parameter list
    with pytest.raises(struct.error):
        ros2_cdr.read_compressed_image(data[:10])


# ---- batch quaternions ------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(float64, float64, float64, float64), min_size=1, max_size=8))
def test_batch_quaternions_are_bit_for_bit_the_single_ones(quats):
    q = np.array(quats, dtype=np.float64)
    with np.errstate(all="ignore"):
        single = np.array([quaternion_to_matrix(row) for row in q])
        batch = quaternions_to_matrices(q)
    np.testing.assert_array_equal(batch, single)
