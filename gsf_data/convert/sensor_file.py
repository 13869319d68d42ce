"""The sensor file of a folder of scans (PCD or `.bin`): what the scans themselves do not say.

A TOML file (`sensor.toml` beside the scans, or `convert --sensor-file`), every key optional:

    name = "vlp16"                   # the LiDAR's name in the dataset (default "lidar")
    model = "Velodyne VLP-16"
    translation = [1.2, 0.0, 1.8]    # ego_from_sensor: metres ...
    rotation_wxyz = [1, 0, 0, 0]     # ... and a quaternion (or ego_from_sensor = 4x4 rows)
    intensity_units = "uint8"        # reflectance | uint8 | uint16 | unknown
    intensity_scale = 0.01           # factor to reflectance, where the units do not say it
    beam_table = "PandarXT16.csv"    # CSV (relative to this file): a column of elevations in
                                     # degrees, and optionally the laser id of each row
    timestamps = "name_ns"           # name_ns | name_us | name_ms | name_s | interval | auto
    frame_interval_ms = 100          # for timestamps = "interval" (frame i at i * interval)
    bin_fields = ["x", "y", "z", "intensity"]  # float32 fields of a .bin record (default:
                                     # nuScenes' x, y, z, intensity, ring for *.pcd.bin,
                                     # KITTI's x, y, z, intensity for other .bin)
    split = "train"

`SCHEMA` says what each key's value must be (type, shape, range), and `load_sensor_file`
checks every key against it in one place: a value that does not fit is one ConversionError
`FILE: key 'translation': expected 3 finite numbers (metres), got ['a', 0, 0]`. The beam
table's CSV is checked the same way (`read_beam_table`: `FILE.csv: row R: ...`).

Without a file the sensor is "lidar" at the ego origin, its units read off the intensity
field's type, timestamps "auto" (the numbers file names end with, their unit by magnitude,
where they are times; else the interval: `sources.pcd.timestamps_of`).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.errors import GsfError
from gsf_data.geometry.quaternion import quaternion_to_matrix
from gsf_data.store.component import check_name
from gsf_data.store.sensor_calibration import INTENSITY_UNITS
from gsf_data.store.splits import check_split_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SENSOR_FILE = "sensor.toml"
TIMESTAMP_RULES = ("auto", "name_ns", "name_us", "name_ms", "name_s", "interval")
KITTI_BIN_FIELDS = ("x", "y", "z", "intensity")
NUSCENES_BIN_FIELDS = ("x", "y", "z", "intensity", "ring")  # nuScenes' *.pcd.bin, Lyft's .bin
BIN_FIELDS_RANGE = (3, 16)  # the record lengths (float32 fields) a .bin may have
# frame i at i * interval: at least 1 ns apart (distinct int64 ns), at most a day
FRAME_INTERVAL_MS = (1e-6, 86_400_000.0)
QUATERNION_TOLERANCE = 1e-3  # |norm - 1| of a rotation_wxyz that is taken (normalised)
RIGID_TOLERANCE = 1e-6  # max |R R^T - I| of an ego_from_sensor rotation
DISTINCT_ELEVATION_DEG = 1e-3  # beam table elevations closer than this are the same
SHOWN_CHARS = 60  # the longest excerpt of a bad value a message quotes
ELEVATION_WORDS = ("elev", "vertical")  # a beam table's elevation column contains one
ELEVATION_NAMES = ("pitch",)  # ... or is named this
LASER_NAMES = ("channel", "laser", "laser_id", "id", "ring")  # its laser id column


class _Invalid(Exception):
    """A value that does not fit its key; args[0], where given, adds why (e.g. its norm)."""


@dataclass(frozen=True)
class Key:
    """One sensor-file key: what its value must be, in the words of a message, and `read`,
    which turns the TOML value into SensorFile's (raising _Invalid where it does not fit)."""

    expected: str
    read: Callable[[Any], Any]


@dataclass(frozen=True)
class BeamTable:
    """A LiDAR's factory beam table: elevations (B,) degrees in file order, and the laser id
    of each row (B,) (the row index where the file has no id column)."""

    elevation_deg: tuple[float, ...]
    laser_id: tuple[int, ...]

    @property
    def sorted_elevations(self) -> np.ndarray:
        """(B,) radians ascending: the calibration's beam_elevations (ring 0 lowest)."""
        elevations: np.ndarray = np.deg2rad(np.sort(np.asarray(self.elevation_deg)))
        return elevations

    def ring_of_laser(self) -> dict[int, int]:
        """Each laser id's ring (rank of its elevation, 0 lowest)."""
        rank = np.argsort(np.argsort(self.elevation_deg, kind="stable"), kind="stable")
        return {laser: int(r) for laser, r in zip(self.laser_id, rank, strict=True)}


