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

Without a file the sensor is "lidar" at the ego origin, its units read off the intensity
field's type, timestamps "auto" (the numbers file names end with, their unit by magnitude,
where they are times; else the interval: `sources.pcd.timestamps_of`).
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.geometry.quaternion import quaternion_to_matrix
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
_KEYS = {
    "name",
    "model",
    "translation",
    "rotation_wxyz",
    "ego_from_sensor",
    "intensity_units",
    "intensity_scale",
    "beam_table",
    "timestamps",
    "frame_interval_ms",
    "bin_fields",
    "split",
}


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


def find_sensor_file(scans: Path, given: Path | None) -> SensorFile:
    """The sensor file `given`, else `sensor.toml` in the scans' folder, else the defaults."""
    if given is not None:
        return load_sensor_file(given)
    folder = scans if scans.is_dir() else scans.parent
    if (folder / SENSOR_FILE).is_file():
        return load_sensor_file(folder / SENSOR_FILE)
    return SensorFile()


def load_sensor_file(path: Path) -> SensorFile:
    """Read and check a sensor file; ConversionError naming the file and the key."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConversionError(f"{path}: cannot read sensor file ({e})") from None
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ConversionError(f"{path}: unknown keys {unknown}; expected some of {sorted(_KEYS)}")
    where = str(path)
    try:
        return SensorFile(
            name=_text(data, "name", "lidar", where),
            model=data.get("model"),
            ego_from_sensor=_pose(data, where),
            intensity_units=_choice(data, "intensity_units", INTENSITY_UNITS, where),
            intensity_scale=_positive(data, "intensity_scale", where),
            beam_table=None
            if "beam_table" not in data
            else read_beam_table(Path(path).parent / _text(data, "beam_table", "", where)),
            timestamps=_choice(data, "timestamps", TIMESTAMP_RULES, where) or "auto",
            frame_interval_ms=_positive(data, "frame_interval_ms", where) or 100.0,
            bin_fields=_bin_fields(data, where),
            split=None if "split" not in data else check_split_name(str(data["split"]), where),
            source=str(path),
        )
    except ValueError as e:
        if isinstance(e, ConversionError):
            raise
        raise ConversionError(str(e)) from None


def read_beam_table(path: Path) -> BeamTable:
    """A beam table CSV: the column whose header names an elevation (Elevation, elev_deg,
    vertical_angle ...) in degrees; the laser id from a Channel / laser / id column if any."""
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except (OSError, UnicodeDecodeError) as e:
        raise ConversionError(f"{path}: cannot read beam table ({e})") from None
    if len(rows) < 2:
        raise ConversionError(f"{path}: expected a header row and one row per beam")
    header = [h.strip().lower() for h in rows[0]]
    elevation = next(
        (i for i, h in enumerate(header) if "elev" in h or "vertical" in h or h == "pitch"), None
    )
    if elevation is None:
        raise ConversionError(
            f"{path}: no elevation column in header {rows[0]}; expected one named like "
            "'Elevation' (degrees)"
        )
    laser = next(
        (i for i, h in enumerate(header) if h in ("channel", "laser", "laser_id", "id", "ring")),
        None,
    )
    elevations: list[float] = []
    lasers: list[int] = []
    for number, row in enumerate(rows[1:], 2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            elevations.append(float(row[elevation]))
            lasers.append(int(row[laser]) if laser is not None else len(lasers))
        except (ValueError, IndexError):
            raise ConversionError(
                f"{path}: line {number}: {row}; expected a number in column "
                f"{rows[0][elevation]!r}" + ("" if laser is None else f" and {rows[0][laser]!r}")
            ) from None
    values = np.asarray(elevations)
    if not np.isfinite(values).all() or np.abs(values).max() > 90:
        raise ConversionError(f"{path}: elevations must be finite degrees within +-90")
    if len(set(lasers)) != len(lasers):
        raise ConversionError(f"{path}: laser ids repeat; expected one row per laser")
    return BeamTable(tuple(elevations), tuple(lasers))


def _text(data: dict[str, Any], key: str, default: str, where: str) -> str:
    value = data.get(key, default)
    if not isinstance(value, str) or not value:
        raise ConversionError(f"{where}: {key} = {value!r}; expected a non-empty string")
    return value


def _choice(data: dict[str, Any], key: str, choices: tuple[str, ...], where: str) -> str | None:
    value = data.get(key)
    if value is not None and value not in choices:
        raise ConversionError(f"{where}: {key} = {value!r}; expected one of {list(choices)}")
    return value


def _positive(data: dict[str, Any], key: str, where: str) -> float | None:
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < 1e12:
        raise ConversionError(f"{where}: {key} = {value!r}; expected a positive number")
    return float(value)


def _pose(data: dict[str, Any], where: str) -> tuple[tuple[float, ...], ...]:
    """ego_from_sensor from a 4x4 matrix or translation + rotation_wxyz (identity parts)."""
    if "ego_from_sensor" in data:
        if "translation" in data or "rotation_wxyz" in data:
            raise ConversionError(
                f"{where}: ego_from_sensor and translation/rotation_wxyz both given; expected one"
            )
        matrix = np.asarray(data["ego_from_sensor"], dtype=np.float64)
        if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
            raise ConversionError(f"{where}: ego_from_sensor: expected 4 rows of 4 numbers")
    else:
        matrix = np.eye(4)
        translation = np.asarray(data.get("translation", [0.0, 0.0, 0.0]), dtype=np.float64)
        rotation = np.asarray(data.get("rotation_wxyz", [1.0, 0.0, 0.0, 0.0]), dtype=np.float64)
        if translation.shape != (3,) or not np.isfinite(translation).all():
            raise ConversionError(f"{where}: translation: expected 3 numbers (metres)")
        if rotation.shape != (4,) or not np.isfinite(rotation).all() or not rotation.any():
            raise ConversionError(f"{where}: rotation_wxyz: expected a non-zero quaternion w x y z")
        matrix[:3, :3] = quaternion_to_matrix(np.roll(rotation, -1))
        matrix[:3, 3] = translation
    rotation_error = np.abs(matrix[:3, :3] @ matrix[:3, :3].T - np.eye(3)).max()
    if rotation_error > 1e-6 or not np.allclose(matrix[3], [0, 0, 0, 1]):
        raise ConversionError(f"{where}: ego_from_sensor: expected a rigid transform")
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _bin_fields(data: dict[str, Any], where: str) -> tuple[str, ...] | None:
    if "bin_fields" not in data:
        return None
    value = data["bin_fields"]
    if (
        not isinstance(value, list)
        or not all(isinstance(v, str) and v for v in value)
        or not {"x", "y", "z"} <= set(value)
        or len(set(value)) != len(value)
    ):
        raise ConversionError(
            f"{where}: bin_fields = {value!r}; expected distinct names including x, y and z"
        )
    return tuple(value)
