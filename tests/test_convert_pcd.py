"""`gsf-data convert --from pcd`: the shared real scans (VLP-16 with its channel field, VLP-32C
and Hesai XT16 with x, y, z only and the XT16's factory table), folders written here (open3d
PCDs, .bin records, an organised cloud), sensor files and their faults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from real_data import real_file

from gsf_data.cli import main
from gsf_data.convert.pcd_file import read_pcd
from gsf_data.convert.sensor_file import read_beam_table
from gsf_data.store.dataset import Dataset
from gsf_data.store.validate import validate


def cli(*args: object) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


def convert(*args: object) -> tuple[Dataset, str]:
    out = Path(str(args[args.index("--out") + 1]))
    code, output = cli("convert", *args)
    assert code == 0, output
    assert validate(out).ok
    return Dataset.open(out), output


def test_vlp16_rings_from_its_channel_field(tmp_path: Path) -> None:
    """The channel field numbers lasers from 1 (the -15 deg laser 0 is absent): rings are
    renumbered by elevation, 15 of them, one per channel; intensity is a byte."""
    source = real_file("pcd/velodyne_vlp16.pcd")
    ds, output = convert(source, "--out", tmp_path / "ds")
    assert "15 rings from the laser numbers, renumbered by elevation" in output
    assert "per-point time field not kept" in output  # its time_stamp is a packet's clock
    scan = ds.frame(0).lidar["lidar"]
    channel = read_pcd(source).fields["channel"]
    assert len(scan) == len(channel) == 14_831
    np.testing.assert_array_equal(scan.ring, channel.astype(np.int16) - 1)
    cal = ds.calibration(ds.log_ids[0])["lidar"]
    assert cal.intensity_units == "uint8" and len(cal.beam_elevations) == 15
    # the VLP-16's beams: every 2 deg from -13 to +15 (channel k at 2k - 15 deg)
    np.testing.assert_allclose(np.rad2deg(cal.beam_elevations), np.arange(-13, 16, 2), atol=0.05)
    assert scan.time_offset_ns is None
    assert ds.frame(0).source_id == "velodyne_vlp16.pcd" and ds.log_ids == ("velodyne_vlp16",)


def test_xt16_rings_through_its_factory_table(tmp_path: Path) -> None:
    """With the factory table in a sensor file the rings come from it; without, from the
    points' elevations: the two agree on >= 99 % of points, the elevations within 0.1 deg."""
    table_path = real_file("pcd/PandarXT16.csv")
    folder = tmp_path / "xt16"
    folder.mkdir()
    (folder / "0.pcd").symlink_to(real_file("pcd/hesai_xt16.pcd"))
    (tmp_path / "xt16.toml").write_text(
        f'name = "xt16"\nmodel = "Hesai PandarXT-16"\nbeam_table = "{table_path}"\n'
        "translation = [0.5, 0.0, 1.9]\n"
    )
    with_table, output = convert(
        folder, "--from", "pcd", "--sensor-file", tmp_path / "xt16.toml", "--out", tmp_path / "a"
    )
    assert "16 rings recovered" in output
    without, _ = convert(folder, "--from", "pcd", "--out", tmp_path / "b")
    a = with_table.frame(0).lidar["xt16"].ring
    b = without.frame(0).lidar["lidar"].ring
    assert np.mean(a == b) >= 0.99
    table = read_beam_table(table_path)
    recovered = without.calibration(without.log_ids[0])["lidar"].beam_elevations
    np.testing.assert_allclose(np.rad2deg(recovered), np.sort(table.elevation_deg), atol=0.1)
    cal = with_table.calibration(with_table.log_ids[0])["xt16"]
    assert cal.model == "Hesai PandarXT-16" and cal.ego_from_sensor[2, 3] == pytest.approx(1.9)
    assert cal.intensity_units == "unknown"
    assert "no intensity field" in output


def test_vlp32_rings_recovered(tmp_path: Path) -> None:
    ds, output = convert(real_file("pcd/velodyne_vlp32.pcd"), "--out", tmp_path / "ds")
    cal = ds.calibration(ds.log_ids[0])["lidar"]
    assert "rings recovered" in output
    assert 30 <= len(cal.beam_elevations) <= 32
    ring = ds.frame(0).lidar["lidar"].ring
    assert ring is not None and ring.max() == len(cal.beam_elevations) - 1


