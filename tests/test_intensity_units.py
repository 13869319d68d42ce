"""Intensity units in the calibration (reflectance, uint8, uint16, unknown), set by every
converter, read by the LD simulation's detection map (reflectance) and by lidar-stats."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
from click.testing import CliRunner
from dataset_factory import make_logs, write_dataset
from real_data import real_file

from gsf_data.cli import main
from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.convert.pointcloud2 import intensity_units_of
from gsf_data.lidar.stats import lidar_stats
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.sensor_calibration import SensorCalibration


def points(ds: Dataset, sensor: str) -> int:
    table = ds.read_component(f"lidar/{sensor}", columns=["x"])
    return int(pc.sum(pc.list_value_length(table.column("x"))).as_py())


def simulate(*args: object):
    return CliRunner().invoke(main, ["simulate-lidar", *(str(a) for a in args)])


def test_nuscenes_intensities_are_bytes_read_as_reflectance(tmp_path: Path) -> None:
    """The issue's own numbers: builtin:ld keeps about 93 % of the shared nuScenes sweep read
    as reflectance (99.6 % when its 0-255 bytes passed for reflectance: a factor of 1 on
    bytes is now refused, naming the option, since most returns would read as reflectance
    far above 1)."""
    convert(plan_inputs([real_file("nuscenes")], "nuscenes", None), tmp_path / "hd", progress=False)
    hd = Dataset.open(tmp_path / "hd")
    assert hd.calibration(hd.log_ids[0])["lidar_top"].intensity_units == "uint8"
    common = ["--beams", "32", "--azimuth-subsample", "1"]
    assert simulate(tmp_path / "hd", "--out", tmp_path / "ld", *common).exit_code == 0
    as_bytes = simulate(
        tmp_path / "hd", "--out", tmp_path / "raw", *common, "--intensity-scale", "1"
    )
    assert as_bytes.exit_code == 1
    assert as_bytes.output.startswith("error: --intensity-scale: LiDAR 'lidar_top': with ")
    assert "read as reflectance above 1.5" in as_bytes.output
    total = points(hd, "lidar_top")
    kept = points(Dataset.open(tmp_path / "ld"), "lidar_top") / total
    assert 0.90 < kept < 0.96
    stats = lidar_stats(hd, "lidar_top")
    assert stats.intensity_units == "uint8" and stats.median_reflectance is not None
    assert 0 <= stats.median_reflectance <= stats.p90_reflectance <= 1  # type: ignore[operator]


def test_unknown_units_are_refused_naming_the_option(tmp_path: Path) -> None:
    logs = [
        dataclasses.replace(
            log,
            calibration=[
                dataclasses.replace(c, intensity_units=None) if c.kind == "lidar" else c
                for c in log.calibration
            ],
        )
        for log in make_logs(num_frames=2)
    ]
    write_dataset(tmp_path / "hd", logs)  # a LiDAR whose intensity units nobody recorded
    refused = simulate(tmp_path / "hd", "--out", tmp_path / "ld")
    assert refused.exit_code == 1
    assert refused.output.startswith("error: --intensity-scale:") and "unknown" in refused.output
    assert not (tmp_path / "ld").exists() or not (tmp_path / "ld" / "manifest.json").exists()
    assert (
        simulate(tmp_path / "hd", "--out", tmp_path / "ld", "--intensity-scale", "0.01").exit_code
        == 0
    )
    assert simulate(tmp_path / "hd", "--out", tmp_path / "none", "--pd-map", "none").exit_code == 0
    stats = lidar_stats(Dataset.open(tmp_path / "hd"), "lidar_top")
    assert stats.intensity_units == "unknown" and stats.median_reflectance is None
    # the factor given travels with the LD scans (they keep the sensor's units): lidar-stats
    # reads them as reflectance, and a simulation of the LD dataset needs no option
    ld = Dataset.open(tmp_path / "ld")
    assert ld.calibration(ld.log_ids[0])["lidar_top"].intensity_scale == 0.01
    assert lidar_stats(ld, "lidar_top").median_reflectance is not None
    assert simulate(tmp_path / "ld", "--out", tmp_path / "ld2", "--beams", "4").exit_code == 0


def test_converters_and_the_synthetic_world_record_units(tmp_path: Path) -> None:
    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=1, rig="none"), progress=False)
    ds = Dataset.open(tmp_path / "synth")
    lidar = ds.calibration(ds.log_ids[0])["lidar_top"]
    assert (lidar.intensity_units, lidar.reflectance_factor) == ("reflectance", 1.0)
    kitti = real_file("kitti")
    convert(plan_inputs([kitti], "kitti", None), tmp_path / "kitti", progress=False)
    k = Dataset.open(tmp_path / "kitti")
    assert k.calibration(k.log_ids[0])["velodyne"].intensity_units == "reflectance"


def test_pointcloud2_units_by_field_type() -> None:
    def units(kind: str, name: str = "intensity") -> str:
        return intensity_units_of(np.dtype([("x", "f4"), (name, kind)]), name)

    assert units("u1") == "uint8" and units("u2") == "uint16"
    assert units("f4") == "unknown" and units("f4", "reflectance") == "reflectance"
    assert intensity_units_of(np.dtype([("x", "f4")]), None) == "unknown"


def test_factors_of_the_units() -> None:
    pose = np.eye(4)
    factor = {
        units: SensorCalibration("l", "lidar", pose, intensity_units=units).reflectance_factor
        for units in ("reflectance", "uint8", "uint16", "unknown")
    }
    assert factor == {"reflectance": 1.0, "uint8": 1 / 255, "uint16": 1 / 65535, "unknown": None}
    scaled = SensorCalibration("l", "lidar", pose, intensity_units="unknown", intensity_scale=0.5)
    assert scaled.reflectance_factor == 0.5
    with pytest.raises(ValueError, match="intensity_units"):
        SensorCalibration("l", "lidar", pose, intensity_units="dB")
