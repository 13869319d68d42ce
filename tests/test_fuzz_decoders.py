"""Every decoder of convert, fed arbitrary and mutated bytes (hypothesis).

The property, decoder by decoder: input gsf cannot use is the documented error (a GsfError:
ConversionError, or CorruptInputError where a byte position is known) naming the file, topic
or field; never another exception, never a hang; and a decode that succeeds gives values
consistent with what the input declares (the fields at their offsets, the messages written
before the damage), so a mutation that is not reported fell on bytes nothing reads. Log
containers (MCAP, bags, input detection) are in test_fuzz_logs.py.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import warnings
from types import SimpleNamespace as NS

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Message, Schema
from test_convert_ros2_cdr import _generic, messages, plain

from gsf_data.convert import ros2_cdr
from gsf_data.convert.camera_info import intrinsics_from_camera_info
from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.images import RAW_ENCODINGS, compressed_image, raw_image
from gsf_data.convert.markers import boxes_from_marker_array
from gsf_data.convert.pointcloud2 import (
    INTENSITY_NAMES,
    POINT_FIELD_TYPES,
    RING_NAMES,
    decode_cloud,
)
from gsf_data.convert.sources.mcap_source import McapSource
from gsf_data.convert.tf_tree import TfTree
from gsf_data.errors import GsfError

# GSF_FUZZ_EXAMPLES=5000 runs a longer hunt; the default keeps the file under ~30 s
FUZZ = settings(
    max_examples=int(os.environ.get("GSF_FUZZ_EXAMPLES", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
WHERE = "log.mcap: topic /t"


@contextlib.contextmanager
def _quiet():
    """Warnings are errors here: a decoder's RuntimeWarning (a cast overflow ...) is a value
    silently made up."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def _check_error(error: Exception, *names: str) -> None:
    assert isinstance(error, GsfError), f"{type(error).__name__}: {error}"
    assert any(name in str(error) for name in names), str(error)


# ---- PointCloud2 ------------------------------------------------------------------------------

field_names = st.sampled_from(
    ["x", "y", "z", "intensity", "reflectivity", "ring", "t", "azimuth_idx", "rgb", "X", ""]
)


@st.composite
def clouds(draw):
    fields = [
        NS(
            name=draw(field_names),
            offset=draw(st.integers(0, 40)),
            datatype=draw(st.integers(0, 9)),
            count=draw(st.integers(0, 3)),
        )
        for _ in range(draw(st.integers(0, 7)))
    ]
    return NS(
        fields=fields,
        height=draw(st.integers(0, 3)),
        width=draw(st.integers(0, 6)),
        point_step=draw(st.integers(0, 48)),
        row_step=draw(st.integers(0, 200)),
        is_bigendian=draw(st.booleans()),
        data=draw(st.binary(max_size=400)),
    )


@st.composite
def plausible_clouds(draw):
    """x, y, z float32 (and maybe intensity, ring) at drawn offsets in drawn point and row
    steps, over arbitrary bytes: mostly decodable, so the values are checked."""
    kinds = {"x": 7, "y": 7, "z": 7}
    if draw(st.booleans()):
        kinds[draw(st.sampled_from(["intensity", "reflectivity"]))] = draw(
            st.sampled_from([2, 4, 7, 8])
        )
    if draw(st.booleans()):
        kinds["ring"] = draw(st.sampled_from([2, 3, 4, 7]))
    fields, offset = [], 0
    for name, datatype in draw(st.permutations(list(kinds.items()))):
        offset += draw(st.integers(0, 3))
        fields.append(NS(name=name, offset=offset, datatype=datatype, count=1))
        offset += np.dtype(POINT_FIELD_TYPES[datatype]).itemsize
    step = offset + draw(st.integers(0, 5))
    height, width = draw(st.integers(1, 3)), draw(st.integers(1, 5))
    row_step = width * step + draw(st.integers(0, 7))
    size = row_step * (height - 1) + width * step
    data = draw(st.binary(min_size=size, max_size=size + 8))
    return NS(
        fields=fields,
        height=height,
        width=width,
        point_step=step,
        row_step=row_step,
        is_bigendian=draw(st.booleans()),
        data=data,
    )


