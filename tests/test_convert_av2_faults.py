"""`gsf-data convert --from av2` on damaged logs: copies of the shared log (in tmp_path) and logs
written in AV2's layout, each fault one `error:` line naming the file, the row and its track,
the column and what was expected, or a summary that says what it found."""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest
from real_data import real_file
from test_convert_av2 import LOG, cli, write_log

from gsf_data.store.dataset import Dataset

Edit = Callable[[pa.Table, np.ndarray], pa.Table]


def copy_of_log(tmp_path: Path) -> tuple[Path, Path, int]:
    """A writable copy of the shared log, its sweep and the sweep's timestamp."""
    log = tmp_path / "log" / real_file(LOG).name
    shutil.copytree(real_file(LOG), log)
    sweep = next((log / "sensors" / "lidar").glob("*.feather"))
    return log, sweep, int(sweep.stem)


def edit_file(path: Path, edit: Callable[[pa.Table], pa.Table]) -> None:
    feather.write_feather(edit(feather.read_table(path)), path)


def put(table: pa.Table, name: str, values: object) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, pa.array(values))


def at_sweep(name: str, value: Callable[[np.ndarray], object]) -> Edit:
    """An edit of column `name` in the rows at the sweep (mask) only."""

    def edit(t: pa.Table, mask: np.ndarray) -> pa.Table:
        column = t.column(name).to_numpy().copy()
        return put(t, name, np.where(mask, value(column), column))

    return edit


def quaternions(scale: float) -> Edit:
    def edit(t: pa.Table, mask: np.ndarray) -> pa.Table:
        for c in ("qw", "qx", "qy", "qz"):
            t = at_sweep(c, lambda v: v * scale)(t, mask)
        return t

    return edit


def convert_damaged(tmp_path: Path, edit: Edit) -> tuple[int, str, Path, pa.Table]:
    """Convert a copy of the shared log whose annotations.feather went through `edit`."""
    log, _, stamp = copy_of_log(tmp_path)
    table = feather.read_table(log / "annotations.feather")
    table = edit(table, table.column("timestamp_ns").to_numpy() == stamp)
    feather.write_feather(table, log / "annotations.feather")
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out")
    return code, out, log, table


def error_line(out: str) -> str:
    lines = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in out and "unexpected" not in out, out
    assert len(re.sub(r"/\S+/", "", lines[0])) < 300, lines[0]  # one short line, paths aside
    return lines[0]


def first_track(table: pa.Table) -> str:
    return str(table.column("track_uuid")[0].as_py())


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            at_sweep("length_m", lambda v: np.nan),
            "column 'length_m' is nan; expected a finite size > 0 m",
        ),
        (at_sweep("width_m", lambda v: -v), "column 'width_m' is -"),
        (
            at_sweep("height_m", lambda v: 0.0),
            "column 'height_m' is 0; expected a finite size > 0 m",
        ),
        (
            at_sweep("ty_m", lambda v: np.inf),
            "column 'ty_m' is inf; expected a finite centre in metres",
        ),
        (
            quaternions(0.0),
            "quaternion (qw, qx, qy, qz) = (0, 0, 0, 0) has norm 0; expected a unit",
        ),
        (quaternions(3.0), "has norm 3; expected a unit quaternion (norm within 0.001 of 1)"),
        (quaternions(np.nan), "column 'qw' is nan; expected a finite quaternion component"),
    ],
)
def test_annotation_values_name_the_row_and_track(
    tmp_path: Path, edit: Edit, expected: str
) -> None:
    code, out, log, table = convert_damaged(tmp_path, edit)
    line = error_line(out)
    assert code == 1
    assert line.startswith(f"error: {log / 'annotations.feather'}: row 0 ")
    assert f"row 0 (track {first_track(table)}): " in line and expected in line
    assert not (tmp_path / "out" / "manifest.json").exists()


