"""A PCD file, a KITTI-style `.bin` scan, or a folder of them, as the frames of one log.

Frames follow the files' names in natural order (scan_2 before scan_10); each frame's time
comes from its file name or a fixed interval (`sensor_file.SensorFile.timestamps`). Fields
are found by name as in PointCloud2: intensity (intensity, reflectivity, reflectance, i),
laser (ring, channel, laser_id, beam) and per-point time (time, t, timestamp, time_offset).
A PCD's VIEWPOINT is the sensor's pose in the cloud's frame, so points are moved into the
sensor frame by its inverse. Rings, 0 at the lowest beam:

- a laser field: renumbered by elevation (a factory table's laser ids where the sensor file
  gives one, else the lasers' measured elevations, learnt on the log's first scan);
- an organised cloud (HEIGHT > 1) without one: its rows, ordered the same way (an
  organised cloud's columns are its azimuth_idx, with a laser field or without);
- neither: recovered from the points (`lidar.ring_recovery`), through the beam table where
  one is given, else from the first scan's elevations; the beams found in the first scan
  (`lidar.ring_model`) then give the log's later scans their rings. A cloud that is not a
  spinning LiDAR's keeps no rings (and says why).

The sensor file gives the rest (name, pose, intensity units, split); without it the sensor
is "lidar" at the ego origin, poses are identity (a folder of scans has none), intensity
units come from the field's type (uint8, uint16; a float is unknown unless named
reflectance).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.convert.bin_file import read_bin
from gsf_data.convert.errors import ConversionError
from gsf_data.convert.pcd_file import read_pcd
from gsf_data.convert.pointcloud2 import (
    INTENSITY_NAMES,
    RING_NAMES,
    TIME_NAMES,
    first_field,
    intensity_units_of,
)
from gsf_data.convert.sensor_file import SensorFile
from gsf_data.errors import GsfError
from gsf_data.geometry.quaternion import quaternion_to_matrix
from gsf_data.geometry.se3 import inverse, transform_points
from gsf_data.lidar.laser_order import LaserOrder
from gsf_data.lidar.point_times import sweep_time_offsets
from gsf_data.lidar.ring_model import RingModel
from gsf_data.lidar.ring_recovery import NotSpinningLidarError, RingRecovery, recover_rings
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan, no_return
from gsf_data.store.sensor_calibration import SensorCalibration

SCAN_SUFFIXES = (".pcd", ".bin")
_EPOCH_NS = (1e17, 1e19)  # times since the epoch from 1973 to 2286, in ns
_NAME_UNITS_NS = {"name_ns": 1, "name_us": 1_000, "name_ms": 1_000_000, "name_s": 1_000_000_000}


@dataclass(frozen=True, eq=False)
class ScanPoints:
    """One file's valid points in the sensor frame: xyz (N, 3) float64 metres; intensity
    (N,) float32 (zeros without a field); laser (N,) int64 or None; row, column (N,) int64
    of an organised cloud or None; times (N,) the time field or None; dropped: points left
    out as NaN/inf or no return (x = y = z = 0); intensity_units by the field's type;
    intensity_field: its name or None."""

    xyz: np.ndarray
    intensity: np.ndarray
    laser: np.ndarray | None
    row: np.ndarray | None
    column: np.ndarray | None
    times: np.ndarray | None
    dropped: int
    intensity_units: str
    intensity_field: str | None


def scan_files(path: Path) -> list[Path]:
    """The scan at `path`, or the .pcd/.bin files in folder `path` in natural name order."""
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() not in SCAN_SUFFIXES:
            raise ConversionError(f"{path}: expected a .pcd or .bin scan, or a folder of them")
        return [path]
    if not path.is_dir():
        raise ConversionError(f"{path}: no such file or folder")
    files = [p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES]
    if not files:
        raise ConversionError(f"{path}: no .pcd or .bin scans in the folder")
    return sorted(files, key=natural_key)


def natural_key(path: Path) -> tuple[Any, ...]:
    """Sort key of a file name with its numbers compared as numbers (frame_2 < frame_10,
    1600000000.9 < 1600000000.10 as decimal times)."""
    parts = re.split(r"(\d+(?:\.\d+)?)", path.name)
    return tuple(
        (1, Decimal(0), p) if i % 2 == 0 else (0, Decimal(p), "") for i, p in enumerate(parts)
    )


def timestamps_of(files: list[Path], sensor: SensorFile) -> tuple[list[int], str]:
    """Each file's time in ns and how it was found (for the conversion's notes).

    The time in a name is the number it ends with (`1600000000123456789.pcd`, nuScenes'
    `n015-...__LIDAR_TOP__1532402927647951.pcd.bin`, `scan_000042.pcd`). With "auto", the
    numbers are times since the epoch where all of them are in one unit (1973-2286) and they
    increase in the files' order; else names that are wholly numbers are frame indices, and
    other names are spaced by the interval in order. A unit named (name_ns ... name_s) reads
    every name's number in it, and times out of order are an error."""
    rule = sensor.timestamps
    interval = round(sensor.frame_interval_ms * 1e6)
    by_position = [i * interval for i in range(len(files))]
    if rule == "interval":
        return by_position, f"every {sensor.frame_interval_ms} ms"
    numbers = [_name_number(f) for f in files]
    whole = all(n == _name_stem(f) for n, f in zip(numbers, files, strict=True))
    automatic = rule == "auto"
    if automatic:
        rule = _epoch_unit(numbers) or "index"
    if rule != "index" and None in numbers:
        bad = next(f.name for f, n in zip(files, numbers, strict=True) if n is None)
        raise ConversionError(
            f"{sensor.source or 'sensor file'}: timestamps = {sensor.timestamps!r} but file name "
            f"{bad!r} does not end with a number"
        )
    present = [s for s in numbers if s is not None]  # all of them where rule is a unit
    stamps = [] if rule == "index" else [_ns(s, _NAME_UNITS_NS[rule]) for s in present]
    disorder = _out_of_order(files, stamps)
    if automatic and (rule == "index" or disorder):
        if whole:
            return [round(float(s)) * interval for s in present], (
                f"file names as frame indices, every {sensor.frame_interval_ms} ms"
            )
        return by_position, f"every {sensor.frame_interval_ms} ms (file names are not times)"
    if disorder:
        raise ConversionError(
            f"{sensor.source or 'sensor file'}: timestamps = {sensor.timestamps!r}: {disorder}; "
            "expected times that increase in the files' name order"
        )
    where = "file names" if whole else "the numbers ending the file names"
    return stamps, f"from {where} ({rule.removeprefix('name_')})"


