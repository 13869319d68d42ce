"""Argoverse 2 sensor-dataset logs (`<split>/<log_id>/`, AV2's own feather layout) as frames.

AV2 conventions: each sweep `sensors/lidar/<timestamp_ns>.feather` holds the points of both
roof LiDARs (two Velodyne VLP-32C: `laser_number` 0-31 the `up_lidar`, 32-63 the
`down_lidar`) in the ego frame, float16 x, y, z metres, uint8 intensity 0-255 and int32
`offset_ns` after the sweep's timestamp. gsf stores each unit as its own LiDAR, its points
moved into that unit's frame by `calibration/egovehicle_SE3_sensor.feather` (ego_from_sensor,
quaternions (w, x, y, z)); rings come from `laser_number` through the VLP-32C's beam table
(AV2 numbers the lasers in firing order, not by elevation). `city_SE3_egovehicle.feather` is
world_from_ego per timestamp; `annotations.feather` holds cuboids in the ego frame at each
sweep's timestamp. Camera images `sensors/cameras/<name>/<timestamp_ns>.jpg` join the sweep
they are nearest to (within half a sweep), with `calibration/intrinsics.feather`.

One frame per sweep; the log id is the log folder's name; the split is the name of the folder
above the log (train, val, test), else train. Every file is read against its schema and its
values checked (`av2_tables`); the cuboids are read and checked in `av2_annotations`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.images import image_file
from gsf_data.convert.pointcloud2 import intensity_units_of
from gsf_data.convert.sources.av2_annotations import Annotations
from gsf_data.convert.sources.av2_tables import POSE_COLUMNS, Av2Table, Column, read_feather
from gsf_data.geometry.se3 import inverse
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

LIDARS = ("up_lidar", "down_lidar")  # laser_number // 32
LASERS_PER_UNIT = 32
SPLITS = ("train", "val", "test")
SWEEP_INTERVAL_NS = 100_000_000
POSE_TOLERANCE_NS = 5_000_000  # AV2 records a pose at every sweep's timestamp
# elevation (degrees) of each VLP-32C laser by AV2's laser_number % 32: the product's table,
# as the shared log's far returns (> 10 m) show it laser by laser to 0.02 deg
VLP32C_ELEVATION_DEG = np.array(
    [
        7.0, -1.667, 1.667, -0.667, 15.0, -0.333, 3.333, 0.667,
        1.333, 0.0, 1.0, 2.333, 0.333, -1.0, 4.667, 10.333,
        -6.148, -15.639, -3.0, -2.0, -4.0, -8.843, -4.667, -3.333,
        -2.667, -5.333, -1.333, -7.254, -3.667, -11.31, -2.333, -25.0,
    ]
)  # fmt: skip
# ring (0 = lowest elevation) of each laser_number % 32
RING_OF_LASER = np.argsort(np.argsort(VLP32C_ELEVATION_DEG, kind="stable"), kind="stable")
# a laser whose far returns sit further than this from its table elevation means the
# calibration or the laser numbering is not what this module assumes
LASER_CHECK_DEG = 1.0
LASER_CHECK_RANGE = 10.0  # metres: nearer returns smear with the laser's height in the head
CAMERA_TOLERANCE_NS = SWEEP_INTERVAL_NS // 2


@dataclass(frozen=True)
class Av2Log:
    """One log folder and the split its path names."""

    path: Path
    split: str

    @property
    def log_id(self) -> str:
        return self.path.name


def is_av2_log(path: Path) -> bool:
    """Whether `path` is an AV2 log folder (sensors/lidar/ and city_SE3_egovehicle.feather)."""
    return (path / "sensors" / "lidar").is_dir() and (
        path / "city_SE3_egovehicle.feather"
    ).is_file()


def av2_logs(path: Path) -> list[Av2Log]:
    """The logs at `path`: one log folder, a split folder of logs, or a root of split folders;
    ConversionError when there are none."""
    path = Path(path)
    if is_av2_log(path):
        candidates = [path]
    else:
        candidates = sorted(p for p in path.glob("*") if p.is_dir() and is_av2_log(p))
        candidates += sorted(p for p in path.glob("*/*") if p.is_dir() and is_av2_log(p))
    if not candidates:
        raise ConversionError(
            f"{path}: no Argoverse 2 log found; expected a log folder holding sensors/lidar/ "
            "and city_SE3_egovehicle.feather, or <split>/<log_id>/ folders of them"
        )
    return [Av2Log(p, p.parent.name if p.parent.name in SPLITS else "train") for p in candidates]


def check_labelled_alike(logs: list[Path]) -> None:
    """ConversionError when some logs have annotations.feather and others not (AV2's test
    split is unlabelled): a dataset's shards hold the same components, and frames without
    boxes beside labelled ones would score every detection there as a false positive."""
    labelled = [log for log in logs if (log / "annotations.feather").is_file()]
    if labelled and len(labelled) != len(logs):
        bare = [log.name for log in logs if log not in labelled]
        raise ConversionError(
            f"{len(bare)} of {len(logs)} Argoverse 2 logs have no annotations.feather "
            f"({', '.join(bare[:3])}{' ...' if len(bare) > 3 else ''}: AV2's test split is "
            "unlabelled); expected all or none labelled: convert labelled and unlabelled logs "
            "into separate datasets"
        )


def sensor_poses(log: Path) -> dict[str, np.ndarray]:
    """ego_from_sensor (4, 4) by sensor name, from calibration/egovehicle_SE3_sensor.feather."""
    path = log / "calibration" / "egovehicle_SE3_sensor.feather"
    table = read_feather(
        path, {"sensor_name": Column("string", "sensor")} | POSE_COLUMNS, "sensor_name"
    )
    table.unique("sensor_name", "sensor")
    names = table.column("sensor_name").to_pylist()
    poses = dict(zip(names, table.poses(), strict=True))
    absent = [name for name in LIDARS if name not in poses]
    if absent:
        raise ConversionError(f"{path}: no row for {', '.join(absent)}; found {names}")
    return poses


def camera_names(log: Path) -> list[str]:
    """The cameras with images under the log's sensors/cameras/, sorted."""
    folder = log / "sensors" / "cameras"
    return sorted(p.name for p in folder.glob("*") if p.is_dir() and any(p.glob("*.jpg")))


