"""nuScenes / Lyft Level 5 devkit tables (sample, sample_data, calibrated_sensor, sensor,
ego_pose, sample_annotation, instance, category, scene) as frames; also the one-sample
summary `sample.json` (matrices and LiDAR-frame boxes of one keyframe).

Devkit conventions: quaternions are (w, x, y, z); translations metres; `calibrated_sensor`
is ego_from_sensor; `ego_pose` is world_from_ego at that sample_data's timestamp
(microseconds); annotation `size` is (width, length, height) and boxes are in the world
frame. One frame per sample (keyframes), posed at its reference LiDAR's ego pose; a scene is
a log. Files the tables name but that are absent are collected and reported by name.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.convert.detect import check_input, devkit_table_dir
from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.images import image_file
from gsf_data.geometry.points_in_boxes import count_points_in_boxes_xyz
from gsf_data.geometry.quaternion import quaternion_to_matrix
from gsf_data.geometry.se3 import inverse, transform_points
from gsf_data.store.boxes import Boxes
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

REFERENCE_LIDAR = "LIDAR_TOP"
TABLES = (
    "sample",
    "sample_data",
    "calibrated_sensor",
    "sensor",
    "ego_pose",
    "sample_annotation",
    "instance",
    "category",
    "scene",
)


def devkit_pose(rotation_wxyz: Any, translation: Any) -> np.ndarray:
    """(4, 4) a_from_b of a devkit (w, x, y, z) quaternion and translation; ValueError for
    NaN, inf or a zero quaternion."""
    w, x, y, z = (float(v) for v in rotation_wxyz)
    values = [w, x, y, z, *(float(v) for v in translation)]
    if len(values) != 7 or not np.isfinite(values).all() or not any(values[:4]):
        raise ValueError(
            f"rotation {list(rotation_wxyz)} and translation {list(translation)}: expected "
            "finite numbers, a non-zero quaternion and 3 coordinates"
        )
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix(np.array([x, y, z, w]))
    pose[:3, 3] = [float(v) for v in translation]
    return pose


@dataclass(frozen=True, eq=False)
class SensorRecord:
    """One keyframe sample_data: sensor name, modality, file path, ego_from_sensor (4, 4),
    K (3, 3) or None, timestamp ns, width/height (0 if unknown)."""

    name: str
    modality: str
    path: Path
    ego_from_sensor: np.ndarray
    K: np.ndarray | None
    timestamp_ns: int
    width: int
    height: int


@dataclass(frozen=True, eq=False)
class SampleRecord:
    """One sample joined across the tables; boxes in the ego frame at the reference LiDAR's
    instant: centres (N, 3), dims (N, 3) length, width, height, yaw (N,)."""

    log_id: str
    timestamp_ns: int
    world_from_ego: np.ndarray
    sensors: dict[str, SensorRecord]
    track_id: np.ndarray
    category: np.ndarray
    centres: np.ndarray
    dims: np.ndarray
    yaw: np.ndarray
    num_lidar_pts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    source_id: str | None = None  # the sample token


class _Row(dict[str, Any]):
    """A table row whose missing key is a ConversionError naming the table and the row."""

    def __init__(self, table: Path, row: dict[str, Any]) -> None:
        super().__init__(row)
        self.table = table

    def __missing__(self, key: str) -> Any:
        raise ConversionError(
            f"{self.table}: row {self.get('token', '(no token)')!r} has no {key!r}; expected "
            "the devkit's fields"
        )


class _Tokens(dict[str, Any]):
    """A table's rows by token; a token no row has is a ConversionError naming the table."""

    def __init__(self, table: Path, rows: list[_Row]) -> None:
        super().__init__((row["token"], row) for row in rows)
        self.table = table

    def __missing__(self, token: str) -> Any:
        raise ConversionError(f"{self.table}: no row with token {token!r} (named by another table)")


def _load(table_dir: Path, name: str) -> list[_Row]:
    path = table_dir / f"{name}.json"
    try:
        rows = json.loads(path.read_text())
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ValueError("expected a JSON list of objects")
        return [_Row(path, row) for row in rows]
    except FileNotFoundError:
        raise ConversionError(
            f"{path}: devkit table missing; expected {', '.join(TABLES)}"
        ) from None
    except (OSError, ValueError) as e:
        raise ConversionError(f"{path}: cannot read devkit table ({e})") from None


def join_samples(table_dir: Path) -> list[SampleRecord]:
    """Every sample of the devkit tables in `table_dir`, joined, in (log, time) order.

    Raises ConversionError naming the table for a missing field or token, naming the folder
    and the value for a value of the wrong kind (a size of 2 numbers, a NaN pose ...).
    """
    try:
        return _join_samples(table_dir)
    except (TypeError, ValueError, IndexError) as e:
        if isinstance(e, ConversionError):
            raise
        raise ConversionError(f"{table_dir}: devkit tables hold a bad value ({e})") from None