@dataclass(frozen=True)
class SensorFile:
    """What a folder's scans are: see the module docstring. source: the file it came from."""

    name: str = "lidar"
    model: str | None = None
    ego_from_sensor: tuple[tuple[float, ...], ...] = tuple(tuple(r) for r in np.eye(4).tolist())
    intensity_units: str | None = None
    intensity_scale: float | None = None
    beam_table: BeamTable | None = None
    timestamps: str = "auto"
    frame_interval_ms: float = 100.0
    bin_fields: tuple[str, ...] | None = None
    split: str | None = None
    source: str | None = field(default=None, compare=False)

    def pose(self) -> np.ndarray:
        """(4, 4) ego_from_sensor."""
        return np.array(self.ego_from_sensor, dtype=np.float64)

    def fields_of_bin(self, path: Path) -> tuple[str, ...]:
        """The float32 fields of a `.bin` record at `path`: the file's bin_fields, else by
        the name's convention (`*.pcd.bin` nuScenes', other `.bin` KITTI's)."""
        if self.bin_fields is not None:
            return self.bin_fields
        return NUSCENES_BIN_FIELDS if path.name.lower().endswith(".pcd.bin") else KITTI_BIN_FIELDS

    def fingerprint(self) -> str:
        """Canonical JSON of everything that shapes the output (the beam table's values, not
        its file's name), for a conversion's resume check."""
        data = asdict(self)
        data.pop("source")
        return json.dumps(data, sort_keys=True)


# -- reading one value: each returns SensorFile's form, or raises _Invalid -----------------


def _number(value: Any) -> float:
    """A finite TOML integer or float (not a boolean)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _Invalid()
    return float(value)


def _numbers(value: Any, count: int) -> tuple[float, ...]:
    """A TOML array of `count` finite numbers."""
    if not isinstance(value, list) or len(value) != count:
        raise _Invalid()
    return tuple(_number(v) for v in value)


def _text(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _Invalid()
    return value


def _one_of(choices: tuple[str, ...]) -> Callable[[Any], str]:
    def read(value: Any) -> str:
        if not isinstance(value, str) or value not in choices:
            raise _Invalid()
        return value

    return read


def _in_range(low: float, high: float) -> Callable[[Any], float]:
    def read(value: Any) -> float:
        number = _number(value)
        if not low <= number <= high:
            raise _Invalid()
        return number

    return read


def _positive(value: Any) -> float:
    number = _number(value)
    if number <= 0:
        raise _Invalid()
    return number


def _sensor_name(value: Any) -> str:
    try:
        return check_name(_text(value), "sensor")
    except GsfError:
        raise _Invalid() from None


def _split(value: Any) -> str:
    try:
        return check_split_name(_text(value), "split")
    except ValueError:
        raise _Invalid() from None


def _quaternion(value: Any) -> tuple[float, ...]:
    """w, x, y, z as written (quaternion_to_matrix normalises): its norm must be near 1."""
    q = _numbers(value, 4)
    norm = math.hypot(*q)
    if not abs(norm - 1) <= QUATERNION_TOLERANCE:
        raise _Invalid(f" (norm {norm:.6g})")
    return q


def _rigid_matrix(value: Any) -> tuple[tuple[float, ...], ...]:
    """4 rows of 4 finite numbers: a rotation, a translation and the last row 0 0 0 1."""
    if not isinstance(value, list) or len(value) != 4:
        raise _Invalid()
    matrix = np.array([_numbers(row, 4) for row in value])
    rotation = matrix[:3, :3]
    error = float(np.abs(rotation @ rotation.T - np.eye(3)).max())
    if error > RIGID_TOLERANCE or np.linalg.det(rotation) < 0:
        raise _Invalid(
            f" (its 3x3 part is no rotation: |R R^T - I| = {error:.2g}, "
            f"det {np.linalg.det(rotation):.3g})"
        )
    if not np.array_equal(matrix[3], [0, 0, 0, 1]):
        raise _Invalid(" (its last row is not 0 0 0 1)")
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _bin_fields(value: Any) -> tuple[str, ...]:
    """Field names in lower case (fields are matched in any case), distinct, x, y, z among
    them, BIN_FIELDS_RANGE of them."""
    low, high = BIN_FIELDS_RANGE
    if not isinstance(value, list) or not low <= len(value) <= high:
        raise _Invalid()
    names = tuple(_text(v).strip().lower() for v in value)
    if len(set(names)) != len(names) or not {"x", "y", "z"} <= set(names):
        raise _Invalid()
    return names


SCHEMA: dict[str, Key] = {
    "name": Key(
        "a sensor name (letters, digits, '.', '_' or '-', starting with a letter or digit)",
        _sensor_name,
    ),
    "model": Key("a non-empty string", _text),
    "translation": Key("3 finite numbers (metres)", lambda v: _numbers(v, 3)),
    "rotation_wxyz": Key(
        f"4 finite numbers w, x, y, z of a unit quaternion (norm within {QUATERNION_TOLERANCE} "
        "of 1)",
        _quaternion,
    ),
    "ego_from_sensor": Key(
        "4 rows of 4 finite numbers: a rigid transform (rotation, translation, 0 0 0 1)",
        _rigid_matrix,
    ),
    "intensity_units": Key(f"one of {list(INTENSITY_UNITS)}", _one_of(INTENSITY_UNITS)),
    "intensity_scale": Key("a finite number > 0 (the factor to reflectance)", _positive),
    "beam_table": Key("the path of a CSV file (relative to this file)", _text),
    "timestamps": Key(f"one of {list(TIMESTAMP_RULES)}", _one_of(TIMESTAMP_RULES)),
    "frame_interval_ms": Key(
        f"a finite number of milliseconds from {FRAME_INTERVAL_MS[0]:g} (1 ns) to "
        f"{FRAME_INTERVAL_MS[1]:.0f} (a day)",
        _in_range(*FRAME_INTERVAL_MS),
    ),
    "bin_fields": Key(
        f"{BIN_FIELDS_RANGE[0]} to {BIN_FIELDS_RANGE[1]} distinct field names, x, y and z "
        "among them",
        _bin_fields,
    ),
    "split": Key(
        "a split name (letters, digits and _.-, e.g. train, val, test; not 'all')", _split
    ),
}


def shown(value: Any) -> str:
    """A value as a message quotes it: its repr, at most SHOWN_CHARS long."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


