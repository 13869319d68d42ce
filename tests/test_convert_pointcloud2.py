"""PointCloud2 decoding: any field order, padding, row padding, byte order (hypothesis)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.pointcloud2 import POINT_FIELD_TYPES, decode_cloud

EXTRA_TYPES = [1, 2, 3, 4, 5, 6, 7, 8]


def _message(layout, rows, width, big_endian, pad_point, pad_row, values):
    """Pack `values` (name -> (rows*width,) array) with fields placed per `layout`."""
    order = ">" if big_endian else "<"
    offset, fields, formats, offsets, names = 0, [], [], [], []
    for name, datatype in layout:
        code = POINT_FIELD_TYPES[datatype]
        size = np.dtype(code).itemsize
        offset = (offset + size - 1) // size * size  # natural alignment, like PCL
        fields.append(SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1))
        names.append(name)
        formats.append(order + code)
        offsets.append(offset)
        offset += size
    point_step = offset + pad_point
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    packed = np.zeros(rows * width, dtype=dtype)
    for name in names:
        packed[name] = values[name]
    row_step = width * point_step + pad_row
    data = bytearray(b"\xab" * (row_step * rows))  # padding bytes are garbage, not zeros
    raw = packed.tobytes()
    for r in range(rows):
        data[r * row_step : r * row_step + width * point_step] = raw[
            r * width * point_step : (r + 1) * width * point_step
        ]
    return SimpleNamespace(
        fields=fields, height=rows, width=width, point_step=point_step, row_step=row_step,
        is_bigendian=big_endian, data=bytes(data),
    )  # fmt: skip


@st.composite
def clouds(draw):
    extras = draw(st.lists(st.sampled_from(EXTRA_TYPES), max_size=3))
    # float32 coordinates are gathered from their strided views, float64 ones from cast copies
    axis_type = draw(st.sampled_from([7, 7, 8]))
    layout = [(axis, axis_type) for axis in "xyz"]
    layout.append(("intensity", draw(st.sampled_from([2, 4, 7]))))
    layout += [(f"extra{i}", t) for i, t in enumerate(extras)]
    if draw(st.booleans()):
        layout.append(("ring", draw(st.sampled_from([2, 3, 4]))))
    if draw(st.booleans()):
        layout.append(("azimuth_idx", draw(st.sampled_from([5, 6]))))
    order = draw(st.permutations(range(len(layout))))
    layout = [layout[i] for i in order]
    rows = draw(st.integers(1, 4))
    width = draw(st.integers(0, 12))
    n = rows * width
    floats = st.floats(-200, 200, width=32, allow_nan=False)
    bad = st.sampled_from([np.nan, np.inf, -np.inf])  # dropped and counted by the decoder
    coordinates = st.one_of(floats, floats, floats, bad)
    values = {
        axis: np.array(draw(st.lists(coordinates, min_size=n, max_size=n)), dtype=np.float32)
        for axis in "xyz"
    }
    # no-return marks: points at exactly x = y = z = 0, dropped and counted too
    for i in draw(st.lists(st.integers(0, n - 1), max_size=n)) if n else []:
        for axis in "xyz":
            values[axis][i] = 0.0
    intensity = coordinates if dict(layout)["intensity"] == 7 else st.integers(0, 255)
    values["intensity"] = np.array(draw(st.lists(intensity, min_size=n, max_size=n)))
    values["ring"] = np.array(draw(st.lists(st.integers(0, 127), min_size=n, max_size=n)))
    values["azimuth_idx"] = np.array(draw(st.lists(st.integers(0, 4095), min_size=n, max_size=n)))
    for name, _ in layout:
        values.setdefault(name, np.ones(n))
    big_endian = draw(st.booleans())
    pad_point = draw(st.sampled_from([0, 0, 4, 7, 16]))
    pad_row = draw(st.sampled_from([0, 0, 3, 32]))
    return layout, _message(layout, rows, width, big_endian, pad_point, pad_row, values), values


@settings(max_examples=150, deadline=None)
@given(clouds())
def test_decode_any_layout(case):
    layout, message, values = case
    cloud = decode_cloud(message, "test")
    n = message.height * message.width
    intensity = values["intensity"].astype(np.float32)
    keep = np.isfinite(intensity) & np.logical_and.reduce([np.isfinite(values[a]) for a in "xyz"])
    keep &= np.logical_or.reduce([values[a] != 0 for a in "xyz"])
    assert cloud.dropped == n - keep.sum()
    assert cloud.xyz.dtype == np.float32 and cloud.xyz.shape == (keep.sum(), 3)
    for i, axis in enumerate("xyz"):
        np.testing.assert_array_equal(cloud.xyz[:, i], values[axis][keep])
        assert cloud.xyz.T[i].flags.c_contiguous
    np.testing.assert_array_equal(cloud.intensity, intensity[keep])
    if any(name == "ring" for name, _ in layout):
        np.testing.assert_array_equal(cloud.ring, values["ring"][keep])
    else:
        assert cloud.ring is None
    if any(name == "azimuth_idx" for name, _ in layout):
        assert cloud.azimuth_idx.dtype == np.int32
        np.testing.assert_array_equal(cloud.azimuth_idx, values["azimuth_idx"][keep])
    else:
        assert cloud.azimuth_idx is None


def test_pcl_padded_velodyne_layout():
    # PCL's PointXYZIR: x y z, 4 bytes padding, intensity, ring, 16-byte aligned
    layout = [("x", 7), ("y", 7), ("z", 7)]
    msg = _message(
        layout,
        1,
        3,
        False,
        0,
        0,
        {a: np.arange(3, dtype=np.float32) + k for k, a in enumerate("xyz")},
    )
    assert msg.point_step == 12
    big = _message(layout, 1, 3, True, 4, 0, {a: np.arange(1, 4, dtype=np.float32) for a in "xyz"})
    assert big.point_step == 16
    np.testing.assert_array_equal(decode_cloud(big, "t").xyz[:, 0], [1, 2, 3])
    assert decode_cloud(msg, "t").intensity is None


def test_short_data_is_a_clear_error():
    msg = _message(
        [("x", 7), ("y", 7), ("z", 7)],
        2,
        4,
        False,
        0,
        0,
        {a: np.zeros(8, np.float32) for a in "xyz"},
    )
    msg.data = msg.data[:-5]
    with pytest.raises(ConversionError, match="/velo: data has 91 bytes; expected at least 96"):
        decode_cloud(msg, "/velo")


def test_missing_xyz_is_a_clear_error():
    msg = _message(
        [("x", 7), ("y", 7)], 1, 2, False, 0, 0, {a: np.zeros(2, np.float32) for a in "xy"}
    )
    with pytest.raises(ConversionError, match=r"expected x, y and z"):
        decode_cloud(msg, "/cloud")