def spinning_scan(beams_deg: np.ndarray, columns: int = 900, distance: float = 20.0) -> np.ndarray:
    """(B * columns, 3) points of a spinning LiDAR inside a cylinder wall, ring-major."""
    azimuth = np.linspace(-np.pi, np.pi, columns, endpoint=False)
    elevation = np.deg2rad(beams_deg)[:, None]
    return np.stack(
        [
            distance * np.cos(elevation) * np.cos(azimuth),
            distance * np.cos(elevation) * np.sin(azimuth) * np.ones_like(elevation),
            distance * np.sin(elevation) * np.ones_like(azimuth),
        ],
        axis=-1,
    ).reshape(-1, 3)


def test_open3d_folder_in_natural_order(tmp_path: Path) -> None:
    open3d = pytest.importorskip("open3d")
    folder = tmp_path / "scans"
    folder.mkdir()
    beams = np.linspace(-15, 15, 16)
    for i in (1, 2, 10):  # written out of order; natural order is 1, 2, 10
        cloud = open3d.geometry.PointCloud()
        cloud.points = open3d.utility.Vector3dVector(spinning_scan(beams, distance=10.0 + i))
        open3d.io.write_point_cloud(str(folder / f"frame_{i}.pcd"), cloud, compressed=True)
    ds, output = convert(folder, "--out", tmp_path / "ds")
    assert len(ds) == 3 and [ds.frame(i).source_id for i in range(3)] == [
        "frame_1.pcd",
        "frame_2.pcd",
        "frame_10.pcd",
    ]
    assert [ds.frame(i).timestamp_ns for i in range(3)] == [0, 100_000_000, 200_000_000]
    assert "file names are not times" in output
    for i in range(3):
        scan = ds.frame(i).lidar["lidar"]
        expected = np.repeat(np.arange(16), 900)
        np.testing.assert_array_equal(scan.ring, expected)


def test_bin_records_with_a_sensor_file(tmp_path: Path) -> None:
    """nuScenes-style 5-float .bin records (x y z intensity ring), times from ns file names,
    a descending ring field renumbered so that ring 0 is lowest."""
    folder = tmp_path / "bins"
    folder.mkdir()
    beams = np.linspace(-10, 10, 8)
    points = spinning_scan(beams, columns=400)
    ring = np.repeat(7 - np.arange(8), 400).astype(np.float32)  # the driver counts from the top
    records = np.column_stack([points, np.full(len(points), 17.0), ring]).astype(np.float32)
    stamps = [1_600_000_000_000_000_000 + k * 50_000_000 for k in range(3)]
    for stamp in stamps:
        records.tofile(folder / f"{stamp}.bin")
    (folder / "sensor.toml").write_text(
        'name = "top"\nintensity_units = "uint8"\ntimestamps = "name_ns"\n'
        'bin_fields = ["x", "y", "z", "intensity", "ring"]\nsplit = "val"\n'
    )
    ds, _ = convert(folder, "--out", tmp_path / "ds")
    assert [ds.frame(i).timestamp_ns for i in range(3)] == stamps
    assert ds.frame(0).split == "val"
    scan = ds.frame(0).lidar["top"]
    np.testing.assert_array_equal(scan.ring, np.repeat(np.arange(8), 400))
    np.testing.assert_allclose(scan.intensity, 17.0)
    assert ds.calibration(ds.log_ids[0])["top"].intensity_units == "uint8"