def find_sensor_file(scans: Path, given: Path | None) -> SensorFile:
    """The sensor file `given`, else `sensor.toml` in the scans' folder, else the defaults."""
    if given is not None:
        return load_sensor_file(given)
    folder = scans if scans.is_dir() else scans.parent
    if (folder / SENSOR_FILE).is_file():
        return load_sensor_file(folder / SENSOR_FILE)
    return SensorFile()


def load_sensor_file(path: Path) -> SensorFile:
    """Read a sensor file and check every key against SCHEMA; ConversionError naming the
    file and the key (or the beam table's CSV and its row)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConversionError(f"{path}: cannot read sensor file ({e})") from None
    unknown = sorted(set(data) - set(SCHEMA))
    if unknown:
        raise ConversionError(f"{path}: unknown keys {unknown}; expected some of {sorted(SCHEMA)}")
    values: dict[str, Any] = {}
    for key, value in data.items():
        try:
            values[key] = SCHEMA[key].read(value)
        except _Invalid as e:
            detail = e.args[0] if e.args else ""
            raise ConversionError(
                f"{path}: key {key!r}: expected {SCHEMA[key].expected}, got {shown(value)}{detail}"
            ) from None
    table = None
    if "beam_table" in values:
        csv_path = Path(path).parent / values["beam_table"]
        if not csv_path.is_file():
            raise ConversionError(
                f"{path}: key 'beam_table': expected {SCHEMA['beam_table'].expected}, got "
                f"{shown(values['beam_table'])}: no file {csv_path}"
            )
        table = read_beam_table(csv_path)
    return SensorFile(
        name=values.get("name", "lidar"),
        model=values.get("model"),
        ego_from_sensor=_pose(values, str(path)),
        intensity_units=values.get("intensity_units"),
        intensity_scale=values.get("intensity_scale"),
        beam_table=table,
        timestamps=values.get("timestamps", "auto"),
        frame_interval_ms=values.get("frame_interval_ms", 100.0),
        bin_fields=values.get("bin_fields"),
        split=values.get("split"),
        source=str(path),
    )


def _pose(values: dict[str, Any], where: str) -> tuple[tuple[float, ...], ...]:
    """ego_from_sensor from the checked keys: the 4x4 matrix, or translation and
    rotation_wxyz (each the identity's where absent); not both ways."""
    if "ego_from_sensor" in values:
        both = [k for k in ("translation", "rotation_wxyz") if k in values]
        if both:
            raise ConversionError(
                f"{where}: keys 'ego_from_sensor' and {both[0]!r} both given; expected "
                "ego_from_sensor, or translation and rotation_wxyz"
            )
        pose: tuple[tuple[float, ...], ...] = values["ego_from_sensor"]
        return pose
    matrix = np.eye(4)
    w, x, y, z = values.get("rotation_wxyz", (1.0, 0.0, 0.0, 0.0))
    matrix[:3, :3] = quaternion_to_matrix(np.array([x, y, z, w]))
    matrix[:3, 3] = values.get("translation", (0.0, 0.0, 0.0))
    return tuple(tuple(float(v) for v in row) for row in matrix)


def read_beam_table(path: Path) -> BeamTable:
    """A beam table CSV: a header row, then one row per laser (blank rows skipped). The
    column whose header names an elevation (Elevation, elev_deg, vertical_angle, pitch ...)
    holds degrees within +-90; a Channel / laser / laser_id / id / ring column, if any, each
    laser's id (a whole number >= 0; else the row's index). Ids and elevations must each be
    distinct (DISTINCT_ELEVATION_DEG). ConversionError `FILE.csv: row R: ...`, R the row's
    line in the file (the header's is its own)."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConversionError(f"{path}: cannot read beam table ({e})") from None
    rows = [
        (number, row)
        for number, row in enumerate(csv.reader(text.splitlines()), 1)
        if any(cell.strip() for cell in row)
    ]
    if len(rows) < 2:
        raise ConversionError(
            f"{path}: no rows; expected laser_id,elevation rows (a header naming the columns, "
            "then one row per laser)"
        )
    (header_number, names), body = rows[0], rows[1:]
    header = [h.strip().lower() for h in names]
    elevation = next(
        (
            i
            for i, h in enumerate(header)
            if any(w in h for w in ELEVATION_WORDS) or h in ELEVATION_NAMES
        ),
        None,
    )
    if elevation is None:
        raise ConversionError(
            f"{path}: row {header_number}: header {shown(names)} names no elevation column; "
            "expected one named like 'Elevation' (degrees), and optionally 'laser_id'"
        )
    laser = next((i for i, h in enumerate(header) if h in LASER_NAMES), None)
    elevations: list[float] = []
    lasers: list[int] = []
    for number, row in body:
        elevations.append(_cell(path, number, row, names, elevation, _elevation))
        lasers.append(len(lasers) if laser is None else _cell(path, number, row, names, laser, _id))
    numbers = [number for number, _ in body]
    _check_distinct(path, numbers, elevations, lasers)
    return BeamTable(tuple(elevations), tuple(lasers))


def _elevation(cell: str) -> float:
    value = float(cell)
    if not -90 <= value <= 90:  # NaN fails too
        raise ValueError(cell)
    return value


def _id(cell: str) -> int:
    value = int(cell)
    if value < 0:
        raise ValueError(cell)
    return value


def _cell(
    path: Path,
    number: int,
    row: list[str],
    names: list[str],
    column: int,
    read: Callable[[str], Any],
) -> Any:
    """One cell of a beam table row, read; ConversionError naming the row and column."""
    what = "finite degrees within -90..90" if read is _elevation else "a whole number >= 0"
    cell = row[column].strip() if column < len(row) and row[column].strip() else None
    try:
        if cell is None:
            raise ValueError
        return read(cell)
    except ValueError:
        got = "missing" if cell is None else f"is {shown(cell)}"
        raise ConversionError(
            f"{path}: row {number}: column {names[column].strip()!r} {got}; expected {what}"
        ) from None


def _check_distinct(
    path: Path, numbers: list[int], elevations: list[float], lasers: list[int]
) -> None:
    """ConversionError naming the rows where a laser id repeats, or lasers share an
    elevation (within DISTINCT_ELEVATION_DEG)."""
    first_row: dict[int, int] = {}
    for number, laser in zip(numbers, lasers, strict=True):
        if laser in first_row:
            raise ConversionError(
                f"{path}: rows {first_row[laser]} and {number}: laser id {laser} repeated; "
                "expected one row per laser"
            )
        first_row[laser] = number
    order = np.argsort(elevations, kind="stable")
    gaps = np.diff(np.asarray(elevations)[order]) < DISTINCT_ELEVATION_DEG
    if not gaps.any():
        return
    start = int(np.argmax(gaps))
    stop = start + 1
    while stop < len(gaps) and gaps[stop]:
        stop += 1
    same = sorted(order[start : stop + 1])  # in the file's order
    raise ConversionError(
        f"{path}: lasers {', '.join(str(lasers[i]) for i in same)} (rows "
        f"{', '.join(str(numbers[i]) for i in same)}) share the elevation "
        f"{elevations[same[0]]:g} deg (within {DISTINCT_ELEVATION_DEG:g} deg); expected one "
        "elevation per laser"
    )