def camera_calibrations(log: Path, ego_from: dict[str, np.ndarray]) -> dict[str, SensorCalibration]:
    """The calibration of every camera with images under sensors/cameras/, by name."""
    folder = log / "sensors" / "cameras"
    cameras = camera_names(log)
    if not cameras:
        return {}
    path = log / "calibration" / "intrinsics.feather"
    columns = {c: Column("number", "intrinsics") for c in ("fx_px", "fy_px", "cx_px", "cy_px")}
    columns |= {c: Column("number", "radial distortion") for c in ("k1", "k2", "k3")}
    columns |= {c: Column("integer", "pixels") for c in ("width_px", "height_px")}
    table = read_feather(path, {"sensor_name": Column("string", "camera")} | columns, "sensor_name")
    table.unique("sensor_name", "camera")
    rows = {row["sensor_name"]: row for row in table.table.to_pylist()}
    out = {}
    for name in cameras:
        if name not in rows or name not in ego_from:
            where = path if name not in rows else log / "calibration/egovehicle_SE3_sensor.feather"
            raise ConversionError(f"{where}: no row for camera {name} (its images are in {folder})")
        row = rows[name]
        out[name] = SensorCalibration(
            sensor=name,
            kind="camera",
            ego_from_sensor=ego_from[name],
            model="Argoverse 2",
            K=np.array(
                [[row["fx_px"], 0.0, row["cx_px"]], [0.0, row["fy_px"], row["cy_px"]], [0, 0, 1]]
            ),
            width=int(row["width_px"]),
            height=int(row["height_px"]),
            # AV2's radial k1 k2 k3 is OpenCV's plumb_bob without tangential terms
            distortion_model="plumb_bob",
            distortion=np.array([row["k1"], row["k2"], 0.0, 0.0, row["k3"]]),
        )
    return out