def test_organised_cloud_rows_are_rings(tmp_path: Path) -> None:
    """An organised PCD (HEIGHT 8 rows, top row first as Ouster writes), NaN or x = y = z = 0
    (Ouster's driver) for no return: rows become rings from the lowest, columns azimuth_idx,
    the points without a return dropped and counted; a uint32 per-point time in ns is kept as
    time_offset_ns."""
    beams = np.linspace(10, -10, 8)  # row 0 is the top beam
    points = spinning_scan(beams, columns=256).astype(np.float32)
    points[5] = np.nan
    points[700:900] = 0.0
    t = np.tile(np.arange(256, dtype=np.uint32) * 390_625, 8)  # 100 ms over a turn
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z t\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n"
        "WIDTH 256\nHEIGHT 8\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2048\nDATA binary\n"
    )
    record = np.zeros(2048, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<u4")])
    record["x"], record["y"], record["z"], record["t"] = *points.T, t
    (tmp_path / "os.pcd").write_bytes(header.encode() + record.tobytes())
    ds, output = convert(tmp_path / "os.pcd", "--out", tmp_path / "ds")
    assert "201 points dropped (NaN/inf, or x = y = z = 0: no return)" in output
    scan = ds.frame(0).lidar["lidar"]
    assert len(scan) == 1847 and scan.num_invalid_dropped == 201
    keep = np.ones(2048, bool)
    keep[5] = False
    keep[700:900] = False
    np.testing.assert_array_equal(scan.ring, (7 - np.repeat(np.arange(8), 256))[keep])
    np.testing.assert_array_equal(scan.azimuth_idx, np.tile(np.arange(256), 8)[keep])
    np.testing.assert_array_equal(scan.time_offset_ns, t[keep].astype(np.int32))


def test_organised_cloud_with_a_ring_field_keeps_its_columns(tmp_path: Path) -> None:
    """Ouster's organised PCD with its ring field (uint16, 0 at the top beam) and x = y = z = 0
    for no return: rings from the field, ring 0 lowest; columns are azimuth_idx all the same."""
    beams = np.linspace(10, -10, 8)  # row 0 is the top beam, ring 0 in the driver's numbering
    points = spinning_scan(beams, columns=256).astype(np.float32)
    points[300:340] = 0.0
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity ring\nSIZE 4 4 4 4 2\n"
        "TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH 256\nHEIGHT 8\nVIEWPOINT 0 0 0 1 0 0 0\n"
        "POINTS 2048\nDATA binary\n"
    )
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2")]
    record = np.zeros(2048, dtype=fields)
    record["x"], record["y"], record["z"] = points.T
    record["intensity"], record["ring"] = 20.0, np.repeat(np.arange(8), 256)
    (tmp_path / "os.pcd").write_bytes(header.encode() + record.tobytes())
    ds, _ = convert(tmp_path / "os.pcd", "--out", tmp_path / "ds")
    scan = ds.frame(0).lidar["lidar"]
    keep = np.ones(2048, bool)
    keep[300:340] = False
    assert len(scan) == 2008 and scan.num_invalid_dropped == 40
    np.testing.assert_array_equal(scan.ring, (7 - np.repeat(np.arange(8), 256))[keep])
    np.testing.assert_array_equal(scan.azimuth_idx, np.tile(np.arange(256), 8)[keep])


def test_a_cloud_not_from_a_spinning_lidar_keeps_no_rings(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(20_000, 3))
    directions[:, 2] = np.abs(directions[:, 2]) * 0.2
    points = (directions / np.linalg.norm(directions, axis=1, keepdims=True) * 20).astype("<f4")
    header = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 20000\nHEIGHT 1\n"
        "POINTS 20000\nDATA binary\n"
    )
    (tmp_path / "mems.pcd").write_bytes(header.encode() + points.tobytes())
    ds, output = convert(tmp_path / "mems.pcd", "--out", tmp_path / "ds")
    assert "no rings:" in output
    assert ds.frame(0).lidar["lidar"].ring is None
    assert ds.calibration(ds.log_ids[0])["lidar"].beam_elevations is None
    code, out = cli("simulate-lidar", tmp_path / "ds", "--out", tmp_path / "ld", "--beams", "4")
    assert code != 0 and "error:" in out and "Traceback" not in out


def test_sensor_file_faults_are_one_error_line(tmp_path: Path) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    spinning_scan(np.linspace(-15, 15, 16)).astype(np.float32).tofile(folder / "scan.bin")
    cases = {
        'nmae = "x"\n': "unknown keys ['nmae']",
        'intensity_units = "percent"\n': "key 'intensity_units': expected one of",
        'beam_table = "missing.csv"\n': "missing.csv",
        "translation = [1, 2]\n": "key 'translation': expected 3 finite numbers",
        'timestamps = "name_ns"\n': "does not end with a number",
    }
    for i, (text, expected) in enumerate(cases.items()):
        (folder / "sensor.toml").write_text(text + 'bin_fields = ["x", "y", "z"]\n')
        code, out = cli("convert", folder, "--out", tmp_path / f"out{i}")
        assert code != 0 and out.startswith("error:") and expected in out, (text, out)
        assert "Traceback" not in out and not (tmp_path / f"out{i}").exists()
    # 14,400 points of 3 floats are 10,800 records of 4: one float more is a cut record
    np.append(spinning_scan(np.linspace(-15, 15, 16)), 1.0).astype(np.float32).tofile(
        folder / "scan.bin"
    )
    (folder / "sensor.toml").write_text('bin_fields = ["x", "y", "z", "intensity"]\n')
    code, out = cli("convert", folder, "--out", tmp_path / "cut")
    assert code != 0 and "scan.bin" in out and "16-byte records" in out


