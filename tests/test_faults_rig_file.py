"""A synthetic LiDAR rig file (`gsf-data synth --lidar r.toml`) as a hostile user writes it:
each wrong key refused by name and value before anything is written, and a file edited
between runs refused as other settings, like any other change of spec."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from gsf_data.cli import main

RIG = """[[lidar]]
name = "lidar_top"
model = "tiny"
translation = [0.0, 0.0, 1.85]
rpy_deg = [0.0, 0.0, 0.0]
azimuth_step_deg = 2.0
min_range = 1.0
max_range = 60.0
range_noise_std = 0.02
dropout = 0.01
min_return = 0.004
beam_elevations_deg = [-20.0, -10.0, 0.0, 2.0]
"""


def synth(out: Path, rig: Path | str) -> tuple[int, str]:
    args = ["synth", "--out", str(out), "--logs", "1", "--frames", "1", "--rig", "none"]
    result = CliRunner().invoke(main, [*args, "--lidar", str(rig)])
    return result.exit_code, result.output


def rig_file(folder: Path, **edits: str) -> Path:
    """RIG with `key = value` lines replaced (the value as TOML text)."""
    lines = RIG.splitlines()
    for key, value in edits.items():
        lines = [f"{key} = {value}" if line.startswith(f"{key} =") else line for line in lines]
    path = folder / "r.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_example_rig_makes_a_dataset(tmp_path: Path) -> None:
    code, output = synth(tmp_path / "rs", rig_file(tmp_path))
    assert code == 0, output
    spec = json.loads((tmp_path / "rs" / "manifest.json").read_text())["provenance"]["spec"]
    assert spec["lidar_model"] == str((tmp_path / "r.toml").resolve())
    assert spec["lidar_rig"]["lidar_top"]["max_range"] == 60.0


def test_an_edited_rig_file_is_other_settings(tmp_path: Path) -> None:
    rig = rig_file(tmp_path)
    assert synth(tmp_path / "rs", rig)[0] == 0
    before = sorted(p.relative_to(tmp_path / "rs") for p in (tmp_path / "rs").rglob("*"))
    rig_file(tmp_path, max_range="30.0")
    code, output = synth(tmp_path / "rs", rig)
    assert code == 1
    assert "lidar_rig.lidar_top.max_range 60.0, now 30.0" in output
    assert sorted(p.relative_to(tmp_path / "rs") for p in (tmp_path / "rs").rglob("*")) == before


def test_the_same_rig_file_from_another_directory_is_the_same_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rig = rig_file(tmp_path)
    assert synth(tmp_path / "rs", rig)[0] == 0
    monkeypatch.chdir(tmp_path)
    code, output = synth(tmp_path / "rs", "r.toml")
    assert code == 0, output


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        (
            {"max_range": "-5"},
            "key 'max_range': expected a number > min_range (1.0) and <= 1000 m, got -5",
        ),
        (
            {"min_range": "100", "max_range": "30"},
            "key 'max_range': expected a number > min_range (100.0) and <= 1000 m, got 30",
        ),
        ({"min_range": "-1"}, "key 'min_range': expected a finite number >= 0"),
        ({"max_range": "nan"}, "key 'max_range': expected a number > min_range"),
        (
            {"beam_elevations_deg": "[0.0, 0.0]"},
            "key 'beam_elevations_deg': expected a non-empty list of distinct numbers",
        ),
        ({"beam_elevations_deg": "[]"}, "key 'beam_elevations_deg': expected a non-empty list"),
        ({"beam_elevations_deg": "[0.0, 91.0]"}, "in [-90, 90] (deg), got [0.0, 91.0]"),
        (
            {"azimuth_step_deg": "1e-6"},
            "key 'azimuth_step_deg': expected a step that keeps a scan to <= 2000000 points",
        ),
        ({"azimuth_step_deg": "0"}, "key 'azimuth_step_deg': expected a number > 0"),
        ({"dropout": "1.0"}, "key 'dropout': expected a number >= 0 and < 1, got 1.0"),
        ({"dropout": "true"}, "key 'dropout': expected a number >= 0 and < 1, got True"),
        ({"range_noise_std": "-0.1"}, "key 'range_noise_std': expected a finite number >= 0"),
        ({"min_return": "inf"}, "key 'min_return': expected a finite number >= 0, got inf"),
        ({"translation": "[0.0, 1.85]"}, "key 'translation': expected a list of 3 finite"),
        ({"rpy_deg": "[nan, 0.0, 0.0]"}, "key 'rpy_deg': expected a list of 3 finite numbers"),
        ({"name": '"../x"'}, "key 'name': expected a sensor name"),
        ({"model": '""'}, "key 'model': expected a non-empty string"),
    ],
)
def test_each_wrong_key_is_named_with_its_value(
    tmp_path: Path, edits: dict[str, str], message: str
) -> None:
    code, output = synth(tmp_path / "rs", rig_file(tmp_path, **edits))
    assert code == 1
    assert output.startswith(f"error: {tmp_path / 'r.toml'}: ") and message in output, output
    assert len(output.splitlines()) == 1 and "Traceback" not in output
    assert not (tmp_path / "rs").exists()


def test_a_step_too_fine_names_the_points_it_would_make(tmp_path: Path) -> None:
    code, output = synth(tmp_path / "rs", rig_file(tmp_path, azimuth_step_deg="1e-6"))
    assert code == 1
    assert "360 / step columns x 4 beams; here 1440000000 points), got 1e-06" in output
    assert not (tmp_path / "rs").exists()


def test_a_rig_file_that_is_not_there(tmp_path: Path) -> None:
    code, output = synth(tmp_path / "rs", tmp_path / "absent.toml")
    assert code == 1
    assert f"--lidar: {tmp_path / 'absent.toml'}: no such LiDAR rig file" in output
    assert not (tmp_path / "rs").exists()
