"""PCD reading: files open3d writes (ascii, binary, binary_compressed), files in PCL's layout
written here (mixed types, COUNT > 1, "_" padding, organised clouds, nan), the real sensor
samples in shared/data/pcd, and truncated or corrupt input."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest
from real_data import real_file

from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.pcd_file import PcdCloud, read_pcd, read_pcd_header

# PCL's fields for a point with a normal: x y z, 4 padding bytes, normal (COUNT 3), then
# mixed-size scalars; itemsize 12 + 4 + 12 + 1 + 2 + 8 + 4 = 43
MIXED = [
    ("x", "F", 4, 1),
    ("y", "F", 4, 1),
    ("z", "F", 4, 1),
    ("_", "U", 1, 4),
    ("normal", "F", 4, 3),
    ("intensity", "U", 1, 1),
    ("ring", "U", 2, 1),
    ("t", "F", 8, 1),
    ("label", "I", 4, 1),
]
CODES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("I", 4): "<i4"}


def header_text(fields, width, height=1, data="binary", viewpoint="0 0 0 1 0 0 0") -> str:
    """A PCD v0.7 header in the order PCL writes it, for (name, TYPE, SIZE, COUNT) fields."""
    return (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(f[0] for f in fields)}\nSIZE {' '.join(str(f[2]) for f in fields)}\n"
        f"TYPE {' '.join(f[1] for f in fields)}\nCOUNT {' '.join(str(f[3]) for f in fields)}\n"
        f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT {viewpoint}\nPOINTS {width * height}\n"
        f"DATA {data}\n"
    )


def mixed_values(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Values for the MIXED fields of n points (normal: (n, 3))."""
    rng = np.random.default_rng(seed)
    return {
        "x": rng.normal(0, 20, n).astype(np.float32),
        "y": rng.normal(0, 20, n).astype(np.float32),
        "z": rng.normal(0, 2, n).astype(np.float32),
        "normal": rng.normal(size=(n, 3)).astype(np.float32),
        "intensity": rng.integers(0, 256, n).astype(np.uint8),
        "ring": rng.integers(0, 65536, n).astype(np.uint16),
        "t": rng.random(n) * 1e9,
        "label": rng.integers(-(2**31), 2**31, n).astype(np.int32),
    }


def mixed_records(values: dict[str, np.ndarray]) -> bytes:
    """The values packed as PCL's DATA binary records (padding bytes are garbage 0xAB)."""
    formats = [(name, CODES[(t, s)], (c,) if c > 1 else ()) for name, t, s, c in MIXED]
    records = np.zeros(len(values["x"]), dtype=formats)
    assert records.dtype.itemsize == 43
    records["_"] = 0xAB
    for name, column in values.items():
        records[name] = column
    return records.tobytes()


def lzf_literals(raw: bytes) -> bytes:
    """An LZF stream of `raw` made of literal runs only (ctrl = run length - 1, runs <= 32)."""
    out = bytearray()
    for start in range(0, len(raw), 32):
        run = raw[start : start + 32]
        out += bytes([len(run) - 1]) + run
    return bytes(out)


def compressed_section(stream: bytes, uncompressed: int) -> bytes:
    """DATA binary_compressed's body: uint32 compressed size, uint32 uncompressed size, LZF."""
    return struct.pack("<II", len(stream), uncompressed) + stream


def write(path: Path, header: str, body: bytes) -> Path:
    path.write_bytes(header.encode() + body)
    return path


def assert_same_fields(cloud: PcdCloud, values: dict[str, np.ndarray]) -> None:
    assert set(cloud.fields) == set(values)
    for name, expected in values.items():
        got = cloud.fields[name]
        assert got.dtype == expected.dtype.newbyteorder("="), name
        assert got.shape == expected.shape, name
        assert got.flags.c_contiguous and got.flags.owndata, name
        np.testing.assert_array_equal(got, expected, err_msg=name)


# -- files open3d writes ------------------------------------------------------------------


@pytest.fixture
def o3d():
    """open3d (the sim extra), or skip: the other tests need only numpy."""
    return pytest.importorskip("open3d", reason="open3d (gsf's sim extra) is not installed")