def lidar_calibrations(ego_from: dict[str, np.ndarray], units: str) -> list[SensorCalibration]:
    """Both VLP-32C units, beam table ascending (ring 0 lowest), intensities in `units` (the
    sweeps' intensity column's, `sweep_intensity_units`: AV2's are bytes 0-255, "uint8")."""
    elevations = np.deg2rad(np.sort(VLP32C_ELEVATION_DEG))
    return [
        SensorCalibration(
            sensor=name,
            kind="lidar",
            ego_from_sensor=ego_from[name],
            model="Velodyne VLP-32C",
            beam_elevations=elevations,
            intensity_units=units,
        )
        for name in LIDARS
    ]


_SWEEP_COLUMNS = {
    **{c: Column("number", "metres, ego frame", nulls=True) for c in "xyz"},
    "intensity": Column("number", "0-255", nulls=True),
    "laser_number": Column("integer", "0-63"),
    "offset_ns": Column("integer", "ns after the sweep's timestamp", optional=True),
}


def sweep_intensity_units(table: Av2Table) -> str:
    """The units of a sweep's intensities by the column's Arrow type, as PCD and PointCloud2
    fields map theirs (`intensity_units_of`): uint8 "uint8" (AV2's), uint16 "uint16", a float
    (or another integer) "unknown"."""
    kind = table.column("intensity").type.to_pandas_dtype()
    return intensity_units_of(np.dtype([("intensity", kind)]), "intensity")


def read_sweep(
    path: Path, ego_from: dict[str, np.ndarray], timestamp_ns: int, check_lasers: bool = True
) -> tuple[dict[str, LidarScan], dict[str, np.ndarray], str]:
    """Each unit's scan (sensor frame), its finite points in the ego frame ((3, N) float32,
    for counting box points as AV2 does) and the intensities' units. check_lasers: check the
    lasers' elevations against the table (`check_laser_elevations`; once a log is enough:
    numbering and mounting hold)."""
    table = read_feather(path, _SWEEP_COLUMNS)
    intensity_units = sweep_intensity_units(table)
    ego = np.stack([table.column(c).to_numpy().astype(np.float32) for c in "xyz"])
    intensity = table.column("intensity").to_numpy().astype(np.float32)
    laser = table.column("laser_number").to_numpy()
    offsets = (
        table.column("offset_ns").to_numpy().astype(np.int32)
        if "offset_ns" in table.column_names
        else None
    )
    if len(laser) and not 0 <= int(laser.min()) <= int(laser.max()) < 2 * LASERS_PER_UNIT:
        bad = int(laser.max()) if int(laser.min()) >= 0 else int(laser.min())
        row = int(np.flatnonzero(laser == bad)[0])
        raise table.error(row, f"laser_number {bad}: expected 0-63 (two 32-laser units)")
    sensor_from_ego = np.stack([inverse(ego_from[name]) for name in LIDARS])
    counts = np.bincount(laser // LASERS_PER_UNIT, minlength=len(LIDARS))
    units, most = len(LIDARS), int(counts.max()) if len(laser) else 0
    points = np.empty((units, 4, most), np.float32)
    rings = np.empty((units, most), np.int16)
    times = np.empty((units, most), np.int32)
    ego_xyz = np.empty((units, 3, most), np.float32)
    kept = _split_units(
        ego,
        intensity,
        laser,
        np.zeros(len(laser), np.int32) if offsets is None else offsets,
        sensor_from_ego,
        RING_OF_LASER.astype(np.int16),
        (points, rings, times, ego_xyz),
    )
    scans, ego_points = {}, {}
    for unit, name in enumerate(LIDARS):
        n = int(kept[unit])
        if check_lasers:
            check_laser_elevations(path, name, points[unit, :3, :n].T, rings[unit, :n])
        scans[name] = LidarScan(
            x=points[unit, 0, :n],
            y=points[unit, 1, :n],
            z=points[unit, 2, :n],
            intensity=points[unit, 3, :n],
            ring=rings[unit, :n],
            azimuth_idx=None,
            timestamp_ns=timestamp_ns,
            num_invalid_dropped=int(counts[unit] - n),
            time_offset_ns=None if offsets is None else times[unit, :n],
        )
        ego_points[name] = ego_xyz[unit, :, :n]
    return scans, ego_points, intensity_units


@numba.njit(cache=True)
def _split_units(
    ego: np.ndarray,
    intensity: np.ndarray,
    laser: np.ndarray,
    offsets: np.ndarray,
    sensor_from_ego: np.ndarray,
    ring_of_laser: np.ndarray,
    outputs: Any,
) -> np.ndarray:
    """One pass over a sweep, each finite point appended to its unit's rows of `outputs`: x, y,
    z in the unit's frame and intensity ((U, 4, n) float32), ring ((U, n) int16), offset
    ((U, n) int32) and x, y, z in the ego frame ((U, 3, n) float32). Returns the points kept
    per unit.

    ego: (3, N) float32 metres; intensity, laser, offsets: (N,); sensor_from_ego: (U, 4, 4);
    ring_of_laser: (32,) ring of each laser_number % 32."""
    points, ring, times, ego_xyz = outputs
    kept = np.zeros(points.shape[0], np.int64)
    for i in range(ego.shape[1]):
        u = laser[i] // 32
        x, y, z, value = ego[0, i], ego[1, i], ego[2, i], intensity[i]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and np.isfinite(value)):
            continue
        k = kept[u]
        m = sensor_from_ego[u]
        for axis in range(3):
            points[u, axis, k] = m[axis, 0] * x + m[axis, 1] * y + m[axis, 2] * z + m[axis, 3]
        points[u, 3, k] = value
        ring[u, k] = ring_of_laser[laser[i] % 32]
        times[u, k] = offsets[i]
        ego_xyz[u, 0, k], ego_xyz[u, 1, k], ego_xyz[u, 2, k] = x, y, z
        kept[u] = k + 1
    return kept


