"""Small hand-made logs for the format tests: a few hundred LiDAR points, a tiny PNG, boxes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.finalize import finalize
from gsf_data.store.frame import Frame
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.manifest import Manifest
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import committed_shard, shard_name, write_shard
from gsf_data.store.tables import calibration_table

LIDAR = "lidar_top"
CAMERA = "front"
CATEGORIES = ("car", "pedestrian", "cyclist")


@dataclass(frozen=True)
class Log:
    log_id: str
    frames: list[Frame]
    calibration: list[SensorCalibration]


def make_calibration(image_size: tuple[int, int] = (8, 6)) -> list[SensorCalibration]:
    width, height = image_size
    ego_from_lidar = np.eye(4)
    ego_from_lidar[:3, 3] = (1.0, 0.0, 1.8)
    # camera looking forward: OpenCV z forward = ego x, x right = -ego y, y down = -ego z
    ego_from_camera = np.eye(4)
    ego_from_camera[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    ego_from_camera[:3, 3] = (1.5, 0.0, 1.5)
    return [
        SensorCalibration(
            sensor=LIDAR,
            kind="lidar",
            model="test-32",
            ego_from_sensor=ego_from_lidar,
            beam_elevations=np.linspace(-0.4, 0.1, 32),
            azimuth_step=2 * np.pi / 512,
            min_range=0.5,
            max_range=80.0,
            intensity_units="reflectance",
        ),
        SensorCalibration(
            sensor=CAMERA,
            kind="camera",
            model="pinhole",
            ego_from_sensor=ego_from_camera,
            K=np.array([[4.0, 0, width / 2], [0, 4.0, height / 2], [0, 0, 1]]),
            width=width,
            height=height,
            distortion_model="none",
            distortion=np.zeros(0),
        ),
    ]


def make_log(
    log_id: str, split: str, num_frames: int, rng: np.random.Generator, image_size=(8, 6)
) -> Log:
    width, height = image_size
    frames = []
    for frame_id in range(num_frames):
        stamp = 1_000_000_000 * (frame_id + 1)
        n = int(rng.integers(200, 400))
        xyz = rng.normal(scale=10.0, size=(n, 3))
        xyz[: int(rng.integers(0, 3))] = np.nan  # a few invalid returns, dropped and counted
        scan = LidarScan.from_points(
            xyz,
            rng.random(n),
            timestamp_ns=stamp,
            ring=rng.integers(0, 32, n),
            azimuth_idx=rng.integers(0, 512, n),
        )
        image = CameraImage.from_array(
            rng.integers(0, 256, (height, width, 3), dtype=np.uint8), timestamp_ns=stamp
        )
        k = int(rng.integers(0, 4))
        visibility = rng.random(k).astype(np.float32)
        visibility[::2] = np.nan
        boxes = Boxes.create(
            track_id=[f"{log_id}-t{i}" for i in range(k)],
            category=[CATEGORIES[i % 3] for i in range(k)],
            centres=rng.normal(scale=10, size=(k, 3)),
            dims=rng.random((k, 3)) + 1.0,
            yaw=rng.uniform(-6, 6, k),
            num_lidar_points_by_sensor={LIDAR: rng.integers(0, 50, k)},
            visibility=visibility,
            valid=rng.random(k) > 0.2,
        )
        pose = np.eye(4)
        pose[:3, 3] = (frame_id * 1.5, 0.2 * frame_id, 0.0)
        frames.append(
            Frame(
                log_id=log_id,
                frame_id=frame_id,
                timestamp_ns=stamp,
                split=split,
                world_from_ego=pose,
                lidar={LIDAR: scan},
                camera={CAMERA: image},
                boxes=boxes,
            )
        )
    return Log(log_id, frames, make_calibration(image_size))


def make_logs(
    seed: int = 0, num_frames: int = 5, splits: tuple[str, ...] = ("train", "val")
) -> list[Log]:
    """One log per split: log-a, log-b, ... of `num_frames` frames each."""
    rng = np.random.default_rng(seed)
    return [
        make_log(f"log-{chr(ord('a') + i)}", split, num_frames, rng)
        for i, split in enumerate(splits)
    ]


def log_components(log: Log, with_calibration: bool = True) -> dict[str, pa.Table]:
    tables = frame_tables(log.frames)
    if with_calibration:
        tables["calibration"] = calibration_table(log.log_id, log.calibration)
    return tables


SENSORS = {"lidar": {LIDAR: {"beams": 32}}, "camera": {CAMERA: {"rig": "test"}}}


def write_dataset(root: Path, logs: Sequence[Log], *, resume: bool = False) -> Manifest:
    """One shard per log; with resume, shards already committed are skipped."""
    names = []
    for i, log in enumerate(logs):
        name = shard_name(i)
        names.append(name)
        if resume and committed_shard(root, name) is not None:
            continue
        write_shard(root, name, log_components(log))
    return finalize(root, names, sensors=SENSORS, provenance={"command": "test", "seed": 0})


def all_frames(logs: Sequence[Log]) -> list[Frame]:
    return [f for log in logs for f in log.frames]


def assert_scans_equal(a: LidarScan, b: LidarScan) -> None:
    for name in ("x", "y", "z", "intensity", "ring", "azimuth_idx"):
        left, right = getattr(a, name), getattr(b, name)
        if left is None or right is None:
            assert left is None and right is None, name
        else:
            assert left.dtype == right.dtype, name
            np.testing.assert_array_equal(left, right, err_msg=name)
    assert a.timestamp_ns == b.timestamp_ns
    assert a.num_invalid_dropped == b.num_invalid_dropped


def assert_boxes_equal(a: Boxes, b: Boxes) -> None:
    assert len(a) == len(b)
    for name in (
        "track_id",
        "category",
        "x",
        "y",
        "z",
        "length",
        "width",
        "height",
        "yaw",
        "num_lidar_points",
        "visibility",
        "valid",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.num_lidar_points_by_sensor.keys() == b.num_lidar_points_by_sensor.keys() or not len(a)
    for sensor, counts in a.num_lidar_points_by_sensor.items():
        np.testing.assert_array_equal(counts, b.num_lidar_points_by_sensor[sensor])


def assert_frames_equal(
    read: Frame, source: Frame, components: Sequence[str] | None = None
) -> None:
    assert (read.log_id, read.frame_id, read.timestamp_ns, read.split) == (
        source.log_id,
        source.frame_id,
        source.timestamp_ns,
        source.split,
    )
    np.testing.assert_array_equal(read.world_from_ego, source.world_from_ego)
    if components is None or f"lidar/{LIDAR}" in components:
        assert_scans_equal(read.lidar[LIDAR], source.lidar[LIDAR])
    if components is None or f"camera/{CAMERA}" in components:
        image = read.camera[CAMERA]
        assert image.data == source.camera[CAMERA].data
        np.testing.assert_array_equal(image.image, source.camera[CAMERA].image)
    if components is None or "boxes" in components:
        assert read.boxes is not None and source.boxes is not None
        assert_boxes_equal(read.boxes, source.boxes)