def _reference_points(m) -> list[dict[str, float]]:
    """Each point's used fields read one by one with struct, row by row (the reference)."""
    order = ">" if m.is_bigendian else "<"
    used: dict[str, NS] = {}
    for f in m.fields:
        if f.name and f.count > 0 and f.name not in used:
            used[f.name] = f
    row_step = m.row_step if m.height > 1 else max(m.row_step, m.width * m.point_step)
    points = []
    for row in range(m.height):
        for column in range(m.width):
            base = row * row_step + column * m.point_step
            points.append(
                {
                    name: struct.unpack_from(
                        order + np.dtype(POINT_FIELD_TYPES[f.datatype]).char,
                        m.data,
                        base + f.offset,
                    )[0]
                    for name, f in used.items()
                }
            )
    return points


def _check_cloud(m, cloud) -> None:
    names = {f.name for f in m.fields if f.name and f.count > 0}
    intensity = next((n for n in INTENSITY_NAMES if n in names), None)
    ring = next((n for n in RING_NAMES if n in names), None)
    expected = []
    for p in _reference_points(m):
        with np.errstate(over="ignore"):
            values = [np.float32(p[a]) for a in "xyz"]
            if intensity:
                values.append(np.float32(p[intensity]))
        no_return = all(v == 0 for v in values[:3])  # the organised clouds' mark
        if all(np.isfinite(v) for v in values) and not no_return:
            expected.append((values, p.get(ring)))
    assert len(cloud) == len(expected) and cloud.dropped == m.height * m.width - len(expected)
    for i, (values, ring_value) in enumerate(expected):
        assert cloud.xyz[i].tolist() == [float(v) for v in values[:3]]
        if intensity:
            assert cloud.intensity[i] == values[3]
        if ring:
            assert cloud.ring[i] == ring_value