def structured_points(n: int) -> np.ndarray:
    """(n, 3) float64 points, half on a grid (repeats for LZF's back-references), half noise."""
    rng = np.random.default_rng(7)
    grid = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0), np.arange(n // 200 + 1)), -1)
    grid = grid.reshape(-1, 3)[: n // 2]
    return np.concatenate([grid, rng.normal(0, 30, (n - len(grid), 3))])


@pytest.mark.parametrize(
    "ascii, compressed, data",
    [(True, False, "ascii"), (False, False, "binary"), (False, True, "binary_compressed")],
)
def test_open3d_legacy_files_read_back(o3d, tmp_path, ascii, compressed, data):
    points = structured_points(5000)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    path = tmp_path / "o3d.pcd"
    assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=ascii, compressed=compressed)
    read = read_pcd(path)
    assert (read.data, len(read), read.width, read.height) == (data, 5000, 5000, 1)
    assert read.version == "0.7" and read.path == str(path)
    np.testing.assert_array_equal(read.viewpoint, [0, 0, 0, 1, 0, 0, 0])
    xyz = np.stack([read.fields[a] for a in "xyz"], axis=1)
    assert xyz.dtype == np.float32
    # open3d stores float32; its ascii keeps 10 significant digits
    np.testing.assert_allclose(xyz, points.astype(np.float32), rtol=1e-7 if ascii else 0)
    assert read_pcd_header(path).points == 5000


@pytest.mark.parametrize(
    "ascii, compressed, data",
    [(True, False, "ascii"), (False, False, "binary"), (False, True, "binary_compressed")],
)
def test_open3d_tensor_files_with_intensity_read_back(o3d, tmp_path, ascii, compressed, data):
    rng = np.random.default_rng(3)
    points = structured_points(3000).astype(np.float32)
    intensity = np.round(rng.random((3000, 1)) * 255).astype(np.float32)
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(points))
    cloud.point["intensity"] = o3d.core.Tensor(intensity)
    path = tmp_path / "o3d_t.pcd"
    assert o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=ascii, compressed=compressed)
    read = read_pcd(path)
    assert read.data == data and set(read.fields) == {"x", "y", "z", "intensity"}
    xyz = np.stack([read.fields[a] for a in "xyz"], axis=1)
    np.testing.assert_allclose(xyz, points, rtol=1e-7 if ascii else 0)
    np.testing.assert_array_equal(read.fields["intensity"], intensity[:, 0])


def test_large_compressed_and_binary_files_read_fast(o3d, tmp_path):
    points = structured_points(300_000)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    for compressed in (False, True):
        path = tmp_path / f"big_{compressed}.pcd"
        assert o3d.io.write_point_cloud(str(path), cloud, compressed=compressed)
        read_pcd(path)  # numba compiles (or loads its cache) on the first call
        start = time.perf_counter()
        read = read_pcd(path)
        elapsed = time.perf_counter() - start
        assert len(read) == 300_000
        np.testing.assert_array_equal(read.fields["z"], points[:, 2].astype(np.float32))
        assert elapsed < 1.0, f"{path.name}: {elapsed:.2f} s for 300k points"


# -- files in PCL's layout written here ---------------------------------------------------


def test_binary_with_mixed_types_count_and_padding(tmp_path):
    values = mixed_values(1000)
    path = write(tmp_path / "mixed.pcd", header_text(MIXED, 1000), mixed_records(values))
    cloud = read_pcd(path)
    assert "_" not in cloud.fields
    assert_same_fields(cloud, values)
    header = read_pcd_header(path)
    assert header.record_size == 43 and header.record_dtype().itemsize == 43
    assert header.names == ("x", "y", "z", "normal", "intensity", "ring", "t", "label")
    assert header.data_offset == len(header_text(MIXED, 1000))


def test_binary_compressed_in_pcl_column_layout(tmp_path):
    values = mixed_values(777, seed=1)
    # PCL's writer puts each field's values together and leaves the padding out
    columns = b"".join(values[name].tobytes() for name, *_ in MIXED if name != "_")
    assert len(columns) == 777 * 39
    body = compressed_section(lzf_literals(columns), len(columns))
    path = write(tmp_path / "c.pcd", header_text(MIXED, 777, data="binary_compressed"), body)
    cloud = read_pcd(path)
    assert cloud.data == "binary_compressed"
    assert_same_fields(cloud, values)


def test_binary_compressed_with_padding_columns_kept(tmp_path):
    values = mixed_values(50, seed=2)
    columns = b"".join(
        b"\0" * 50 * 4 if name == "_" else values[name].tobytes() for name, *_ in MIXED
    )
    body = compressed_section(lzf_literals(columns), len(columns))
    path = write(tmp_path / "c.pcd", header_text(MIXED, 50, data="binary_compressed"), body)
    assert_same_fields(read_pcd(path), values)


