"""How a folder of PCD scans gets its rings, times and poses, under the faults a real folder
has: a partial or empty first scan, organised clouds whose rows are not beams or have a dead
row, another sensor's beam table, two sensors' scans in one folder, per-point times since the
epoch in files named otherwise, VIEWPOINTs that place each scan in a map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from real_data import real_file
from test_convert_pcd import cli, convert, spinning_scan

from gsf_data.lidar.elevation_clusters import fill_gaps

VLP32C = (
    *(-25, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4, -3.667, -3.333),
    *(-3, -2.667, -2.333, -2, -1.667, -1.333, -1, -0.667, -0.333, 0, 0.333, 0.667, 1),
    *(1.333, 1.667, 2.333, 3.333, 4.667, 7, 10.333, 15),
)
BEAMS_16 = np.linspace(-15, 15, 16)


def write_pcd(
    path: Path,
    points: np.ndarray,
    extra: dict[str, np.ndarray] | None = None,
    width: int | None = None,
    height: int = 1,
    viewpoint: str = "0 0 0 1 0 0 0",
) -> Path:
    """A DATA binary PCD of (N, 3) float32 points and extra (N,) fields."""
    extra = extra or {}
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    fields += [(name, values.dtype.newbyteorder("<").str) for name, values in extra.items()]
    record = np.zeros(len(points), dtype=fields)
    record["x"], record["y"], record["z"] = np.asarray(points, np.float32).T
    for name, values in extra.items():
        record[name] = values
    kinds = {"f": "F", "u": "U", "i": "I"}
    header = (
        f"VERSION 0.7\nFIELDS {' '.join(n for n, _ in fields)}\n"
        f"SIZE {' '.join(str(np.dtype(t).itemsize) for _, t in fields)}\n"
        f"TYPE {' '.join(kinds[np.dtype(t).kind] for _, t in fields)}\n"
        f"COUNT {' '.join('1' for _ in fields)}\nWIDTH {width or len(points)}\n"
        f"HEIGHT {height}\nVIEWPOINT {viewpoint}\nPOINTS {len(points)}\nDATA binary\n"
    )
    path.write_bytes(header.encode() + record.tobytes())
    return path


def folder_of(tmp_path: Path, name: str, scans: list[np.ndarray]) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    for i, points in enumerate(scans):
        write_pcd(folder / f"{i:06d}.pcd", points)
    return folder


@pytest.mark.parametrize("first", ["partial", "empty"])
def test_a_partial_or_empty_first_scan_does_not_decide_the_log(tmp_path: Path, first: str) -> None:
    full = spinning_scan(BEAMS_16, columns=900)
    head = full[::25][:576] if first == "partial" else full[:0]
    ds, output = convert(folder_of(tmp_path, "scans", [head, full]), "--out", tmp_path / "ds")
    assert "16 rings recovered" in output
    assert len(ds.calibration(ds.log_ids[0])["lidar"].beam_elevations) == 16
    ring = ds.frame(1).lidar["lidar"].ring
    np.testing.assert_array_equal(ring, np.repeat(np.arange(16), 900))


def test_rows_that_are_not_beams_are_said_so_and_the_rings_recovered(tmp_path: Path) -> None:
    points = spinning_scan(BEAMS_16, columns=900)
    # one column of 14,400 rows, and the cloud transposed (its rows are azimuth columns)
    write_pcd(tmp_path / "column.pcd", points, width=1, height=len(points))
    transposed = points.reshape(16, 900, 3).transpose(1, 0, 2).reshape(-1, 3)
    write_pcd(tmp_path / "transposed.pcd", transposed, width=16, height=900)
    for name, rows in (("column", 14_400), ("transposed", 900)):
        ds, output = convert(tmp_path / f"{name}.pcd", "--out", tmp_path / name)
        assert f"the organised cloud's {rows} rows are not beams" in output
        assert "16 rings recovered" in output
        ring = ds.frame(0).lidar["lidar"].ring
        truth = np.repeat(np.arange(16), 900)
        expected = truth if name == "column" else truth.reshape(16, 900).T.ravel()
        np.testing.assert_array_equal(ring, expected)


def test_a_dead_row_keeps_its_ring_number_in_every_scan(tmp_path: Path) -> None:
    """Row 5 (of 16, top row first) saw nothing in the first scan: it is still ring 10, the
    rows above and below keep theirs, and a later scan where it returns converts."""
    top_first = BEAMS_16[::-1]
    folder = tmp_path / "os"
    folder.mkdir()
    for i in range(2):
        points = spinning_scan(top_first, columns=512).astype(np.float32).reshape(16, 512, 3)
        if i == 0:
            points[5] = np.nan
        write_pcd(folder / f"{i}.pcd", points.reshape(-1, 3), width=512, height=16)
    ds, output = convert(folder, "--out", tmp_path / "ds")
    assert "16 rings from the rows of the organised cloud" in output
    assert "without returns in the scan they were learnt on: ring 10" in output
    rows = np.repeat(np.arange(16), 512)
    np.testing.assert_array_equal(ds.frame(0).lidar["lidar"].ring, (15 - rows)[rows != 5])
    np.testing.assert_array_equal(ds.frame(1).lidar["lidar"].ring, 15 - rows)
    cal = ds.calibration(ds.log_ids[0])["lidar"]
    np.testing.assert_allclose(np.rad2deg(cal.beam_elevations), BEAMS_16, atol=0.01)


@pytest.mark.parametrize(
    ("scan", "table", "shows", "has"),
    [
        ("hesai_xt16.pcd", VLP32C, 16, 32),
        ("velodyne_vlp32.pcd", tuple(BEAMS_16), 32, 16),
        ("hesai_xt16.pcd", (-10.0, 10.0), 16, 2),
    ],
)
def test_another_sensors_beam_table_is_refused(
    tmp_path: Path, scan: str, table: tuple[float, ...], shows: int, has: int
) -> None:
    rows = "".join(f"{i},{e}\n" for i, e in enumerate(table))
    (tmp_path / "table.csv").write_text("laser_id,elevation\n" + rows)
    (tmp_path / "sensor.toml").write_text('beam_table = "table.csv"\n')
    code, output = cli(
        "convert", real_file(f"pcd/{scan}"), "--sensor-file", tmp_path / "sensor.toml",
        "--out", tmp_path / "ds",
    )  # fmt: skip
    assert code == 1 and output.startswith("error: ") and output.count("\n") == 1, output
    assert f"sensor.toml does not fit the scan: of the {shows} beams the scan shows" in output
    assert f"from the nearest of the table's {has} " in output
    assert not (tmp_path / "ds").exists()


def test_a_cloud_that_does_not_spin_is_refused_with_a_table(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(20_000, 3))
    directions[:, 2] = np.abs(directions[:, 2]) * 0.2
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * 20
    write_pcd(tmp_path / "mems.pcd", points)
    rows = "".join(f"{i},{e}\n" for i, e in enumerate(BEAMS_16))
    (tmp_path / "table.csv").write_text("laser_id,elevation\n" + rows)
    (tmp_path / "sensor.toml").write_text('beam_table = "table.csv"\n')
    code, output = cli(
        "convert", tmp_path / "mems.pcd", "--sensor-file", tmp_path / "sensor.toml",
        "--out", tmp_path / "ds",
    )  # fmt: skip
    assert code == 1 and "the beam table's 16 beams explain" in output, output


def test_two_sensors_in_one_folder_are_an_error_naming_both(tmp_path: Path) -> None:
    folder = tmp_path / "mixed"
    folder.mkdir()
    (folder / "scan_1.pcd").symlink_to(real_file("pcd/velodyne_vlp32.pcd"))
    (folder / "scan_2.pcd").symlink_to(real_file("pcd/hesai_xt16.pcd"))
    code, output = cli("convert", folder, "--out", tmp_path / "ds")
    assert code == 1 and output.count("\n") == 1, output
    assert "scan_2.pcd: its 16 beams are not the 32 this log's rings were learnt from" in output
    assert "scan_1.pcd" in output and "one sensor's scans in a folder" in output


def test_an_uneven_fan_gets_no_invented_beam() -> None:
    regular = np.deg2rad([-7.0, -5, -3, -1, 3, 5, 7])  # +1 deg silent in a 2-deg fan
    filled, index = fill_gaps(regular)
    np.testing.assert_allclose(np.rad2deg(filled), [-7, -5, -3, -1, 1, 3, 5, 7])
    assert index.tolist() == [0, 1, 2, 3, 5, 6, 7]
    # a 4-deg gap beside a 2-deg and a 1.9-deg spacing, then 0.1: a fan that is uneven
    uneven = np.deg2rad([-1.0, 0, 0.1, 2, 3, 5, 9, 10.9, 11, 15])
    kept, index = fill_gaps(uneven)
    np.testing.assert_allclose(kept, uneven)
    assert index.tolist() == list(range(10))


def test_times_since_the_epoch_in_the_points_time_the_frames(tmp_path: Path) -> None:
    """Files named without times: each frame's time is its sweep's earliest point time
    (float64 seconds since the epoch), the offsets kept."""
    folder = tmp_path / "scans"
    folder.mkdir()
    points = spinning_scan(BEAMS_16, columns=900)
    turn = np.tile(np.arange(900) / 900 * 0.1, 16)  # 100 ms a turn
    for i, start in enumerate((1_600_000_000.0, 1_600_000_000.1)):
        write_pcd(folder / f"scan_{chr(97 + i)}.pcd", points, {"time": start + turn})
    ds, output = convert(folder, "--out", tmp_path / "ds")
    assert "times from each sweep's earliest point time" in output
    stamps = [ds.frame(i).timestamp_ns for i in range(2)]
    assert stamps == [1_600_000_000_000_000_000, 1_600_000_000_100_000_000]
    offsets = ds.frame(0).lidar["lidar"].time_offset_ns
    np.testing.assert_allclose(offsets, np.round(turn * 1e9), atol=1_000)


def test_viewpoints_give_the_frames_their_poses(tmp_path: Path) -> None:
    """Clouds registered into one map, each with the sensor's pose as its VIEWPOINT: the
    points come back to the sensor frame and the frames keep the trajectory."""
    folder = tmp_path / "map"
    folder.mkdir()
    local = spinning_scan(BEAMS_16, columns=900)
    for i, x in enumerate((0.0, 10.0)):
        write_pcd(folder / f"{i}.pcd", local + np.array([x, 0, 0]), viewpoint=f"{x} 0 0 1 0 0 0")
    ds, output = convert(folder, "--out", tmp_path / "ds")
    assert "poses from the files' VIEWPOINTs (1 of 2 not the identity)" in output
    for i, x in enumerate((0.0, 10.0)):
        frame = ds.frame(i)
        np.testing.assert_allclose(frame.world_from_ego[:3, 3], [x, 0, 0])
        np.testing.assert_allclose(frame.lidar["lidar"].xyz, local, atol=1e-4)
    write_pcd(tmp_path / "bad.pcd", local, viewpoint="0 0 0 0 0 0 0")
    code, output = cli("convert", tmp_path / "bad.pcd", "--out", tmp_path / "bad")
    assert code == 1 and "VIEWPOINT" in output and "quaternion" in output, output


def test_a_field_read_per_point_must_have_count_one(tmp_path: Path) -> None:
    points = spinning_scan(BEAMS_16, columns=900)
    write_pcd(tmp_path / "two.pcd", points)
    raw = (tmp_path / "two.pcd").read_bytes()
    header, body = raw.split(b"DATA binary\n")
    header = header.replace(b"FIELDS x y z", b"FIELDS x y z intensity")
    header = header.replace(b"SIZE 4 4 4", b"SIZE 4 4 4 4").replace(b"TYPE F F F", b"TYPE F F F F")
    header = header.replace(b"COUNT 1 1 1", b"COUNT 1 1 1 2")
    records = np.frombuffer(body, "<f4").reshape(-1, 3)
    wide = np.concatenate([records, np.ones((len(records), 2), "<f4")], axis=1)
    (tmp_path / "two.pcd").write_bytes(header + b"DATA binary\n" + wide.tobytes())
    code, output = cli("convert", tmp_path / "two.pcd", "--out", tmp_path / "ds")
    assert code == 1 and "'intensity' has COUNT 2; expected 1" in output, output


def test_rows_in_firing_order_are_ranked_by_elevation(tmp_path: Path) -> None:
    """An organised cloud whose rows are lasers in a VLP-16's firing order (-15, +1, -13,
    +3 ... deg): each row is a ring, ranked by its elevation, as a laser field would be."""
    firing = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15.0])
    points = spinning_scan(firing, columns=512)
    write_pcd(tmp_path / "vlp16.pcd", points, width=512, height=16)
    ds, output = convert(tmp_path / "vlp16.pcd", "--out", tmp_path / "ds")
    assert "16 rings from the rows of the organised cloud, rows renumbered by elevation" in output
    rank = np.argsort(np.argsort(firing))
    np.testing.assert_array_equal(ds.frame(0).lidar["lidar"].ring, np.repeat(rank, 512))
    cal = ds.calibration(ds.log_ids[0])["lidar"]
    np.testing.assert_allclose(np.rad2deg(cal.beam_elevations), np.sort(firing), atol=0.01)
