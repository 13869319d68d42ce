"""LD-LiDAR simulation: beams, columns, detection maps, ring recovery, the derived dataset."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from real_data import real_file

from gsf_data.cli import main
from gsf_data.geometry.points_in_boxes import count_points_in_boxes
from gsf_data.geometry.spherical import azimuth_columns, estimate_azimuth_step
from gsf_data.lidar.beams import select_beams
from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdScanSimulator, LdSpec, scan_key
from gsf_data.lidar.pd_map import DetectionProbabilityMap, builtin_ld, load_pd_map
from gsf_data.lidar.ring_recovery import recover_rings
from gsf_data.lidar.stats import lidar_stats
from gsf_data.sim.synth_job import SyntheticLog, SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.manifest import Manifest
from gsf_data.store.validate import validate

HD_ELEVATIONS = np.deg2rad(np.linspace(-24.8, 2.0, 64))


@pytest.fixture(scope="module")
def hd_frame():
    log = SyntheticLog(SynthSpec(logs=1, frames=1, rig="none", seed=5), 0)
    return log.frame(0), log.calibration()[0]


@pytest.fixture(scope="module")
def hd_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ld") / "hd"
    synthesize(out, SynthSpec(logs=2, frames=2, rig="none", seed=21), progress=False)
    return out


def test_beam_and_azimuth_subsampling_is_exact(hd_frame) -> None:
    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    spec = LdSpec(beams=13, azimuth_subsample=10, azimuth_phase=3, pd_map="none")
    out = LdScanSimulator(spec, calibration, None)(scan, scan_key(0, "l", 0, "s")).scan
    kept = select_beams(calibration.beam_elevations, num_beams=13)
    expected = np.isin(scan.ring, kept) & (scan.azimuth_idx % 10 == 3)
    assert len(out) == expected.sum()
    np.testing.assert_array_equal(out.x, scan.x[expected])
    np.testing.assert_array_equal(kept[out.ring], scan.ring[expected])  # renumbered 0..12
    np.testing.assert_array_equal(out.azimuth_idx * 10 + 3, scan.azimuth_idx[expected])
    assert sorted(set(out.ring.tolist())) == list(range(13))
    assert out.azimuth_idx.max() < 180 and len(out) <= 13 * 180


def test_beam_selection_rules() -> None:
    kept = select_beams(HD_ELEVATIONS, num_beams=13)
    assert len(kept) == 13 and kept[0] == 0 and kept[-1] == 63
    assert np.all(np.diff(kept) >= 4)
    assert select_beams(HD_ELEVATIONS, keep_beams=[5, 0, 5]).tolist() == [0, 5]
    assert select_beams(HD_ELEVATIONS, target_elevations_deg=[-24.8, 0.0]).tolist() == [0, 58]
    with pytest.raises(ValueError, match="70 beams but lidar has 64"):
        select_beams(HD_ELEVATIONS, num_beams=70)
    with pytest.raises(ValueError, match="outside lidar's field of view"):
        select_beams(HD_ELEVATIONS, target_elevations_deg=[10.0])
    with pytest.raises(ValueError, match="do not exist"):
        select_beams(HD_ELEVATIONS, keep_beams=[64])


def test_detection_map_keep_rate_within_binomial_tolerance(hd_frame) -> None:
    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    # two range bins with different probabilities, one intensity bin
    table = DetectionProbabilityMap(
        "test", np.array([0.0, 20.0, 1000.0]), np.array([0.0, 1.0]), np.array([[0.8], [0.8]])
    )
    spec = LdSpec(beams=64, azimuth_subsample=1, pd_map="test")
    out = LdScanSimulator(spec, calibration, table)(scan, scan_key(1, "l", 0, "s")).scan
    n, rate = len(scan), len(out) / len(scan)
    assert abs(rate - 0.8) < 4 * np.sqrt(0.8 * 0.2 / n)
    # a range-dependent map keeps near points more often than far ones, at the table's rates
    ld = builtin_ld()
    out = LdScanSimulator(spec, calibration, ld)(scan, scan_key(1, "l", 0, "s")).scan
    for lo, hi in ((5.0, 15.0), (40.0, 60.0)):

        def in_band(s: LidarScan, lo=lo, hi=hi) -> np.ndarray:
            r = np.sqrt(s.x.astype(float) ** 2 + s.y**2 + s.z**2)
            return (r >= lo) & (r < hi)

        src = in_band(scan)
        expected = ld(
            np.sqrt(scan.x[src].astype(float) ** 2 + scan.y[src] ** 2 + scan.z[src] ** 2),
            scan.intensity[src],
        )
        kept = in_band(out).sum()
        assert abs(kept - expected.sum()) < 4 * np.sqrt(np.sum(expected * (1 - expected))) + 1


def test_drops_depend_only_on_the_key(hd_frame) -> None:
    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    sim = LdScanSimulator(LdSpec(), calibration, builtin_ld())
    a = sim(scan, scan_key(3, "log", 0, "lidar_top")).scan
    b = sim(scan, scan_key(3, "log", 0, "lidar_top")).scan
    c = sim(scan, scan_key(4, "log", 0, "lidar_top")).scan
    np.testing.assert_array_equal(a.x, b.x)
    assert len(a) != len(c) or not np.array_equal(a.x, c.x)


def test_scans_without_rings_or_columns(hd_frame) -> None:
    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    bare = LidarScan(scan.x, scan.y, scan.z, scan.intensity, None, None, scan.timestamp_ns)
    # the synthetic sensor's columns come back from atan2 and the calibrated step...
    np.testing.assert_array_equal(
        azimuth_columns(scan.x, scan.y, calibration.azimuth_step), scan.azimuth_idx
    )
    # ...and the step itself can be estimated
    assert np.isclose(np.rad2deg(estimate_azimuth_step(scan.x, scan.y, scan.ring)), 0.2, atol=1e-3)
    recovered = recover_rings(bare.x, bare.y, bare.z, calibration.beam_elevations)
    assert recovered.method == "beam_table"
    assert np.mean(recovered.ring == scan.ring) > 0.999
    spec = LdSpec(beams=13, azimuth_subsample=10, pd_map="none")
    with_fields = LdScanSimulator(spec, calibration, None)(scan, np.uint64(1))
    without = LdScanSimulator(spec, calibration, None)(bare, np.uint64(1))
    assert without.ring_source == "beam_table" and with_fields.ring_source == "field"
    assert abs(len(without.scan) - len(with_fields.scan)) <= 0.001 * len(with_fields.scan)


def test_invalid_points_dropped_and_counted_and_empty_scans_pass(hd_frame) -> None:
    _, calibration = hd_frame
    xyz = np.array([[10.0, 0, 0], [np.nan, 0, 0], [5, np.inf, 0]], np.float32)
    scan = LidarScan(
        xyz[:, 0],
        xyz[:, 1],
        xyz[:, 2],
        np.ones(3, np.float32),
        np.array([0, 0, 0], np.int16),
        np.array([0, 0, 0], np.int32),
        0,
    )
    sim = LdScanSimulator(LdSpec(beams=64, azimuth_subsample=1, pd_map="none"), calibration, None)
    out = sim(scan, np.uint64(0)).scan
    assert len(out) == 1 and out.num_invalid_dropped == 2
    empty = LidarScan(
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        np.zeros(0, np.int16),
        np.zeros(0, np.int32),
        0,
    )
    assert len(sim(empty, np.uint64(0)).scan) == 0


def test_pd_map_files(tmp_path: Path) -> None:
    ld = builtin_ld()
    path = tmp_path / "map.json"
    path.write_text(json.dumps(ld.to_json()))
    again = load_pd_map(str(path))
    r, i = np.array([3.0, 45.0, 200.0]), np.array([0.05, 0.3, 0.9])
    np.testing.assert_allclose(again(r, i), ld(r, i))
    csv = tmp_path / "map.csv"
    csv.write_text(
        "range_min,range_max,intensity_min,intensity_max,probability\n"
        "0,50,0,1,1.0\n50,100,0,1,0.0\n"
    )
    table = load_pd_map(str(csv))
    np.testing.assert_allclose(
        table(np.array([0.0, 25.0, 50.0, 75.0, 90.0]), np.full(5, 0.5)), [1.0, 1.0, 0.5, 0.0, 0.0]
    )
    assert load_pd_map("none") is None
    with pytest.raises(ValueError, match="unknown builtin"):
        load_pd_map("builtin:nope")
    with pytest.raises(ValueError, match="not found"):
        load_pd_map(str(tmp_path / "missing.json"))


def test_kitti_scan_rings_recovered_from_scan_order() -> None:
    points = np.fromfile(real_file("kitti/training/velodyne/000000.bin"), np.float32).reshape(-1, 4)
    recovered = recover_rings(points[:, 0], points[:, 1], points[:, 2])
    assert recovered.method == "scan_order"
    assert recovered.num_rings == 64
    assert np.all(np.diff(recovered.elevations) > 0)
    assert (
        -25.5
        < np.rad2deg(recovered.elevations[0])
        < -23
        < 2
        < np.rad2deg(recovered.elevations[-1])
        < 3.5
    )


def test_nuscenes_rings_recovered_with_the_ring_field_hidden() -> None:
    sweep = real_file("nuscenes/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin")
    points = np.fromfile(sweep, np.float32).reshape(-1, 5)
    true_ring = points[:, 4].astype(np.int64)
    recovered = recover_rings(points[:, 0], points[:, 1], points[:, 2])
    assert recovered.method == "scan_order" and recovered.num_rings == 32
    assert np.mean(recovered.ring == true_ring) > 0.93
    # the misses are stray near returns (off the ego's own body); beyond 2 m nearly all agree
    beyond = np.hypot(points[:, 0], points[:, 1]) > 2.0
    assert np.mean(recovered.ring[beyond] == true_ring[beyond]) > 0.99


def test_points_in_boxes_reproduce_nuscenes_annotations() -> None:
    sample = json.loads(real_file("nuscenes/sample.json").read_text())
    points = np.fromfile(
        real_file("nuscenes/" + Path(sample["lidar_file"]).name), np.float32
    ).reshape(-1, 5)
    boxes = np.array([b["box_lidar_centre_xyz_lwh_yaw"] for b in sample["boxes"]])
    annotated = np.array([b["num_lidar_pts"] for b in sample["boxes"]])
    counts = count_points_in_boxes(points[:, :3], boxes[:, :3], boxes[:, 3:6], boxes[:, 6])
    assert np.mean(counts == annotated) > 0.85
    assert np.abs(counts - annotated).sum() <= 40


def test_simulate_lidar_dataset(hd_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "ld"
    result = CliRunner().invoke(
        main,
        [
            "simulate-lidar",
            str(hd_dataset),
            "--out",
            str(out),
            "--beams",
            "13",
            "--azimuth-subsample",
            "10",
        ],
    )
    assert result.exit_code == 0, result.output
    assert validate(out).ok
    manifest = Manifest.load(out)
    assert manifest.parent is not None and manifest.provenance["spec"]["beams"] == 13
    assert set(manifest.components) == {"lidar/lidar_top", "boxes", "calibration"}
    ld, hd = Dataset.open(out), Dataset.open(hd_dataset)
    frame, parent_frame = ld.frame(1), hd.frame(1)
    calibration = frame.calibration["lidar_top"]
    assert len(calibration.beam_elevations) == 13
    assert np.isclose(np.rad2deg(calibration.azimuth_step), 2.0)
    np.testing.assert_array_equal(frame.world_from_ego, parent_frame.world_from_ego)
    scan = frame.lidar["lidar_top"]
    elevation = np.arctan2(scan.z, np.hypot(scan.x, scan.y))
    assert np.max(np.abs(elevation - calibration.beam_elevations[scan.ring])) < 1e-4
    points = scan.xyz.astype(float) + calibration.ego_from_sensor[:3, 3]
    boxes = frame.boxes
    np.testing.assert_array_equal(
        boxes.num_lidar_points, count_points_in_boxes(points, boxes.centres, boxes.dims, boxes.yaw)
    )
    assert boxes.num_lidar_points.sum() < parent_frame.boxes.num_lidar_points.sum() / 20
    stats_hd, stats_ld = lidar_stats(hd, "lidar_top"), lidar_stats(ld, "lidar_top")
    assert (stats_hd.beams, stats_hd.angular_step_deg) == (64, 0.2)
    assert stats_hd.max_points_per_scan <= 115_200
    assert (stats_ld.beams, stats_ld.angular_step_deg) == (13, 2.0)
    assert stats_ld.max_points_per_scan <= 2_340
    # a rerun of the finished job does nothing; other settings are refused
    again = CliRunner().invoke(main, ["simulate-lidar", str(hd_dataset), "--out", str(out)])
    assert again.exit_code == 0
    other = CliRunner().invoke(
        main, ["simulate-lidar", str(hd_dataset), "--out", str(out), "--beams", "8"]
    )
    assert other.exit_code == 1 and "other settings" in other.output


def test_same_bytes_whatever_the_worker_count(hd_dataset: Path, tmp_path: Path) -> None:
    spec = LdSpec(seed=9)
    one = simulate_lidar(hd_dataset, tmp_path / "one", spec, workers=1, progress=False)
    two = simulate_lidar(hd_dataset, tmp_path / "two", spec, workers=2, progress=False)
    assert [f.sha256 for f in one.files()] == [f.sha256 for f in two.files()]


def test_cli_errors_are_one_line(hd_dataset: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    bad = runner.invoke(
        main,
        ["simulate-lidar", str(hd_dataset), "--out", str(tmp_path / "x"), "--lidar", "velodyne"],
    )
    assert bad.exit_code == 1 and "available: ['lidar_top']" in bad.output
    bad = runner.invoke(
        main, ["simulate-lidar", str(hd_dataset), "--out", str(tmp_path / "x"), "--beams", "65"]
    )
    assert bad.exit_code == 1 and "65 beams" in bad.output
    stats = runner.invoke(main, ["lidar-stats", str(hd_dataset), "--json"])
    assert stats.exit_code == 0 and json.loads(stats.output)[0]["beams"] == 64


def test_uncalibrated_step_is_estimated_on_the_source_scan(hd_frame) -> None:
    from gsf_data.lidar.ld_job import _ld_calibration

    frame, calibration = hd_frame
    bare = dataclasses.replace(calibration, azimuth_step=None)
    sim = LdScanSimulator(LdSpec(beams=13, azimuth_subsample=2, pd_map="none"), bare, None)
    result = sim(frame.lidar["lidar_top"], np.uint64(0))
    assert np.isclose(np.rad2deg(sim.source_step), 0.2, atol=1e-3)
    ld = _ld_calibration(sim, {"scans": [result.scan], "beams": [result.kept_elevations]})
    assert np.isclose(np.rad2deg(ld.azimuth_step), 0.4, atol=2e-3)  # k times the source's


@pytest.mark.parametrize("width", [1800, 100_000])
@pytest.mark.parametrize("k", [1, 2, 3, 7, 10, 16])
def test_column_and_ring_tests_match_their_definition(k: int, width: int) -> None:
    """The kernel's branch-free tests (column: multiply-based divisibility, in 32 bits up to
    2^16 columns and 64 beyond; ring: clamped table) keep exactly the finite points with kept
    ring and azimuth_idx % k == phase inside the sweep, for every phase, with rings and
    columns outside the tables and NaNs about."""
    rng = np.random.default_rng(k)
    n = 5000
    ring = rng.integers(-3, 70, n).astype(np.int16)  # the table has 64 beams
    columns = rng.integers(-20, width + 200, n).astype(np.int32)
    xyz = rng.uniform(-50, 50, (3, n)).astype(np.float32)
    xyz[0, rng.random(n) < 0.02] = np.nan
    scan = LidarScan(*xyz, np.ones(n, np.float32), ring, columns, 0)
    calibration = SyntheticLog(SynthSpec(logs=1, frames=1, rig="none"), 0).calibration()[0]
    calibration = dataclasses.replace(calibration, azimuth_step=2 * np.pi / width)
    kept = select_beams(calibration.beam_elevations, num_beams=13)
    for phase in sorted({0, 1 % k, k // 2, k - 1}):
        spec = LdSpec(beams=13, azimuth_subsample=k, azimuth_phase=phase, pd_map="none")
        out = LdScanSimulator(spec, calibration, None)(scan, np.uint64(0)).scan
        expected = (
            np.isin(ring, kept)
            & (columns >= 0)
            & (columns < width)
            & (columns % k == phase)
            & np.isfinite(xyz[0])
        )
        np.testing.assert_array_equal(out.x, xyz[0][expected])
        np.testing.assert_array_equal(kept[out.ring], ring[expected])
        np.testing.assert_array_equal(out.azimuth_idx, columns[expected] // k)
        assert out.num_invalid_dropped == int(np.isnan(xyz[0]).sum())


def test_fused_detection_map_is_the_maps_own_arithmetic(hd_frame) -> None:
    """The kernel evaluates the map inline; its survivors are exactly those of the map's own
    evaluation and the same draws, ranges and intensities beyond the outer bins included."""
    from gsf_data.counter_rng import uniform_array

    ld = builtin_ld()
    odd = DetectionProbabilityMap(
        "odd",
        np.array([0.0, 3.0, 4.0, 30.0, 31.0, 90.0]),
        np.array([0.1, 0.2, 0.7]),
        np.array([[0.9, 0.1], [0.2, 0.8], [1.0, 0.0], [0.5, 0.5], [0.3, 0.95]]),
    )
    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    for table in (ld, odd):
        spec = LdSpec(beams=64, azimuth_subsample=1, pd_map=table.name)
        key = scan_key(7, "l", 0, "s")
        out = LdScanSimulator(spec, calibration, table)(scan, key).scan
        x, y, z = (c.astype(np.float64) for c in (scan.x, scan.y, scan.z))
        r = np.sqrt(x**2 + y**2 + z**2)  # as the kernel: float64 throughout
        keep = uniform_array(key, len(scan)) < table(r, scan.intensity)
        np.testing.assert_array_equal(out.x, scan.x[keep])


@pytest.mark.parametrize("pd_map", ["none", "ld", "incidence"])
def test_per_point_times_follow_their_points(hd_frame, pd_map: str) -> None:
    """A scan's time_offset_ns reaches the LD scan point by point (through beam and column
    choice, the fused map and the incidence-aware one alike)."""
    import dataclasses

    frame, calibration = hd_frame
    scan = frame.lidar["lidar_top"]
    timed = dataclasses.replace(scan, time_offset_ns=np.arange(len(scan), dtype=np.int32))
    ld = builtin_ld()
    incidence = dataclasses.replace(
        ld, incidence_edges_deg=np.array([0.0, 45.0, 90.0]), incidence_factor=np.array([1, 0.5])
    )
    maps = {"none": None, "ld": ld, "incidence": incidence}
    spec = LdSpec(beams=13, azimuth_subsample=10, pd_map="none" if pd_map == "none" else "x")
    out = LdScanSimulator(spec, calibration, maps[pd_map])(timed, scan_key(0, "l", 0, "s")).scan
    assert out.time_offset_ns is not None and len(out.time_offset_ns) == len(out) > 0
    source = out.time_offset_ns  # each LD point's source index, as its time says
    np.testing.assert_array_equal(out.x, scan.x[source])
    np.testing.assert_array_equal(out.z, scan.z[source])
    plain = LdScanSimulator(spec, calibration, maps[pd_map])(scan, scan_key(0, "l", 0, "s")).scan
    assert plain.time_offset_ns is None and len(plain) == len(out)