def test_lzf_back_references_short_long_and_overlapping(tmp_path):
    # "abc" literal; a long back-reference (len 7 + extra byte 0 -> 9 bytes) at distance 3,
    # overlapping its own output; a short one (ctrl 0x40 -> 4 bytes) at distance 12
    stream = bytes([2]) + b"abc" + bytes([0xE0, 0x00, 0x02]) + bytes([0x40, 11])
    expected = np.frombuffer(b"abc" * 4 + b"abca", np.uint8)
    fields = [("c", "U", 1, 1)]
    path = write(
        tmp_path / "lzf.pcd",
        header_text(fields, 16, data="binary_compressed"),
        compressed_section(stream, 16),
    )
    np.testing.assert_array_equal(read_pcd(path).fields["c"], expected)


def test_organised_cloud_is_row_major(tmp_path):
    fields = [("x", "F", 4, 1), ("y", "F", 4, 1), ("z", "F", 4, 1), ("rgb", "U", 4, 1)]
    rows, cols = np.mgrid[0:3, 0:4]
    xyz = np.stack([cols, rows, rows * 10 + cols], -1).reshape(-1, 3).astype(np.float32)
    rgb = np.arange(12, dtype=np.uint32) * 0x010101
    records = np.zeros(12, dtype=[("xyz", "<f4", (3,)), ("rgb", "<u4")])
    records["xyz"], records["rgb"] = xyz, rgb
    path = write(tmp_path / "org.pcd", header_text(fields, 4, height=3), records.tobytes())
    cloud = read_pcd(path)
    assert (cloud.width, cloud.height, len(cloud)) == (4, 3, 12)
    np.testing.assert_array_equal(cloud.fields["z"].reshape(3, 4), rows * 10 + cols)
    np.testing.assert_array_equal(cloud.fields["rgb"], rgb)


def test_ascii_with_nan_counts_padding_and_integers(tmp_path):
    fields = [("x", "F", 4, 1), ("y", "F", 4, 1), ("_", "F", 4, 1), ("rgb", "U", 1, 3)]
    fields += [("id", "I", 8, 1), ("u", "U", 8, 1)]
    lines = [
        "1.5 nan 0 255 0 7 -9223372036854775808 18446744073709551615",
        "",  # PCL skips blank lines
        "-2.25e3 inf 0 1 2 3 42 0",
        "nan -0.0 0 0 0 0 9223372036854775807 1",
    ]
    body = "\r\n".join(lines) + "\n"
    path = write(tmp_path / "a.pcd", header_text(fields, 3, data="ascii"), body.encode())
    cloud = read_pcd(path)
    x, y = cloud.fields["x"], cloud.fields["y"]
    assert x.dtype == np.float32 and x[0] == 1.5 and x[1] == -2250 and np.isnan(x[2])
    assert np.isnan(y[0]) and y[1] == np.inf and y[2] == 0
    np.testing.assert_array_equal(cloud.fields["rgb"], [[255, 0, 7], [1, 2, 3], [0, 0, 0]])
    assert cloud.fields["rgb"].dtype == np.uint8
    np.testing.assert_array_equal(cloud.fields["id"], [-(2**63), 42, 2**63 - 1])
    assert cloud.fields["u"].dtype == np.uint64 and cloud.fields["u"][0] == 2**64 - 1
    assert "_" not in cloud.fields


def test_header_in_any_order_and_old_versions(tmp_path):
    # keywords out of PCL's order, no COUNT, a comment between, a viewpoint of its own
    header = (
        "POINTS 2\nTYPE F U\n# a comment\nFIELDS x c\nHEIGHT 1\nVIEWPOINT 1 2 3 0 1 0 0\n"
        "SIZE 4 1\nWIDTH 2\nVERSION .7\nDATA binary\n"
    )
    body = struct.pack("<fBfB", 1.0, 5, -1.0, 6)
    cloud = read_pcd(write(tmp_path / "order.pcd", header, body))
    assert cloud.version == "0.7"
    np.testing.assert_array_equal(cloud.fields["x"], [1.0, -1.0])
    np.testing.assert_array_equal(cloud.fields["c"], [5, 6])
    np.testing.assert_array_equal(cloud.viewpoint, [1, 2, 3, 0, 1, 0, 0])
    # v0.5: only FIELDS and POINTS (SIZE 4, TYPE F, COUNT 1, WIDTH = POINTS, HEIGHT 1)
    old = write(tmp_path / "v5.pcd", "VERSION .5\nFIELDS x y\nPOINTS 2\nDATA ascii\n", b"1 2\n3 4")
    cloud = read_pcd(old)
    assert (cloud.version, cloud.width, cloud.height) == ("0.5", 2, 1)
    np.testing.assert_array_equal(cloud.fields["y"], np.array([2, 4], np.float32))