def test_a_changed_sensor_file_is_not_resumed_as_the_same_input(tmp_path: Path) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    spinning_scan(np.linspace(-15, 15, 16)).astype(np.float32).tofile(folder / "0.bin")
    (folder / "sensor.toml").write_text('bin_fields = ["x", "y", "z"]\n')
    convert(folder, "--out", tmp_path / "ds")
    code, out = cli("convert", folder, "--out", tmp_path / "ds")
    assert code == 0 and "already converted" in out
    (folder / "sensor.toml").write_text('bin_fields = ["x", "y", "z"]\nname = "other"\n')
    code, out = cli("convert", folder, "--out", tmp_path / "ds")
    assert code != 0 and "already converted" not in out


def test_a_sensor_file_for_other_inputs_is_refused(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text('name = "x"\n')
    code, out = cli(
        "convert",
        real_file("mcap/kitti_000000_ros2.mcap"),
        "--sensor-file",
        tmp_path / "s.toml",
        "--out",
        tmp_path / "o",
    )
    assert code != 0 and "--sensor-file:" in out


def test_nuscenes_pcd_bin_by_its_name_and_a_wrong_record_refused(tmp_path: Path) -> None:
    """A `*.pcd.bin` reads as nuScenes' 5-float records by default: the shared keyframe's
    points and rings as stored. The same bytes named `.bin` (KITTI's 4 floats by default)
    divide into 16-byte records too, but would be every point's fields shifted into the
    next: refused in one line naming the record that reads as a scan."""
    source = next(real_file("nuscenes").glob("*LIDAR_TOP*.pcd.bin"))
    records = np.fromfile(source, "<f4").reshape(-1, 5)
    folder = tmp_path / "nuscenes"
    folder.mkdir()
    (folder / source.name).symlink_to(source)
    ds, output = convert(folder, "--out", tmp_path / "ds")
    assert "32 rings from the laser numbers" in output
    scan = ds.frame(0).lidar["lidar"]
    assert len(scan) == len(records) == 34_688
    np.testing.assert_array_equal(np.column_stack([scan.x, scan.y, scan.z]), records[:, :3])
    np.testing.assert_array_equal(scan.intensity, records[:, 3])
    np.testing.assert_array_equal(scan.ring, records[:, 4].astype(np.int16))

    assert "times from the numbers ending the file names (us)" in output
    assert ds.frame(0).timestamp_ns == 1532402927647951 * 1000

    renamed = tmp_path / "renamed"
    renamed.mkdir()
    (renamed / "000000.bin").symlink_to(source)
    code, out = cli("convert", renamed, "--out", tmp_path / "wrong")
    assert code != 0 and out.startswith("error:") and "Traceback" not in out
    assert "000000.bin" in out and "16-byte records" in out and "records of 5 float32" in out
    assert "bin_fields" in out and not (tmp_path / "wrong").exists()


def test_a_bin_record_that_does_not_fit_names_the_one_that_does(tmp_path: Path) -> None:
    """KITTI's 4-float scan given 5 fields (its size does not divide), and 3-float x, y, z
    records given KITTI's 4 (it divides): each refused, naming the record length that reads
    as a scan; an x, y, z cloud in no order has no such length, and its record is trusted."""
    kitti = tmp_path / "kitti"
    kitti.mkdir()
    (kitti / "000000.bin").symlink_to(real_file("kitti/training/velodyne/000000.bin"))
    (kitti / "sensor.toml").write_text('bin_fields = ["x", "y", "z", "intensity", "ring"]\n')
    code, out = cli("convert", kitti, "--out", tmp_path / "k")
    assert code != 0 and "records of 4 float32 (KITTI's .bin" in out, out

    xyz = tmp_path / "xyz"
    xyz.mkdir()
    points = spinning_scan(np.linspace(-15, 15, 16)).astype(np.float32)
    points.tofile(xyz / "scan.bin")  # 14,400 points: 43,200 floats, also 10,800 records of 4
    code, out = cli("convert", xyz, "--out", tmp_path / "x")
    assert code != 0 and "records of 3 float32;" in out, out

    # no-return marks (x = y = z = 0) are near each other under any record: they are left out
    marked = np.fromfile(real_file("kitti/training/velodyne/000000.bin"), "<f4").reshape(-1, 4)
    marked[np.arange(len(marked)) % 1000 < 300] = 0.0  # 30 % of the points, in runs
    zeros = tmp_path / "zeros"
    zeros.mkdir()
    marked.tofile(zeros / "000000.bin")
    (zeros / "sensor.toml").write_text('bin_fields = ["x", "y", "z", "intensity", "ring"]\n')
    code, out = cli("convert", zeros, "--out", tmp_path / "z")
    assert code != 0 and "records of 4 float32 (KITTI's .bin" in out, out
    # two points tell nothing of the record: trusted
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    np.array([[10, 0, 0], [0, -20, 1]], np.float32).tofile(tiny / "scan.bin")
    (tiny / "sensor.toml").write_text('bin_fields = ["x", "y", "z"]\n')
    ds, _ = convert(tiny, "--out", tmp_path / "t")
    assert len(ds.frame(0).lidar["lidar"]) == 2

    shuffled = tmp_path / "shuffled"
    shuffled.mkdir()
    np.random.default_rng(0).permutation(points).tofile(shuffled / "scan.bin")
    (shuffled / "sensor.toml").write_text('bin_fields = ["x", "y", "z"]\n')
    ds, _ = convert(shuffled, "--out", tmp_path / "s")
    assert len(ds.frame(0).lidar["lidar"]) == len(points)


def test_times_from_the_numbers_ending_the_file_names(tmp_path: Path) -> None:
    """With timestamps = "auto", names ending in times since the epoch give the frames' times
    (nuScenes' sweeps); names ending in small numbers, or in times out of order, are spaced by
    the interval in the files' order; an explicit unit reads the numbers the names end with."""
    scan = spinning_scan(np.linspace(-15, 15, 16)).astype(np.float32)

    def folder(name: str, stems: list[str], sensor: str = "") -> Path:
        path = tmp_path / name
        path.mkdir()
        for stem in stems:
            scan.tofile(path / f"{stem}.bin")
        (path / "sensor.toml").write_text('bin_fields = ["x", "y", "z"]\n' + sensor)
        return path

    log = "n008-2018-08-01-15-16-36-0400__LIDAR_TOP__"
    sweeps = folder("sweeps", [f"{log}1533151603547590", f"{log}1533151603597638"])
    ds, output = convert(sweeps, "--out", tmp_path / "a")
    assert "from the numbers ending the file names (us)" in output
    assert [ds.frame(i).timestamp_ns for i in range(2)] == [
        1533151603547590_000,
        1533151603597638_000,
    ]
    # scan_2 before scan_10 (natural order): small numbers are no times
    ds, output = convert(folder("small", ["scan_10", "scan_2"]), "--out", tmp_path / "b")
    assert "(file names are not times)" in output
    assert [ds.frame(i).timestamp_ns for i in range(2)] == [0, 100_000_000]
    # times since the epoch that do not increase in the files' order, or two files of one
    # time: an error naming them, never frames spaced by a guess
    stamped = folder("stamped", ["a_1600000000000000100", "b_1600000000000000000"])
    code, output = cli("convert", stamped, "--out", tmp_path / "c")
    assert code == 1 and output.count("\n") == 1, output
    assert (
        "read as times since the epoch (ns), but 'b_1600000000000000000.bin' is not later" in output
    )
    same = folder("same", ["1600000000.1", "1600000000.10"])
    code, output = cli("convert", same, "--out", tmp_path / "e")
    assert code == 1 and "is not later than" in output
    assert "'1600000000.10.bin'" in output and "'1600000000.1.bin'" in output
    mixed = folder("mixed", ["a_5", "b_1533151603547590"])  # one number is no time
    ds, output = convert(mixed, "--out", tmp_path / "m")
    assert [ds.frame(i).timestamp_ns for i in range(2)] == [0, 100_000_000]
    # decimal seconds in order of their value: .10 s before .9 s; to the nanosecond (19
    # digits: a float would be off by up to ~100 ns)
    decimals = folder("decimals", ["1600000000.9", "1600000000.10", "1600000000.987654321"])
    ds, output = convert(decimals, "--out", tmp_path / "s")
    assert [ds.frame(i).timestamp_ns for i in range(3)] == [
        1_600_000_000_100_000_000,
        1_600_000_000_900_000_000,
        1_600_000_000_987_654_321,
    ]
    explicit = folder("explicit", ["cam_1000", "cam_2000"], 'timestamps = "name_ms"\n')
    ds, output = convert(explicit, "--out", tmp_path / "d")
    assert [ds.frame(i).timestamp_ns for i in range(2)] == [1_000_000_000, 2_000_000_000]
    backwards = folder("backwards", ["a_2000", "b_1000"], 'timestamps = "name_ms"\n')
    code, out = cli("convert", backwards, "--out", tmp_path / "e")
    assert code != 0 and "'b_1000.bin' is not later than 'a_2000.bin'" in out, out