def check_laser_elevations(path: Path, sensor: str, xyz: np.ndarray, ring: np.ndarray) -> None:
    """ConversionError where a laser's far returns are not at its table elevation: the rings
    would be wrong (another sensor, another numbering, or a calibration of another vehicle).

    xyz: (N, 3) metres in the unit's frame; ring: (N,) the rings the table gave them."""
    horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
    far = horizontal > LASER_CHECK_RANGE
    elevation = np.rad2deg(np.arctan2(xyz[far, 2], horizontal[far]))
    table = np.sort(VLP32C_ELEVATION_DEG)
    for r in np.unique(ring[far]):
        mine = elevation[ring[far] == r]
        if len(mine) < 50:
            continue  # too few returns to tell (a laser aimed at the vehicle's own roof)
        number = int(np.flatnonzero(r == RING_OF_LASER)[0])
        measured, expected = float(np.median(mine)), float(table[r])
        if abs(measured - expected) > LASER_CHECK_DEG:
            raise ConversionError(
                f"{path}: {sensor} laser {int(number)}: far returns at {measured:.2f} deg "
                f"elevation in the {sensor} frame; expected {expected:.2f} deg (the VLP-32C "
                "table by AV2 laser_number): the calibration or the laser numbering differs"
            )


class _Images:
    """Each camera's image files by timestamp, to find the one nearest a sweep."""

    def __init__(self, log: Path, cameras: list[str]) -> None:
        self.folder = log / "sensors" / "cameras"
        self.files: dict[str, tuple[np.ndarray, list[Path]]] = {}
        for name in cameras:
            paths = sorted((self.folder / name).glob("*.jpg"), key=lambda p: p.stem)
            stamps = np.array([int(p.stem) for p in paths if p.stem.isdigit()], np.int64)
            order = np.argsort(stamps)
            self.files[name] = (stamps[order], [paths[i] for i in order])

    def nearest(self, name: str, timestamp_ns: int) -> tuple[Path, int]:
        """The image of camera `name` nearest `timestamp_ns`, and its timestamp."""
        stamps, paths = self.files[name]
        best = int(np.argmin(np.abs(stamps - timestamp_ns))) if len(stamps) else -1
        if best < 0 or abs(int(stamps[best]) - timestamp_ns) > CAMERA_TOLERANCE_NS:
            raise ConversionError(
                f"{self.folder / name}: no image within {CAMERA_TOLERANCE_NS / 1e6:.0f} ms of "
                f"sweep {timestamp_ns}; expected <timestamp_ns>.jpg images beside every sweep"
            )
        return paths[best], int(stamps[best])