def _join_samples(table_dir: Path) -> list[SampleRecord]:
    t = {name: _load(table_dir, name) for name in TABLES}
    by_token = {name: _Tokens(table_dir / f"{name}.json", rows) for name, rows in t.items()}
    dataroot = table_dir.parent
    data_of: dict[str, list[_Row]] = defaultdict(list)
    for sd in t["sample_data"]:
        if sd.get("is_key_frame", True):
            data_of[sd["sample_token"]].append(sd)
    boxes_of: dict[str, list[_Row]] = defaultdict(list)
    for ann in t["sample_annotation"]:
        boxes_of[ann["sample_token"]].append(ann)
    out = []
    for sample in sorted(t["sample"], key=lambda s: (s["scene_token"], s["timestamp"])):
        where = f"{table_dir}: sample {sample['token']}"
        sensors: dict[str, SensorRecord] = {}
        poses: dict[str, np.ndarray] = {}
        for sd in data_of[sample["token"]]:
            calib = by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]
            sensor = by_token["sensor"][calib["sensor_token"]]
            channel = sensor["channel"]
            intrinsic = calib.get("camera_intrinsic") or None
            sensors[channel] = SensorRecord(
                name=channel.lower(),
                modality=sensor["modality"],
                path=dataroot / sd["filename"],
                ego_from_sensor=devkit_pose(calib["rotation"], calib["translation"]),
                K=None if not intrinsic else np.asarray(intrinsic, dtype=np.float64),
                timestamp_ns=round(float(sd["timestamp"]) * 1000),
                width=int(sd.get("width") or 0),
                height=int(sd.get("height") or 0),
            )
            ego = by_token["ego_pose"][sd["ego_pose_token"]]
            poses[channel] = devkit_pose(ego["rotation"], ego["translation"])
        lidars = sorted(c for c, s in sensors.items() if s.modality == "lidar")
        if not lidars:
            raise ConversionError(
                f"{where}: no keyframe LiDAR sample_data; expected {REFERENCE_LIDAR}"
            )
        reference = REFERENCE_LIDAR if REFERENCE_LIDAR in lidars else lidars[0]
        world_from_ego = poses[reference]
        ego_from_world = inverse(world_from_ego)
        anns = boxes_of[sample["token"]]
        centres, dims, yaws, tracks, cats = [], [], [], [], []
        for ann in anns:
            box = ego_from_world @ devkit_pose(ann["rotation"], ann["translation"])
            width, length, height = ann["size"]
            instance = by_token["instance"][ann["instance_token"]]
            cats.append(by_token["category"][instance["category_token"]]["name"])
            tracks.append(ann["instance_token"])
            centres.append(box[:3, 3])
            dims.append([length, width, height])
            yaws.append(np.arctan2(box[1, 0], box[0, 0]))
        scene = by_token["scene"].get(sample["scene_token"], {})
        out.append(
            SampleRecord(
                log_id=str(scene.get("name") or sample["scene_token"][:16]),
                timestamp_ns=sensors[reference].timestamp_ns,
                world_from_ego=world_from_ego,
                sensors={
                    reference: sensors[reference],
                    **{c: s for c, s in sensors.items() if c != reference},
                },
                track_id=np.array(tracks, dtype=object),
                category=np.array(cats, dtype=object),
                centres=np.array(centres).reshape(-1, 3),
                dims=np.array(dims).reshape(-1, 3),
                yaw=np.array(yaws),
                num_lidar_pts=np.array([int(a.get("num_lidar_pts", -1)) for a in anns]),
                source_id=str(sample["token"]),
            )
        )
    return out


def summary_sample(path: Path) -> SampleRecord:
    """The one-keyframe summary `sample.json` (LiDAR-frame boxes) as a SampleRecord;
    ConversionError naming the file for JSON it cannot read or a missing or bad field."""
    try:
        return _summary_sample(path)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        if isinstance(e, ConversionError):
            raise
        what = f"no field {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise ConversionError(f"{path}: not a one-sample summary ({what})") from None


def _summary_sample(path: Path) -> SampleRecord:
    data = json.loads(path.read_text())
    ego_from_lidar = np.asarray(data["ego_from_lidar"], dtype=np.float64)
    stamp = round(float(data["timestamp_s"]) * 1e9)
    sensors = {
        "LIDAR_TOP": SensorRecord(
            "lidar_top",
            "lidar",
            path.parent / data["lidar_file"],
            ego_from_lidar,
            None,
            stamp,
            0,
            0,
        )
    }
    for channel, cam in data["cameras"].items():
        sensors[channel] = SensorRecord(
            channel.lower(),
            "camera",
            path.parent / cam["file"],
            np.asarray(cam["ego_from_camera"], dtype=np.float64),
            np.asarray(cam["K"], dtype=np.float64),
            round(float(cam["timestamp_s"]) * 1e9),
            0,
            0,
        )
    boxes = data["boxes"]
    lidar_boxes = np.array(
        [b["box_lidar_centre_xyz_lwh_yaw"] for b in boxes], dtype=np.float64
    ).reshape(-1, 7)
    yaw_offset = np.arctan2(ego_from_lidar[1, 0], ego_from_lidar[0, 0])
    return SampleRecord(
        log_id=f"nuscenes-{str(data['token'])[:8]}",
        timestamp_ns=stamp,
        world_from_ego=np.asarray(data["world_from_ego"], dtype=np.float64),
        sensors=sensors,
        track_id=np.array([f"{data['token'][:8]}-{i}" for i in range(len(boxes))], dtype=object),
        category=np.array([b["category"] for b in boxes], dtype=object),
        centres=transform_points(ego_from_lidar, lidar_boxes[:, :3]),
        dims=lidar_boxes[:, 3:6],
        yaw=lidar_boxes[:, 6] + yaw_offset,
        num_lidar_pts=np.array([int(b["num_lidar_pts"]) for b in boxes]),
        source_id=str(data["token"]),
    )