def test_empty_clouds(tmp_path):
    for data in ("ascii", "binary", "binary_compressed"):
        body = compressed_section(b"", 0) if data == "binary_compressed" else b""
        path = write(tmp_path / f"{data}.pcd", header_text(MIXED, 0, data=data), body)
        cloud = read_pcd(path)
        assert len(cloud) == 0 and cloud.fields["normal"].shape == (0, 3)


# -- the real sensor samples --------------------------------------------------------------


def test_velodyne_vlp16_sample():
    path = real_file("pcd/velodyne_vlp16.pcd")
    cloud = read_pcd(path)
    dtypes = {"x": "f4", "y": "f4", "z": "f4", "intensity": "u1", "return_type": "u1"}
    dtypes |= {"channel": "u2", "azimuth": "f4", "elevation": "f4", "distance": "f4"}
    dtypes |= {"time_stamp": "u4"}
    assert {k: v.dtype for k, v in cloud.fields.items()} == {
        k: np.dtype(v) for k, v in dtypes.items()
    }
    assert list(cloud.fields) == list(dtypes)  # FIELDS order kept
    assert (len(cloud), cloud.width, cloud.height, cloud.data) == (14831, 14831, 1, "binary")
    assert all(v.shape == (14831,) for v in cloud.fields.values())
    channel = cloud.fields["channel"]
    assert channel.min() >= 0 and channel.max() <= 15
    x, y, z = (cloud.fields[a].astype(np.float64) for a in "xyz")
    r = np.sqrt(x**2 + y**2 + z**2)
    np.testing.assert_allclose(cloud.fields["distance"], r, atol=1e-5)
    # the sample's "elevation" is the sine of the beam angle, z / r (sin 15 deg = 0.2588)
    np.testing.assert_allclose(cloud.fields["elevation"], z / r, atol=1e-6)
    assert abs(cloud.fields["elevation"].max() - np.sin(np.radians(15))) < 1e-6
    header = read_pcd_header(path)
    assert header.data_offset == 282 and header.record_size == 32
    assert path.stat().st_size == 282 + 14831 * 32


@pytest.mark.parametrize("name, points", [("velodyne_vlp32", 26216), ("hesai_xt16", 26287)])
def test_xyz_samples(name, points):
    cloud = read_pcd(real_file(f"pcd/{name}.pcd"))
    assert list(cloud.fields) == ["x", "y", "z"] and len(cloud) == points
    for axis in cloud.fields.values():
        assert axis.dtype == np.float32 and axis.shape == (points,)
        assert np.isfinite(axis).all()


def test_two_point_samples_exact_values():
    ascii_cloud = read_pcd(real_file("pcd/ascii_xyz.pcd"))
    assert ascii_cloud.data == "ascii"
    np.testing.assert_array_equal(ascii_cloud.fields["x"], [1.5, -4.5])
    np.testing.assert_array_equal(ascii_cloud.fields["y"], [-2.25, 5.125])
    np.testing.assert_array_equal(ascii_cloud.fields["z"], [3.0, 6.75])
    binary_cloud = read_pcd(real_file("pcd/binary_xyz_pcl.pcd"))
    assert binary_cloud.data == "binary"
    np.testing.assert_array_equal(binary_cloud.fields["x"], [1.25, -10.0])
    np.testing.assert_array_equal(binary_cloud.fields["y"], [2.5, 20.0])
    np.testing.assert_array_equal(binary_cloud.fields["z"], [-3.75, 30.0])
    np.testing.assert_array_equal(binary_cloud.viewpoint, [0, 0, 0, 1, 0, 0, 0])


# -- truncated and corrupt input ----------------------------------------------------------


def test_truncated_binary_says_what_was_expected(tmp_path):
    raw = real_file("pcd/velodyne_vlp16.pcd").read_bytes()
    path = tmp_path / "cut.pcd"
    path.write_bytes(raw[: 282 + 1000])
    with pytest.raises(CorruptInputError) as e:
        read_pcd(path)
    assert e.value.position == 282 and e.value.path == str(path)
    assert str(path) in str(e.value)
    assert "expected 14831 points of 32 bytes (474592 bytes) after the header" in str(e.value)
    assert "found 1000 bytes" in str(e.value)
    assert read_pcd_header(path).points == 14831  # the header alone is still fine


def test_truncated_binary_compressed(o3d, tmp_path):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(structured_points(2000)))
    path = tmp_path / "c.pcd"
    assert o3d.io.write_point_cloud(str(path), cloud, compressed=True)
    raw = path.read_bytes()
    offset = read_pcd_header(path).data_offset
    for keep in (offset + 5, len(raw) - 10):
        path.write_bytes(raw[:keep])
        with pytest.raises(CorruptInputError, match="expected") as e:
            read_pcd(path)
        assert str(path) in str(e.value) and e.value.position in (offset, offset + 8)