def _name_stem(path: Path) -> str:
    """The file's name without its suffix (both of nuScenes' `.pcd.bin`)."""
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return stem[:-4] if stem.lower().endswith(".pcd") else stem


def _name_number(path: Path) -> str | None:
    """The number the file's name ends with (digits, optionally a decimal part), or None."""
    match = re.search(r"\d+(\.\d+)?$", _name_stem(path))
    return match.group(0) if match else None


def _epoch_unit(numbers: list[str | None]) -> str | None:
    """The unit (name_ns ... name_s) that puts every number between 1973 and 2286 since the
    epoch, or None."""
    if None in numbers or not numbers:
        return None
    values = [float(s) for s in numbers if s is not None]
    low, high = min(values), max(values)
    return next(
        (
            name
            for name, scale in _NAME_UNITS_NS.items()
            if _EPOCH_NS[0] <= low * scale and high * scale < _EPOCH_NS[1]
        ),
        None,
    )


def _ns(number: str, scale: int) -> int:
    """The decimal `number` times `scale` (ns per unit), exactly: a float holds ~16 digits,
    and seconds since the epoch to the nanosecond have 19."""
    return round(Decimal(number) * scale)


def _out_of_order(files: list[Path], stamps: list[int]) -> str | None:
    """The first two files whose times (ns) do not increase, named, or None."""
    for (a, t), (b, u) in itertools.pairwise(zip(files, stamps, strict=False)):
        if t >= u:
            return f"{b.name!r} is not later than {a.name!r}"
    return None


