"""The sensor file of a folder of scans (`convert/sensor_file.py`): every key checked against
its schema (type, shape, range) in one place, each fault one message naming the file and the
key with the value given; the beam table's CSV likewise by row; and through the CLI, one
`error:` line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from real_data import real_file

from gsf_data.cli import main
from gsf_data.convert.errors import ConversionError
from gsf_data.convert.sensor_file import SCHEMA, SensorFile, load_sensor_file, read_beam_table


def sensor_file(tmp_path: Path, text: str, csv: str | None = None) -> Path:
    """sensor.toml holding `text` (and table.csv holding `csv`) in tmp_path."""
    if csv is not None:
        (tmp_path / "table.csv").write_text(csv)
    path = tmp_path / "sensor.toml"
    path.write_text(text)
    return path


def message(path: Path) -> str:
    with pytest.raises(ConversionError) as e:
        load_sensor_file(path)
    return str(e.value)


# (sensor.toml, its key, words of what was expected, the value as quoted)
# fmt: off
KEY_FAULTS = [
    ('translation = ["a", 0, 0]', "translation", "3 finite numbers", "['a', 0, 0]"),
    ("translation = [[1, 2], 3, 4]", "translation", "3 finite numbers", "[[1, 2], 3, 4]"),
    ("translation = [1, 2, nan]", "translation", "3 finite numbers", "[1, 2, nan]"),
    ("translation = [1, 2, true]", "translation", "3 finite numbers", "[1, 2, True]"),
    ("rotation_wxyz = [0, 0, 0, 0]", "rotation_wxyz", "unit quaternion", "(norm 0)"),
    ("rotation_wxyz = [2, 0, 0, 0]", "rotation_wxyz", "norm within 0.001 of 1", "(norm 2)"),
    ("ego_from_sensor = [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]",
     "ego_from_sensor", "4 rows of 4 finite numbers", "[0, 1, 0]"),
    ("ego_from_sensor = [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]",
     "ego_from_sensor", "a rigid transform", "no rotation"),
    ("ego_from_sensor = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 2, 1]]",
     "ego_from_sensor", "a rigid transform", "last row is not 0 0 0 1"),
    ('name = "my lidar"', "name", "a sensor name (letters, digits", "'my lidar'"),
    ("name = 3", "name", "a sensor name", "3"),
    ('model = ["a"]', "model", "a non-empty string", "['a']"),
    ("split = 5", "split", "a split name", "5"),
    ('split = "all"', "split", "not 'all'", "'all'"),
    ("frame_interval_ms = 1e-9", "frame_interval_ms", "from 1e-06 (1 ns)", "1e-09"),
    ("frame_interval_ms = 0", "frame_interval_ms", "finite number of milliseconds", "0"),
    ("frame_interval_ms = inf", "frame_interval_ms", "to 86400000 (a day)", "inf"),
    ('frame_interval_ms = "100"', "frame_interval_ms", "finite number", "'100'"),
    ("intensity_scale = -1", "intensity_scale", "a finite number > 0", "-1"),
    ('intensity_units = "percent"', "intensity_units", "one of ['reflectance'", "'percent'"),
    ("timestamps = 3", "timestamps", "one of ['auto'", "3"),
    ('bin_fields = ["x", "y"]', "bin_fields", "3 to 16 distinct field names", "['x', 'y']"),
    ('bin_fields = ["x", "y", "z", "X"]', "bin_fields", "distinct", "'X']"),
    ('bin_fields = "xyz"', "bin_fields", "x, y and z among them", "'xyz'"),
    ("beam_table = 1", "beam_table", "path of a CSV file", "1"),
    ('beam_table = "nothere.csv"', "beam_table", "path of a CSV file", "no file "),
]
# fmt: on


@pytest.mark.parametrize("text, key, expected, got", KEY_FAULTS)
def test_each_key_is_checked_against_its_schema(tmp_path, text, key, expected, got):
    path = sensor_file(tmp_path, text + "\n")
    said = message(path)
    assert said.startswith(f"{path}: key {key!r}: expected {SCHEMA[key].expected}, got "), said
    assert expected in said and got in said


def test_keys_that_fit_and_the_defaults(tmp_path):
    """Nearly-unit quaternions are taken (normalised in the pose); bin_fields in any case
    are lower case; the shortest interval is 1 ns; without keys, the defaults."""
    path = sensor_file(
        tmp_path,
        'name = "xt16.top"\nmodel = "Hesai PandarXT-16"\nrotation_wxyz = [0.7072, 0, 0, 0.7072]\n'
        'translation = [1, 2, 3]\nbin_fields = ["X", "Y", "Z", "Ring"]\nsplit = "val"\n'
        'frame_interval_ms = 1e-6\ntimestamps = "interval"\n',
    )
    sensor = load_sensor_file(path)
    expected = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], float)
    np.testing.assert_allclose(sensor.pose(), expected, atol=1e-12)
    assert sensor.bin_fields == ("x", "y", "z", "ring") and sensor.split == "val"
    assert (sensor.name, sensor.model) == ("xt16.top", "Hesai PandarXT-16")
    assert sensor.frame_interval_ms == 1e-6 and sensor.timestamps == "interval"
    assert load_sensor_file(sensor_file(tmp_path, "")) == SensorFile()


def test_a_pose_is_given_one_way(tmp_path):
    path = sensor_file(
        tmp_path,
        "ego_from_sensor = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
        "rotation_wxyz = [1, 0, 0, 0]\n",
    )
    assert "keys 'ego_from_sensor' and 'rotation_wxyz' both given" in message(path)


@pytest.mark.parametrize(
    "csv, words",
    [
        ("", "table.csv: no rows; expected laser_id,elevation rows"),
        ("Channel,Elevation\n\n\n", "table.csv: no rows; expected laser_id,elevation rows"),
        ("a,b\n1,2\n", "table.csv: row 1: header ['a', 'b'] names no elevation column"),
        ("\nlaser_id,elevation\n0,abc\n", "row 3: column 'elevation' is 'abc'; expected finite"),
        ("laser_id,elevation\n0,1\n\n1,95\n", "row 4: column 'elevation' is '95'; expected finite"),
        ("laser_id,elevation\n0,nan\n", "row 2: column 'elevation' is 'nan'; expected finite"),
        ("laser_id,elevation\n0\n", "row 2: column 'elevation' missing; expected finite"),
        ("laser_id,elevation\n1.5,2\n", "row 2: column 'laser_id' is '1.5'; expected a whole"),
        ("laser_id,elevation\n-1,2\n", "row 2: column 'laser_id' is '-1'; expected a whole"),
        ("laser_id,elevation\n4,1\n5,2\n4,3\n", "rows 2 and 4: laser id 4 repeated; expected one"),
        (
            "Channel,Elevation\n7,2\n0,-15\n1,-15\n2,-15.0004\n3,1\n",
            "lasers 0, 1, 2 (rows 3, 4, 5) share the elevation -15 deg (within 0.001 deg); "
            "expected one elevation per laser",
        ),
    ],
)
def test_beam_table_faults_name_the_csv_and_row(tmp_path, csv, words):
    path = sensor_file(tmp_path, 'beam_table = "table.csv"\n', csv)
    text = message(path)
    assert text.startswith(f"{tmp_path / 'table.csv'}: ") and words in text, text


def test_the_shared_factory_table_reads():
    table = read_beam_table(real_file("pcd/PandarXT16.csv"))
    assert table.laser_id == tuple(range(1, 17)) and table.elevation_deg[0] == 15
    assert table.ring_of_laser()[16] == 0


@pytest.mark.parametrize(
    "text, csv, words",
    [
        ('translation = ["a", 0, 0]\n', None, "key 'translation': expected 3 finite numbers"),
        ('beam_table = "table.csv"\n', "Channel,Elevation\n\n\n", "table.csv: no rows;"),
        ('name = "my lidar"\n', None, "sensor.toml: key 'name': expected a sensor name"),
    ],
)
def test_the_cli_prints_one_error_line(tmp_path, text, csv, words):
    path = sensor_file(tmp_path, text, csv)
    args = ["convert", real_file("pcd/ascii_xyz.pcd"), "--sensor-file", path]
    result = CliRunner().invoke(main, [*map(str, args), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and result.output.startswith("error: "), result.output
    assert words in result.output and len(result.output.splitlines()) == 1, result.output
    assert not (tmp_path / "out").exists()
