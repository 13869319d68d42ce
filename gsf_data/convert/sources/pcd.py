"""A PCD file, a KITTI-style `.bin` scan, or a folder of them, as the frames of one log.

Frames follow the files' names in natural order (scan_2 before scan_10). Each frame's time
comes from its file name (`timestamps_of`, `sensor_file.SensorFile.timestamps`); where the
names hold no times, from the sweep's earliest per-point time where the points carry times
since the epoch, else a fixed interval. Each file's points are read by `scan_file` (fields
by name as in PointCloud2, moved into the sensor frame by the VIEWPOINT's inverse); a
VIEWPOINT also gives the frame its pose (world_from_ego = cloud_from_sensor @
sensor_from_ego), so clouds registered into one map keep their trajectory. The log's rings
are learnt once, on the first scan that can tell (`log_rings`: a laser field, an organised
cloud's rows where they are beams, or recovered from the points).

The sensor file gives the rest (name, pose, intensity units, split); without it the sensor
is "lidar" at the ego origin, poses are identity unless VIEWPOINTs give them, intensity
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

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.log_rings import LogRings
from gsf_data.convert.scan_file import ScanPoints, read_scan_file
from gsf_data.convert.sensor_file import SensorFile
from gsf_data.errors import GsfError
from gsf_data.geometry.se3 import inverse
from gsf_data.lidar.point_times import sweep_start_ns, sweep_time_offsets
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

SCAN_SUFFIXES = (".pcd", ".bin")
_EPOCH_NS = (1e17, 1e19)  # times since the epoch from 1973 to 2286, in ns
_NAME_UNITS_NS = {"name_ns": 1, "name_us": 1_000, "name_ms": 1_000_000, "name_s": 1_000_000_000}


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


@dataclass(frozen=True)
class NameTimes:
    """Each file's time (ns) as the names give it: stamps (one per file); how: for the
    conversion's notes; from_names: whether the names hold times (else the frames are
    spaced by the interval, and scans whose points carry times since the epoch take theirs)."""

    stamps: list[int]
    how: str
    from_names: bool


def timestamps_of(files: list[Path], sensor: SensorFile) -> NameTimes:
    """Each file's time in ns and how it was found.

    The time in a name is the number it ends with (`1600000000123456789.pcd`, nuScenes'
    `n015-...__LIDAR_TOP__1532402927647951.pcd.bin`, `scan_000042.pcd`). With "auto", the
    numbers are times since the epoch where all of them are in one unit (1973-2286); two
    files whose names give the same time are then an error. Else names that are wholly
    whole numbers, distinct, are frame indices spaced by the interval, and other names are
    spaced by the interval in order. A unit named (name_ns ... name_s) reads every name's
    number in it, and times out of order are an error."""
    rule = sensor.timestamps
    interval = round(sensor.frame_interval_ms * 1e6)
    spaced = NameTimes(
        [i * interval for i in range(len(files))],
        f"every {sensor.frame_interval_ms} ms (file names are not times)",
        False,
    )
    if rule == "interval":
        return NameTimes(spaced.stamps, f"every {sensor.frame_interval_ms} ms", False)
    numbers = [_name_number(f) for f in files]
    automatic = rule == "auto"
    if automatic:
        rule = _epoch_unit(numbers) or "index"
    if rule == "index":
        return _frame_indices(files, numbers, interval, sensor) or spaced
    if None in numbers:
        bad = next(f.name for f, n in zip(files, numbers, strict=True) if n is None)
        raise ConversionError(
            f"{sensor.source or 'sensor file'}: timestamps = {sensor.timestamps!r} but file name "
            f"{bad!r} does not end with a number"
        )
    stamps = [_ns(s, _NAME_UNITS_NS[rule]) for s in numbers if s is not None]
    disorder = _out_of_order(files, stamps)
    if disorder:
        given = (
            f"the file names read as times since the epoch ({rule.removeprefix('name_')})"
            if automatic
            else f"{sensor.source or 'sensor file'}: timestamps = {sensor.timestamps!r}"
        )
        raise ConversionError(
            f"{files[0].parent}: {given}, but {disorder}; expected times that increase in the "
            "files' name order (a sensor file's timestamps = \"interval\" spaces the frames "
            "evenly instead)"
        )
    whole = all(n == _name_stem(f) for n, f in zip(numbers, files, strict=True))
    where = "file names" if whole else "the numbers ending the file names"
    return NameTimes(stamps, f"from {where} ({rule.removeprefix('name_')})", True)


def _frame_indices(
    files: list[Path], numbers: list[str | None], interval: int, sensor: SensorFile
) -> NameTimes | None:
    """Names that are wholly distinct whole numbers as frame indices, or None."""
    whole = all(n == _name_stem(f) for n, f in zip(numbers, files, strict=True))
    if not whole or any(n is None or not n.isdigit() for n in numbers):
        return None
    indices = [int(n) for n in numbers if n is not None]
    if len(set(indices)) < len(indices) or max(indices) * interval >= 2**62:
        return None
    return NameTimes(
        [i * interval for i in indices],
        f"file names as frame indices, every {sensor.frame_interval_ms} ms",
        False,
    )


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


def pcd_frames(
    path: Path, log_id: str, sensor: SensorFile, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, the log's calibration) for every scan at `path` (a file or a folder), in
    natural file-name order; stats["notes"] gets how times, rings and units were found."""
    files = scan_files(path)
    times = timestamps_of(files, sensor)
    rings, learnt_on = _learn_rings(files, sensor)
    clock = _SweepClock(times)
    units: str | None = sensor.intensity_units
    dropped, posed, times_dropped, no_intensity = 0, 0, 0, 0
    calibration: list[SensorCalibration] = []
    sensor_from_ego = inverse(sensor.pose())
    for frame_id, file in enumerate(files):
        # the scan the rings were learnt on is not read twice
        points = learnt_on.pop(file) if file in learnt_on else read_scan_file(file, sensor)
        try:
            ring = rings.rings(points, str(file))
        except GsfError as e:
            raise ConversionError(str(e)) from None
        units = units or points.intensity_units
        no_intensity += points.intensity_field is None
        stamp = clock.stamp(frame_id, file, points.times)
        offsets = sweep_time_offsets(points.times, stamp, points.xyz[:, 0], points.xyz[:, 1])
        times_dropped += offsets is None and points.times is not None
        dropped += points.dropped
        viewpoint = points.cloud_from_sensor
        posed += viewpoint is not None and not np.array_equal(viewpoint, np.eye(4))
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
        calibration = calibration or [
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
        world_from_ego = np.eye(4) if viewpoint is None else viewpoint @ sensor_from_ego
        yield (
            Frame(
                log_id=log_id,
                frame_id=frame_id,
                timestamp_ns=stamp,
                split=sensor.split or "train",
                world_from_ego=world_from_ego,
                lidar={sensor.name: scan},
                camera={},
                boxes=None,
                source_id=file.name,
            ),
            calibration,
        )
    notes = stats.setdefault("notes", [])
    notes.append(f"{sensor.name}: {rings.note()}")
    if dropped:
        notes.append(
            f"{sensor.name}: {dropped} points dropped (NaN/inf, or x = y = z = 0: no return)"
        )
    poses = (
        f"poses from the files' VIEWPOINTs ({posed} of {len(files)} not the identity)"
        if posed
        else "no poses (identity world_from_ego)"
    )
    notes.append(f"times {clock.how}; {poses}")
    if no_intensity:
        notes.append(
            f"{sensor.name}: no intensity field in {no_intensity} of {len(files)} scans: "
            "their intensities are 0"
        )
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


def _learn_rings(files: list[Path], sensor: SensorFile) -> tuple[LogRings, dict[Path, ScanPoints]]:
    """The log's rings, learnt on the first scan that can tell (`log_rings`), and that scan's
    points by its file (the frames' pass takes them instead of reading the file again)."""
    rings = LogRings(sensor)
    for file in files:
        points = read_scan_file(file, sensor)
        if rings.learn(points, str(file)):
            return rings, {file: points}
    return rings, {}


class _SweepClock:
    """Each frame's time: the file names' where they hold times; else, where the scans'
    points carry times since the epoch, the sweep's earliest point; else the interval's."""

    def __init__(self, times: NameTimes) -> None:
        self.times = times
        self.from_points: bool | None = None  # decided on the first scan
        self.last: tuple[int, Path] | None = None
        self.how = times.how

    def stamp(self, frame_id: int, file: Path, point_times: np.ndarray | None) -> int:
        stamp = self.times.stamps[frame_id]
        if self.times.from_names:
            return stamp
        start = None if point_times is None else sweep_start_ns(point_times)
        if self.from_points is None:
            self.from_points = start is not None
            if start is not None:
                self.how = "from each sweep's earliest point time (times since the epoch)"
        if not self.from_points:
            return stamp
        if start is None:
            raise ConversionError(
                f"{file}: no per-point times since the epoch, which the earlier scans' times "
                "come from; expected them in every scan (or name the files by time)"
            )
        if self.last is not None and start <= self.last[0]:
            raise ConversionError(
                f"{file}: its earliest point time ({start} ns) is not later than "
                f"{self.last[1].name}'s ({self.last[0]} ns); expected sweeps in time order"
            )
        self.last = (start, file)
        return start