def _samples(path: Path) -> list[SampleRecord]:
    check_input(Path(path), "nuscenes")  # a file, or a folder without tables, says so
    table_dir = devkit_table_dir(Path(path))
    if table_dir is None:
        raise ConversionError(
            f"{path}: no nuScenes/Lyft tables (sample_data.json) or sample.json found"
        )
    if (table_dir / "sample_data.json").is_file():
        return join_samples(table_dir)
    return [summary_sample(table_dir / "sample.json")]


def missing_files(samples: list[SampleRecord]) -> list[str]:
    """Names of the files the samples refer to that do not exist."""
    return sorted(
        {str(s.path) for r in samples for s in r.sensors.values() if not s.path.is_file()}
    )


def read_sweep(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 4) float32 x, y, z, intensity and (N,) int16 ring (None without one) of a devkit
    LiDAR .bin: 5 float32 a point (x, y, z, intensity, ring) when its size allows, else 4.

    Raises CorruptInputError for an empty file, one of no whole number of points, and ring
    values that are no beam numbers (NaN, fractions, beyond int16).
    """
    raw = np.fromfile(path, dtype=np.uint8)
    if raw.size == 0 or (raw.size % 16 and raw.size % 20):
        whole = raw.size - raw.size % 20
        reason = (
            "sweep is empty"
            if raw.size == 0
            else f"file is truncated ({raw.size} bytes: no whole number of 16- or 20-byte points)"
        )
        raise CorruptInputError(str(path), whole, f"{reason}; expected float32 points")
    columns = 5 if raw.size % 20 == 0 else 4
    points = raw.view(np.float32).reshape(-1, columns)
    if columns == 4:
        return points, None
    ring = points[:, 4]
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(ring) | (ring != np.round(ring)) | (ring < 0) | (ring > 32767)
    if bad.any():
        raise CorruptInputError(
            str(path),
            int(np.flatnonzero(bad)[0]) * 20 + 16,
            f"ring value {ring[bad][0]!r} is no beam number ({int(bad.sum())} such points)",
        )
    return points[:, :4], ring.astype(np.int16)


def devkit_frames(
    path: Path, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, calibration of its log) of every sample; ConversionError listing absent files."""
    samples = _samples(path)
    absent = missing_files(samples)
    stats["missing_files"] = absent
    if absent:
        shown = ", ".join(absent[:20])
        raise ConversionError(
            f"{path}: {len(absent)} files named by the tables are absent: {shown}"
            f"{f' (and {len(absent) - 20} more)' if len(absent) > 20 else ''}"
        )
    frame_ids: dict[str, int] = defaultdict(int)
    for record in samples:
        lidar, cameras, calibrations = {}, {}, []
        for channel, s in record.sensors.items():
            if s.modality == "lidar":
                points, ring = read_sweep(s.path)
                lidar[s.name] = LidarScan.from_points(
                    points[:, :3], points[:, 3], timestamp_ns=s.timestamp_ns, ring=ring
                )
                calibrations.append(
                    # nuScenes and Lyft sweeps store the intensity as 0-255
                    SensorCalibration(
                        s.name, "lidar", s.ego_from_sensor, model=channel, intensity_units="uint8"
                    )
                )
            elif s.modality == "camera" and s.K is not None:
                image = image_file(s.path, s.timestamp_ns)
                width, height = image.width, image.height
                cameras[s.name] = image
                calibrations.append(
                    SensorCalibration(
                        s.name,
                        "camera",
                        s.ego_from_sensor,
                        model=channel,
                        K=s.K,
                        width=width,
                        height=height,
                        distortion_model="none",
                        distortion=np.zeros(0),
                    )
                )
        by_sensor = {
            name: count_points_in_boxes_xyz(
                scan.x,
                scan.y,
                scan.z,
                record.centres,
                record.dims,
                record.yaw,
                boxes_from_points=next(c.ego_from_sensor for c in calibrations if c.sensor == name),
            )
            for name, scan in lidar.items()
        }
        boxes = Boxes.create(
            record.track_id,
            record.category,
            record.centres,
            record.dims,
            record.yaw,
            num_lidar_points_by_sensor=by_sensor,
        )
        frame = Frame(
            log_id=record.log_id,
            frame_id=frame_ids[record.log_id],
            timestamp_ns=record.timestamp_ns,
            split="train",
            world_from_ego=record.world_from_ego,
            lidar=lidar,
            camera=cameras,
            boxes=boxes,
            source_id=record.source_id,
        )
        frame_ids[record.log_id] += 1
        yield frame, calibrations