def read_scan_file(path: Path, sensor: SensorFile) -> ScanPoints:
    """The valid points of one .pcd or .bin file (finite, not the no-return mark), in the
    sensor frame."""
    if path.suffix.lower() == ".bin":
        names = sensor.fields_of_bin(path)
        records = read_bin(path, names)
        fields = {name: records[:, i].copy() for i, name in enumerate(names)}
        viewpoint, width, height = None, 0, 1
    else:
        cloud = read_pcd(path)
        fields, width, height = cloud.fields, cloud.width, cloud.height
        viewpoint = cloud.viewpoint
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise ConversionError(f"{path}: fields {list(fields)}; expected x, y and z")
    columns = {name: fields[name] for name in (*"xyz",)}
    for name, values in columns.items():
        if values.ndim != 1:
            raise ConversionError(f"{path}: field {name!r} has count {values.shape[1]}; expected 1")
    xyz = np.column_stack([columns[a].astype(np.float64) for a in "xyz"])
    intensity_name = first_field(INTENSITY_NAMES, list(fields))
    laser_name = first_field(RING_NAMES, list(fields))
    time_name = first_field(TIME_NAMES, list(fields))
    intensity = (
        fields[intensity_name].astype(np.float32)
        if intensity_name
        else np.zeros(len(xyz), np.float32)
    )
    # as read, before VIEWPOINT: a driver marks a beam without a return x = y = z = 0
    finite = np.isfinite(xyz).all(axis=1) & np.isfinite(intensity) & ~no_return(xyz)
    organised = height > 1
    index = np.flatnonzero(finite)
    if viewpoint is not None and not np.allclose(viewpoint, [0, 0, 0, 1, 0, 0, 0]):
        sensor_in_cloud = np.eye(4)
        sensor_in_cloud[:3, :3] = quaternion_to_matrix(np.roll(viewpoint[3:], -1))
        sensor_in_cloud[:3, 3] = viewpoint[:3]
        xyz[index] = transform_points(inverse(sensor_in_cloud), xyz[index])
    laser = None
    if laser_name is not None:
        values = fields[laser_name]
        if values.ndim != 1 or not np.array_equal(values[index], np.round(values[index])):
            raise ConversionError(f"{path}: field {laser_name!r}: expected whole laser numbers")
        laser = values[index].astype(np.int64)
    units = (
        intensity_units_of(
            np.dtype([(intensity_name, fields[intensity_name].dtype)]), intensity_name
        )
        if intensity_name
        else "unknown"
    )
    return ScanPoints(
        xyz=xyz[index],
        intensity=intensity[index],
        laser=laser,
        row=index // width if organised and laser_name is None else None,
        column=index % width if organised else None,
        times=None if time_name is None else fields[time_name][index],
        dropped=int(len(xyz) - len(index)),
        intensity_units=units,
        intensity_field=intensity_name,
    )


class _LogRings:
    """How one log's scans get rings: learnt on its first scan, then held for the log."""

    def __init__(self, sensor: SensorFile) -> None:
        self.sensor = sensor
        self.order: LaserOrder | None = None
        self.table: np.ndarray | None = (
            None if sensor.beam_table is None else sensor.beam_table.sorted_elevations
        )
        self.recoveries: list[RingRecovery] = []
        self.confidences: list[float] = []
        self.model: RingModel | None = None  # the first scan's beams, for the later scans
        self.not_spinning: str | None = None

    def rings(self, points: ScanPoints, where: str) -> np.ndarray | None:
        """(N,) int16 rings of one scan, or None where the cloud is not a spinning LiDAR's."""
        x, y, z = points.xyz.T
        laser = points.laser if points.laser is not None else points.row
        if laser is not None:
            if self.order is None:
                table = self.sensor.beam_table
                if table is not None and points.laser is not None:
                    self.order = LaserOrder.from_table(
                        table.ring_of_laser(), table.sorted_elevations
                    )
                else:
                    self.order = LaserOrder.learn(x, y, z, laser)
                self.table = self.order.elevations
            return self.order.rings(laser, where)
        if self.not_spinning is not None:
            return None
        if self.model is not None:
            ring, confidence = self.model.rings(x, y, z)
            self.confidences.append(confidence)
            return ring
        try:
            recovered = recover_rings(x, y, z, self.table)
        except NotSpinningLidarError as e:
            self.not_spinning = str(e)
            return None
        if self.table is None:
            self.table = recovered.elevations
        self.recoveries.append(recovered)
        self.confidences.append(recovered.confidence)
        self.model = recovered.model
        return recovered.ring

    def note(self) -> str:
        """How the rings were found, for the conversion's report."""
        if self.order is not None:
            field = "the beam table's laser ids" if self.order.source == "table" else "elevation"
            return f"{len(self.order.elevations)} rings from the laser numbers" + (
                f", renumbered by {field}" if self.order.renumbered else ""
            )
        if self.not_spinning is not None:
            return f"no rings: {self.not_spinning}"
        if not self.recoveries:
            return "no rings (no points)"
        methods = sorted({r.method for r in self.recoveries})
        return (
            f"{len(self.table) if self.table is not None else 0} rings recovered "
            f"({', '.join(methods)}; lowest confidence {min(self.confidences):.3f} over "
            f"{len(self.confidences)} scans)"
        )


