"""LD by target angular step (`simulate-lidar --azimuth-step DEG`): the paper's 2 deg from a
sensor whose native step is no divisor of it (KITTI's HDL-64E, about 0.179 deg), where every
10th column gives 1.79 deg and too many points."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.errors import GsfError
from gsf_data.lidar.beams import select_beams
from gsf_data.lidar.ld_simulation import LdScanSimulator, LdSpec
from gsf_data.lidar.stats import achieved_step, lidar_stats
from gsf_data.sim.synth_job import SyntheticLog, SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.lidar_scan import LidarScan

COLUMNS = 2006  # KITTI's HDL-64E: 360 / 2006 = 0.1795 deg a column (the shared scan's 0.1794)
STEP = 2 * np.pi / COLUMNS


def kitti_like_scan() -> tuple[LidarScan, object]:
    """A full sweep of 64 rings x 2006 columns at 10 m, and its calibration."""
    calibration = SyntheticLog(SynthSpec(logs=1, frames=1, rig="none"), 0).calibration()[0]
    calibration = dataclasses.replace(calibration, azimuth_step=STEP)
    elevations = np.asarray(calibration.beam_elevations)
    ring, column = np.meshgrid(np.arange(64), np.arange(COLUMNS), indexing="ij")
    azimuth = (column + 0.5) * STEP - np.pi
    elevation = elevations[ring]
    xyz = 10.0 * np.stack(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    ).reshape(3, -1)
    scan = LidarScan(
        *xyz.astype(np.float32),
        np.ones(xyz.shape[1], np.float32),
        ring.reshape(-1).astype(np.int16),
        column.reshape(-1).astype(np.int32),
        0,
    )
    return scan, calibration


def test_target_step_keeps_the_nearest_native_column_per_target() -> None:
    scan, calibration = kitti_like_scan()
    by_step = LdSpec(beams=13, azimuth_subsample=1, azimuth_step_deg=2.0, pd_map="none")
    out = LdScanSimulator(by_step, calibration, None)(scan, np.uint64(0)).scan
    # the paper's LD: 13 beams x 180 columns = 2,340 points a sweep
    assert len(out) == 13 * 180
    assert sorted(set(out.azimuth_idx.tolist())) == list(range(180))
    # each kept column is the one nearest its target angle j * 2 deg, on the kept beams
    nearest = np.round(np.radians(2.0) * np.arange(180) / STEP).astype(int)
    beams = select_beams(calibration.beam_elevations, num_beams=13)
    expected = np.isin(scan.ring, beams) & np.isin(scan.azimuth_idx, nearest)
    np.testing.assert_array_equal(out.x, scan.x[expected])
    np.testing.assert_array_equal(nearest[out.azimuth_idx], scan.azimuth_idx[expected])
    assert achieved_step(out.x, out.y, out.ring) == pytest.approx(np.radians(2.0), rel=0.06)
    # every 10th column instead: 1.79 deg and 13 x 201 points
    by_ten = LdSpec(beams=13, azimuth_subsample=10, pd_map="none")
    ten = LdScanSimulator(by_ten, calibration, None)(scan, np.uint64(0)).scan
    assert len(ten) == 13 * 201
    assert achieved_step(ten.x, ten.y, ten.ring) == pytest.approx(10 * STEP, rel=1e-3)


def test_target_step_rules() -> None:
    with pytest.raises(GsfError, match="expected no subsample"):
        LdSpec(azimuth_step_deg=2.0)  # the default subsample of 10 beside it
    with pytest.raises(GsfError, match=r"in \[0, 2.0\)"):
        LdSpec(azimuth_subsample=1, azimuth_step_deg=2.0, azimuth_phase_deg=2.5)
    scan, calibration = kitti_like_scan()
    finer = LdSpec(azimuth_subsample=1, azimuth_step_deg=0.1, pd_map="none")
    with pytest.raises(GsfError, match="finer than the source's columns"):
        LdScanSimulator(finer, calibration, None)(scan, np.uint64(0))
    phased = LdSpec(
        beams=13, azimuth_subsample=1, azimuth_step_deg=2.0, azimuth_phase_deg=1.0, pd_map="none"
    )
    out = LdScanSimulator(phased, calibration, None)(scan, np.uint64(0)).scan
    assert len(out) == 13 * 180


def test_cli_azimuth_step_and_lidar_stats_achieved_step(tmp_path: Path) -> None:
    synthesize(tmp_path / "hd", SynthSpec(logs=1, frames=1, rig="none"), progress=False)
    result = CliRunner().invoke(
        main,
        [
            "simulate-lidar",
            str(tmp_path / "hd"),
            "--out",
            str(tmp_path / "ld"),
            "--azimuth-step",
            "2",
            "--pd-map",
            "none",
        ],
    )
    assert result.exit_code == 0, result.output
    ds = Dataset.open(tmp_path / "ld")
    assert np.rad2deg(ds.calibration(ds.log_ids[0])["lidar_top"].azimuth_step) == pytest.approx(2.0)
    stats = lidar_stats(ds, "lidar_top")
    assert stats.angular_step_deg == pytest.approx(2.0)
    assert stats.achieved_step_deg == pytest.approx(2.0, rel=0.05)
    both = CliRunner().invoke(
        main,
        [
            "simulate-lidar",
            str(tmp_path / "hd"),
            "--out",
            str(tmp_path / "x"),
            "--azimuth-step",
            "2",
            "--azimuth-subsample",
            "5",
        ],
    )
    assert both.exit_code == 2 and "exclude each other" in both.output