@pytest.mark.parametrize(
    ("name", "values", "expected"),
    [
        (
            "length_m",
            lambda v: [str(x) for x in v],
            "column 'length_m' has type string; expected a number",
        ),
        (
            "timestamp_ns",
            lambda v: v.astype(np.float64),
            "column 'timestamp_ns' has type double; expected an integer",
        ),
        (
            "track_uuid",
            lambda v: np.arange(len(v)),
            "column 'track_uuid' has type int64; expected a string",
        ),
        (
            "num_interior_pts",
            lambda v: v.astype(np.float32),
            "column 'num_interior_pts' has type float; expected an integer",
        ),
        ("category", lambda v: [None, *v[1:]], "row 0 (track "),
    ],
)
def test_annotation_columns_are_checked_against_the_schema(
    tmp_path: Path, name: str, values: Callable[[np.ndarray], object], expected: str
) -> None:
    def edit(t: pa.Table, mask: np.ndarray) -> pa.Table:
        return put(t, name, values(np.array(t.column(name).to_pylist())))

    code, out, log, _ = convert_damaged(tmp_path, edit)
    line = error_line(out)
    assert code == 1 and line.startswith(f"error: {log / 'annotations.feather'}: ")
    assert expected in line
    if name == "category":
        assert "column 'category' is null; expected a string" in line


def test_poses_and_sweeps_share_the_checks(tmp_path: Path) -> None:
    """The same schema and value checks for city_SE3_egovehicle.feather and the sweeps."""
    log, sweep, _ = copy_of_log(tmp_path)
    poses = log / "city_SE3_egovehicle.feather"
    original = feather.read_table(poses)
    edit_file(poses, lambda t: put(t, "tx_m", np.full(t.num_rows, np.nan)))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "o1")
    stamp = original.column("timestamp_ns")[0].as_py()
    assert code == 1 and f"{poses}: row 0 (timestamp {stamp}): column 'tx_m' is nan" in out
    feather.write_feather(put(original, "qw", original.column("qw").to_numpy() * 2), poses)
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "o2")
    assert code == 1 and "has norm" in error_line(out) and str(poses) in out
    feather.write_feather(pa.concat_tables([original, original.slice(0, 1)]), poses)
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "o5")
    assert code == 1 and (
        f"{poses}: row {original.num_rows} (timestamp {stamp}): a second row for this timestamp "
        "(row 0 is the first)"
    ) in error_line(out)
    feather.write_feather(original, poses)

    def laser(t: pa.Table) -> pa.Table:
        values = t.column("laser_number").to_numpy().astype(np.int16)
        values[5] = -1
        return put(t, "laser_number", values)

    edit_file(sweep, laser)
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "o3")
    assert code == 1 and f"{sweep}: row 5: laser_number -1: expected 0-63" in error_line(out)
    edit_file(sweep, lambda t: put(t, "x", [str(v) for v in t.column("x").to_pylist()]))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "o4")
    assert code == 1 and f"{sweep}: column 'x' has type string; expected a number" in out


def test_nearly_unit_quaternions_are_normalised(tmp_path: Path) -> None:
    good = tmp_path / "good"
    good.mkdir()
    code, out = cli("convert", real_file(LOG), "--from", "av2", "--out", good / "out")
    assert code == 0, out
    code, out, _, _ = convert_damaged(tmp_path, quaternions(1.0005))
    assert code == 0, out
    expected, boxes = (
        Dataset.open(good / "out").frame(0).boxes,
        Dataset.open(tmp_path / "out").frame(0).boxes,
    )
    assert boxes is not None and expected is not None and len(boxes) == 47
    np.testing.assert_allclose(boxes.yaw, expected.yaw, atol=1e-12)


def test_duplicate_cuboids_are_refused(tmp_path: Path) -> None:
    def duplicate(t: pa.Table, mask: np.ndarray) -> pa.Table:
        return pa.concat_tables([t, t.filter(pa.array(mask)).slice(2, 1)])

    code, out, log, table = convert_damaged(tmp_path, duplicate)
    track = table.column("track_uuid")[table.num_rows - 1].as_py()
    rows = np.flatnonzero(np.array(table.column("track_uuid").to_pylist()) == track)
    stamp = table.column("timestamp_ns")[table.num_rows - 1].as_py()
    assert code == 1
    assert (
        f"{log / 'annotations.feather'}: row {table.num_rows - 1} (track {track}): a second "
        f"cuboid of this track at timestamp {stamp} (row {rows[0]} is the first); expected one "
        "cuboid per track and timestamp"
    ) in error_line(out)