def pcd_frames(
    path: Path, log_id: str, sensor: SensorFile, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, the log's calibration) for every scan at `path` (a file or a folder), in
    natural file-name order; stats["notes"] gets how times, rings and units were found."""
    files = scan_files(path)
    stamps, how = timestamps_of(files, sensor)
    rings = _LogRings(sensor)
    units: str | None = sensor.intensity_units
    times_dropped = 0
    points_dropped = 0
    no_intensity = False
    calibration: list[SensorCalibration] = []
    for frame_id, (file, stamp) in enumerate(zip(files, stamps, strict=True)):
        points = read_scan_file(file, sensor)
        try:
            ring = rings.rings(points, str(file))
        except GsfError as e:
            raise ConversionError(str(e)) from None
        if units is None:
            units = points.intensity_units
        no_intensity |= points.intensity_field is None
        offsets = sweep_time_offsets(points.times, stamp, points.xyz[:, 0], points.xyz[:, 1])
        times_dropped += offsets is None and points.times is not None
        points_dropped += points.dropped
        scan = LidarScan(
            x=points.xyz[:, 0].astype(np.float32),
            y=points.xyz[:, 1].astype(np.float32),
            z=points.xyz[:, 2].astype(np.float32),
            intensity=points.intensity,
            ring=ring,
            azimuth_idx=None if points.column is None else points.column.astype(np.int32),
            timestamp_ns=stamp,
            num_invalid_dropped=points.dropped,
            time_offset_ns=offsets,
        )
        if not calibration:
            calibration = [
                SensorCalibration(
                    sensor=sensor.name,
                    kind="lidar",
                    ego_from_sensor=sensor.pose(),
                    model=sensor.model,
                    beam_elevations=rings.table,
                    intensity_units=units,
                    intensity_scale=sensor.intensity_scale,
                )
            ]
        yield (
            Frame(
                log_id=log_id,
                frame_id=frame_id,
                timestamp_ns=stamp,
                split=sensor.split or "train",
                world_from_ego=np.eye(4),
                lidar={sensor.name: scan},
                camera={},
                boxes=None,
                source_id=file.name,
            ),
            calibration,
        )
    notes = stats.setdefault("notes", [])
    notes.append(f"{sensor.name}: {rings.note()}")
    if points_dropped:
        notes.append(
            f"{sensor.name}: {points_dropped} points dropped (NaN/inf, or x = y = z = 0: no return)"
        )
    notes.append(f"times {how}; no poses (identity world_from_ego)")
    if no_intensity:
        notes.append(f"{sensor.name}: no intensity field: intensities are 0")
    elif units in (None, "unknown"):
        notes.append(
            f"{sensor.name}: intensity units unknown (say intensity_units in the sensor file, "
            "or give simulate-lidar --intensity-scale)"
        )
    if times_dropped:
        notes.append(
            f"{sensor.name}: per-point time field not kept in {times_dropped} scans (it does not "
            "span a sweep, or fits no known unit)"
        )
