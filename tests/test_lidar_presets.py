"""The synthetic world's LiDAR presets (gsf_data/sim/lidar_presets/*.toml): each builds logs
whose scans have the preset's beams and azimuth step, a rig of two units gives two LiDARs,
and a bad preset or rig file is one error naming it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.geometry.se3 import transform_points
from gsf_data.lidar.ring_recovery import recover_rings
from gsf_data.lidar.stats import lidar_stats
from gsf_data.sim.lidar_rig import load_lidar_rig, preset_names
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset

# the published tables the presets transcribe (degrees), checked independently here
PUBLISHED = {
    "kitti_hdl64e": np.concatenate(
        [np.linspace(-24.333, -8.833, 32), np.linspace(-8.333, 2.0, 32)]
    ),
    "nuscenes_hdl32e": np.linspace(-30.67, 10.67, 32),
    "hd64": np.linspace(-24.8, 2.0, 64),
}
VLP32C = [-25, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4, -3.667, -3.333, -3]
VLP32C += [-2.667, -2.333, -2, -1.667, -1.333, -1, -0.667, -0.333, 0, 0.333, 0.667, 1, 1.333]
VLP32C += [1.667, 2.333, 3.333, 4.667, 7, 10.333, 15]


def test_the_shipped_presets() -> None:
    assert set(preset_names()) >= {"hd64", "kitti_hdl64e", "nuscenes_hdl32e", "av2_vlp32c"}
    for name, table in PUBLISHED.items():
        (unit,) = load_lidar_rig(name).units
        np.testing.assert_allclose(unit.model.beam_elevations_deg, table, atol=2e-3)
    rig = load_lidar_rig("av2_vlp32c")
    assert [u.name for u in rig.units] == ["up_lidar", "down_lidar"]
    for unit in rig.units:
        np.testing.assert_allclose(unit.model.beam_elevations_deg, VLP32C, atol=1e-3)
    # the lower unit hangs upside down: its +z is the ego's -z
    assert rig.unit("down_lidar").ego_from_sensor[2, 2] < -0.99
    assert rig.unit("up_lidar").ego_from_sensor[2, 2] > 0.99


@pytest.mark.parametrize("preset", ["kitti_hdl64e", "nuscenes_hdl32e", "av2_vlp32c"])
def test_synthetic_scans_have_the_presets_beams_and_step(tmp_path: Path, preset: str) -> None:
    """Rings recovered from the points alone (the ring field ignored) find the preset's
    elevations, and the achieved step is its azimuth step."""
    rig = load_lidar_rig(preset)
    spec = SynthSpec(logs=1, frames=1, rig="none", lidar_model=preset)
    synthesize(tmp_path / "ds", spec, progress=False)
    ds = Dataset.open(tmp_path / "ds")
    assert sorted(ds.lidar_sensors) == sorted(u.name for u in rig.units)
    frame = ds.frame(0)
    for unit in rig.units:
        cal = frame.calibration[unit.name]
        np.testing.assert_allclose(cal.beam_elevations, unit.model.beam_elevations)
        np.testing.assert_allclose(cal.ego_from_sensor, unit.ego_from_sensor)
        stats = lidar_stats(ds, unit.name)
        assert stats.achieved_step_deg == pytest.approx(unit.model.azimuth_step_deg, rel=0.02)
        scan = frame.lidar[unit.name]
        recovered = recover_rings(scan.x, scan.y, scan.z)
        assert np.array_equal(np.unique(scan.ring), np.arange(unit.model.num_beams))
        assert recovered.num_rings == unit.model.num_beams and recovered.confidence > 0.99
        np.testing.assert_allclose(
            recovered.elevations, unit.model.beam_elevations, atol=np.deg2rad(0.05)
        )
        assert np.mean(recovered.ring == scan.ring) > 0.99
    if preset == "av2_vlp32c":
        # together the upright and the inverted unit see from -25 to +25 deg in the ego frame
        down = frame.lidar["down_lidar"]
        ego = transform_points(rig.unit("down_lidar").ego_from_sensor, down.xyz.astype(float))
        up_in_ego = np.degrees(np.arctan2(ego[:, 2] - 1.85, np.hypot(ego[:, 0], ego[:, 1])))
        assert up_in_ego.max() > 20  # its -25 deg beam looks 25 deg up
        boxes = frame.boxes
        assert boxes is not None and set(boxes.num_lidar_points_by_sensor) == {
            "up_lidar",
            "down_lidar",
        }


def test_a_bad_preset_or_rig_file_is_one_error_line(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(main, ["synth", "--out", str(tmp_path / "a"), "--lidar", "hdl128"])
    assert result.exit_code != 0 and "--lidar: unknown LiDAR preset 'hdl128'" in result.output
    rig = tmp_path / "rig.toml"
    rig.write_text('[[lidar]]\nname = "x"\nazimuth_step_deg = 0.2\nmax_range = 100.0\n')
    result = runner.invoke(main, ["synth", "--out", str(tmp_path / "b"), "--lidar", str(rig)])
    assert result.exit_code != 0 and "missing keys ['beam_elevations_deg']" in result.output
    assert "Traceback" not in result.output


def test_a_rig_file_of_ones_own(tmp_path: Path) -> None:
    rig = tmp_path / "puck.toml"
    rig.write_text(
        'description = "a 16-beam puck"\n[[lidar]]\nname = "puck"\ntranslation = [0, 0, 1.9]\n'
        "azimuth_step_deg = 0.4\nmax_range = 100.0\n"
        "beam_elevations_deg = [15, -15, 13, -13, 11, -11, 9, -9, 7, -7, 5, -5, 3, -3, 1, -1]\n"
    )
    synthesize(tmp_path / "ds", SynthSpec(logs=1, frames=1, rig="none", lidar_model=str(rig)))
    ds = Dataset.open(tmp_path / "ds")
    assert ds.lidar_sensors == ("puck",)
    cal = ds.calibration(ds.log_ids[0])["puck"]
    np.testing.assert_allclose(np.rad2deg(cal.beam_elevations), np.arange(-15, 16, 2))


def test_mount_angles_are_fixed_axis_roll_pitch_yaw() -> None:
    from scipy.spatial.transform import Rotation

    from gsf_data.sim.lidar_rig import rotation_from_rpy

    for rpy in ([0.0, 0.0, 0.0], [-179.93, -0.04, -11.56], [10.0, 20.0, 30.0]):
        expected = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
        np.testing.assert_allclose(rotation_from_rpy(*np.deg2rad(rpy)), expected, atol=1e-12)
    assert not np.signbit(rotation_from_rpy(0.0, 0.0, 0.0)).any()  # no -0.0 in the identity