def test_an_emptied_sweep_warns_that_num_interior_pts_disagree(tmp_path: Path) -> None:
    """Fewer than 95 % of a log's cuboids agreeing with num_interior_pts is a warning line."""
    log, sweep, _ = copy_of_log(tmp_path)
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "good")
    assert code == 0 and f"{log.name}: 47 of 47 cuboids" in out and "warning" not in out
    edit_file(sweep, lambda t: t.slice(0, 0))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out")
    assert code == 0, out
    assert f"warning: {log.name}: 1 of 47 cuboids have as many points as AV2's " in out
    assert "(2.1 %), fewer than 95 %" in out


def test_cuboids_shifted_off_the_sweeps_are_refused(tmp_path: Path) -> None:
    code, out, log, _ = convert_damaged(tmp_path, at_sweep("timestamp_ns", lambda v: v + 1_000_000))
    stamp = int(next((log / "sensors" / "lidar").glob("*.feather")).stem)
    assert code == 1
    assert (
        f"{log / 'annotations.feather'}: no cuboids at sweep {stamp}; the nearest annotation is "
        f"1.000 ms away (at {stamp + 1_000_000})"
    ) in error_line(out)


def test_sweeps_without_cuboids_are_counted(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a", sweeps=3, camera_images=False)
    path = log / "annotations.feather"
    edit_file(path, lambda t: t.slice(0, 1))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out")
    assert code == 0, out
    assert (
        f"{log.name}: 2 of 3 sweeps have no cuboids (sweep 1100000000: the nearest annotation "
        "is 100.000 ms away)"
    ) in out
    assert f"{log.name}: 1 of 1 cuboids" in out and "warning" not in out
    edit_file(path, lambda t: t.slice(0, 0))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out2")
    assert code == 0 and f"warning: {log.name}: 3 of 3 sweeps have no cuboids" in out, out


@pytest.mark.parametrize(
    ("values", "units", "note"),
    [
        (lambda v: v.astype(np.uint16) * 257, "uint16", "intensity units uint16"),
        (lambda v: v.astype(np.float32) / 255, "unknown", "intensity units unknown"),
        (lambda v: v.astype(np.int16), "unknown", "intensity units unknown"),
    ],
)
def test_intensity_units_follow_the_column_type(
    tmp_path: Path, values: Callable[[np.ndarray], np.ndarray], units: str, note: str
) -> None:
    log, sweep, _ = copy_of_log(tmp_path)
    raw = feather.read_table(sweep).column("intensity").to_numpy()
    edit_file(sweep, lambda t: put(t, "intensity", values(t.column("intensity").to_numpy())))
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out")
    assert code == 0 and f"{log.name}: the sweeps' intensity is not AV2's uint8 0-255" in out
    assert note in out
    ds = Dataset.open(tmp_path / "out")
    assert {c.intensity_units for c in ds.calibration(log.name).values() if c.kind == "lidar"} == {
        units
    }
    frame = ds.frame(0)
    stored = np.concatenate([frame.lidar[name].intensity for name in ("up_lidar", "down_lidar")])
    np.testing.assert_allclose(np.sort(stored), np.sort(values(raw).astype(np.float32)))


def test_a_log_mixing_intensity_types_is_refused(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a", sweeps=2, camera_images=False)
    second = sorted((log / "sensors" / "lidar").glob("*.feather"))[1]
    edit_file(
        second, lambda t: put(t, "intensity", t.column("intensity").to_numpy().astype(np.uint16))
    )
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out")
    assert code == 1
    assert (
        f"{second}: column 'intensity' in units uint16; expected uint8 as in the log's first sweep"
    ) in error_line(out)