def av2_frames(
    path: Path, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, its log's calibration) for every sweep of every log at `path`, in time order.

    stats["notes"] gets, per labelled log, how many cuboids' recounted points equal
    num_interior_pts (a warning below 95 %) and how many sweeps have no cuboids; per log
    whose intensities are not AV2's bytes, their units.
    """
    for log in av2_logs(path):
        yield from _log_frames(log, stats)


def _log_frames(
    log: Av2Log, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    sweeps = sorted(
        (p for p in (log.path / "sensors" / "lidar").glob("*.feather") if p.stem.isdigit()),
        key=lambda p: int(p.stem),
    )
    if not sweeps:
        raise ConversionError(f"{log.path / 'sensors' / 'lidar'}: no <timestamp_ns>.feather sweeps")
    ego_from = sensor_poses(log.path)
    cameras = camera_calibrations(log.path, ego_from)
    pose_path = log.path / "city_SE3_egovehicle.feather"
    pose_table = read_feather(
        pose_path, {"timestamp_ns": Column("integer", "ns")} | POSE_COLUMNS, "timestamp_ns"
    )
    pose_table.unique("timestamp_ns", "timestamp")
    pose_stamps = pose_table.column("timestamp_ns").to_numpy()
    poses = pose_table.poses()
    annotation_path = log.path / "annotations.feather"
    annotations = Annotations(annotation_path) if annotation_path.is_file() else None
    if annotations is not None:
        annotations.check_sweeps([int(p.stem) for p in sweeps])
    images = _Images(log.path, list(cameras))
    calibrations: list[SensorCalibration] = []
    units = ""
    for frame_id, sweep in enumerate(sweeps):
        stamp = int(sweep.stem)
        nearest = int(np.argmin(np.abs(pose_stamps - stamp))) if len(pose_stamps) else -1
        if nearest < 0 or abs(int(pose_stamps[nearest]) - stamp) > POSE_TOLERANCE_NS:
            raise ConversionError(
                f"{pose_path}: no pose within {POSE_TOLERANCE_NS / 1e6:.0f} ms of sweep {stamp}"
            )
        scans, ego_points, sweep_units = read_sweep(
            sweep, ego_from, stamp, check_lasers=frame_id == 0
        )
        if not calibrations:
            units = sweep_units
            calibrations = lidar_calibrations(ego_from, units) + list(cameras.values())
        elif sweep_units != units:
            raise ConversionError(
                f"{sweep}: column 'intensity' in units {sweep_units}; expected {units} as in "
                f"the log's first sweep {sweeps[0].name} (a LiDAR's intensities have one unit)"
            )
        camera = {name: image_file(*images.nearest(name, stamp)) for name in cameras}
        frame = Frame(
            log_id=log.log_id,
            frame_id=frame_id,
            timestamp_ns=stamp,
            split=log.split,
            world_from_ego=poses[nearest],
            lidar=scans,
            camera=camera,
            boxes=None if annotations is None else annotations.boxes_at(stamp, ego_points),
            source_id=sweep.stem,
        )
        yield frame, calibrations
    notes = stats.setdefault("notes", [])
    if annotations is not None:
        notes += annotations.notes(log.log_id)
    if units != "uint8":
        notes.append(f"{log.log_id}: {_units_note(units)}")


def _units_note(units: str) -> str:
    if units == "unknown":
        return (
            "the sweeps' intensity is not AV2's uint8 0-255 but a float (or signed) column: "
            "intensity units unknown (give simulate-lidar --intensity-scale)"
        )
    return f"the sweeps' intensity is not AV2's uint8 0-255: intensity units {units}"