@FUZZ
@given(st.one_of(clouds(), plausible_clouds()))
def test_point_cloud2_of_any_layout_decodes_as_declared_or_names_the_field(m):
    with _quiet():
        try:
            cloud = decode_cloud(m, WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            return
    _check_cloud(m, cloud)


# ---- the ROS 2 CDR readers ----------------------------------------------------------------------


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """`data` cut short, with bytes flipped, inserted or removed."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        how = draw(st.sampled_from(["flip", "cut", "insert", "delete", "set"]))
        at = draw(st.integers(0, max(len(out) - 1, 0)))
        if how == "flip" and out:
            out[at] ^= 1 << draw(st.integers(0, 7))
        elif how == "cut":
            del out[at:]
        elif how == "insert":
            out[at:at] = draw(st.binary(min_size=1, max_size=8))
        elif how == "delete":
            del out[at : at + draw(st.integers(1, 8))]
        elif out:
            out[at] = draw(st.sampled_from([0, 0xFF, 0x7F, 0x80]))
    return bytes(out)


@st.composite
def cdr_cases(draw):
    typename, text, data = draw(messages())
    return typename, text, draw(st.one_of(mutated(data), st.binary(max_size=64)))


READER_ERRORS = (ValueError, struct.error, IndexError)  # what the fast path hands on


@FUZZ
@given(cdr_cases())
def test_cdr_readers_raise_what_the_fast_path_hands_on_or_agree_with_the_generic_decoder(case):
    typename, text, data = case
    reader = ros2_cdr.reader_for(typename, text)
    try:
        ours = reader(data)
    except READER_ERRORS:
        return
    try:
        theirs = _generic(typename, text)(data)
    except Exception:
        return  # the generic decoder is stricter (e.g. a bool byte of 2): ours is not wrong
    assert _same(plain(ours), plain(theirs))


def _same(a, b) -> bool:
    """Equality of decoded values where NaN equals NaN (mutated bytes make NaNs)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return type(a) is type(b) and a == b


@FUZZ
@given(cdr_cases())
def test_a_message_that_does_not_decode_is_corrupt_at_its_byte(tmp_path_factory, case):
    typename, text, data = case
    path = tmp_path_factory.mktemp("cdr") / "log.mcap"
    source = McapSource(path)
    schema = Schema(id=1, name=typename, encoding="ros2msg", data=text.encode())
    channel = Channel(id=1, topic="/t", message_encoding="cdr", schema_id=1, metadata={})
    item = Message(channel_id=1, log_time=5, data=data, publish_time=5, sequence=0)
    message = source._message(item, {1: schema}, {1: channel}, None, 1234)
    try:
        message.decode()
    except Exception as e:
        assert isinstance(e, CorruptInputError), f"{type(e).__name__}: {e}"
        assert e.position == 1234 and "topic /t" in str(e) and str(path) in str(e)


# ---- images -------------------------------------------------------------------------------------


@st.composite
def raw_images(draw):
    encoding = draw(st.sampled_from([*RAW_ENCODINGS, "yuv422", "RGB8", ""]))
    return NS(
        encoding=encoding,
        width=draw(st.integers(0, 6)),
        height=draw(st.integers(0, 5)),
        step=draw(st.integers(0, 40)),
        is_bigendian=draw(st.integers(0, 2)),
        data=draw(st.binary(max_size=300)),
    )


@FUZZ
@given(raw_images())
def test_a_raw_image_of_any_size_and_encoding_is_its_pixels_or_names_the_topic(m):
    from PIL import Image

    with _quiet():
        try:
            encoded = raw_image(m, WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            return
    with Image.open(io.BytesIO(encoded.data)) as image:
        pixels = np.asarray(image.convert("RGB"))
    assert pixels.shape == (m.height, m.width, 3) == (encoded.height, encoded.width, 3)
    channels, code, order = RAW_ENCODINGS[m.encoding.lower()]
    if code == "u1":  # 8-bit: the very bytes, in RGB order
        for row in range(m.height):
            line = np.frombuffer(m.data, np.uint8, m.width * channels, row * m.step)
            expected = line.reshape(m.width, channels)[:, list(order)]
            np.testing.assert_array_equal(pixels[row], expected)


def _image_bytes(kind: str, mode: str) -> bytes:
    from PIL import Image

    pixels = (np.arange(8 * 6 * 4) % 251).astype(np.uint8).reshape(6, 8, 4)
    image = Image.fromarray(pixels[:, :, : len(mode)] if len(mode) > 1 else pixels[:, :, 0])
    image = image.convert(mode)
    buffer = io.BytesIO()
    image.save(buffer, format=kind)
    return buffer.getvalue()


@st.composite
def compressed_payloads(draw):
    kind, mode = draw(
        st.sampled_from(
            [
                ("PNG", "RGB"),
                ("PNG", "L"),
                ("PNG", "P"),
                ("PNG", "RGBA"),
                ("PNG", "LA"),
                ("PNG", "I;16"),
                ("JPEG", "RGB"),
                ("JPEG", "L"),
                ("JPEG", "CMYK"),
                ("BMP", "RGB"),
            ]
        )
    )
    data = _image_bytes(kind, mode)
    payload = draw(st.one_of(st.just(data), mutated(data), st.binary(max_size=80)))
    fmt = draw(st.sampled_from(["jpeg", "png", "rgb8; compressedDepth", "bgr8; jpeg compressed"]))
    return NS(format=fmt, data=payload)


@FUZZ
@given(compressed_payloads())
def test_a_compressed_image_is_a_whole_image_or_names_the_topic(m):
    from PIL import Image

    with _quiet():
        try:
            encoded = compressed_image(m, WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            return
    with Image.open(io.BytesIO(encoded.data)) as image:
        assert image.size == (encoded.width, encoded.height)
        assert image.format.lower() == encoded.encoding
        if encoded.encoding == "png":
            image.load()  # what is kept decodes whole (its chunk CRCs were checked)
        else:  # JPEG has no checksum: what is kept is whole up to its end-of-image marker
            assert encoded.data.rfind(b"\xff\xd9") > encoded.data.rfind(b"\xff\xda") >= 0


# ---- CameraInfo, MarkerArray, tf ----------------------------------------------------------------

anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
plausible = st.sampled_from([0.0, 1.0, -1.0, 0.5, 700.0, 320.0, 1e-12, 1e300])


def _matrix(draw, size: int):
    return draw(
        st.one_of(
            st.lists(st.one_of(anything, plausible), min_size=size, max_size=size),
            st.lists(plausible, max_size=size + 1),
        )
    )


@st.composite
def camera_infos(draw):
    k = draw(st.sampled_from([[700.0, 0, 320, 0, 700, 240, 0, 0, 1], None]))
    p = draw(st.sampled_from([[700.0, 0, 320, -50, 0, 700, 240, 0, 0, 0, 1, 0], None]))
    return NS(
        k=k if k is not None else _matrix(draw, 9),
        d=_matrix(draw, 5),
        r=draw(st.sampled_from([[1.0, 0, 0, 0, 1, 0, 0, 0, 1], [0.0] * 9]))
        if draw(st.booleans())
        else _matrix(draw, 9),
        p=p if p is not None else _matrix(draw, 12),
        width=draw(st.integers(0, 2000)),
        height=draw(st.integers(0, 2000)),
        distortion_model=draw(st.sampled_from(["plumb_bob", "", "equidistant"])),
    )


@FUZZ
@given(camera_infos())
def test_camera_info_gives_a_usable_calibration_or_names_the_matrix(m):
    with _quiet():
        try:
            intrinsics = intrinsics_from_camera_info(m, WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            return
    K, pose = intrinsics.K, intrinsics.frame_from_camera
    assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0
    assert np.isfinite(intrinsics.distortion).all() and np.isfinite(pose).all()
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-2)
    assert intrinsics.width == m.width > 0 and intrinsics.height == m.height > 0


def _xyz(draw):
    return NS(x=draw(st.one_of(anything, plausible)), y=draw(plausible), z=draw(plausible))


@st.composite
def marker_arrays_(draw):
    markers = []
    for i in range(draw(st.integers(0, 4))):
        q = [draw(st.one_of(plausible, anything)) for _ in range(4)]
        markers.append(
            NS(
                header=NS(frame_id="base_link", stamp=NS(sec=1, nanosec=0)),
                ns="car",
                id=i,
                type=draw(st.sampled_from([1, 1, 2])),
                action=draw(st.sampled_from([0, 3])),
                pose=NS(position=_xyz(draw), orientation=NS(x=q[0], y=q[1], z=q[2], w=q[3])),
                scale=_xyz(draw),
                color=NS(a=draw(st.one_of(plausible, anything))),
                text="",
            )
        )
    return NS(markers=markers)


@FUZZ
@given(marker_arrays_())
def test_marker_cubes_are_finite_boxes_or_name_the_marker(m):
    with _quiet():
        try:
            boxes = boxes_from_marker_array(m, 5, WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            return
    assert np.isfinite(boxes.centres).all() and np.isfinite(boxes.rotations).all()
    assert (boxes.dims > 0).all() and np.isfinite(boxes.dims).all()
    for rotation in boxes.rotations:
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)


@st.composite
def tf_messages_(draw):
    transforms = []
    for i in range(draw(st.integers(1, 3))):
        q = [draw(st.one_of(plausible, anything)) for _ in range(4)]
        transforms.append(
            NS(
                header=NS(frame_id="map" if i == 0 else f"f{i - 1}", stamp=NS(sec=i, nanosec=0)),
                child_frame_id=f"f{i}",
                transform=NS(translation=_xyz(draw), rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3])),
            )
        )
    return NS(transforms=transforms)


@FUZZ
@given(tf_messages_(), st.booleans())
def test_tf_transforms_are_finite_poses_or_name_the_frames(m, static):
    tree = TfTree()
    with _quiet():
        try:
            tree.add_message(m, static=static, where=WHERE)
        except Exception as e:
            _check_error(e, WHERE)
            assert not tree.frames  # nothing of a bad message is kept
            return
        last = m.transforms[-1].child_frame_id
        pose = tree.lookup("map", last, 1_000_000_000)
    assert np.isfinite(pose).all()
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
