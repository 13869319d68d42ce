"""A KITTI object-benchmark root (velodyne/, image_2/ [image_3/], calib/, label_2/) as frames.

KITTI frames are unrelated snapshots, so each becomes its own log `kitti-<index>` (calibration
is per log, and KITTI's is per frame). The ego frame is the Velodyne's. Camera i sits where
its rectified projection P_i = K [I | t_i] says: cam_i_from_velo = [I | t_i] R0_rect
Tr_velo_to_cam with t_i = K^-1 P_i[:, 3]. Labels (camera-0 rectified frame: bottom-centre
location, h w l, rotation_y about the camera's y axis) become ego-frame boxes at their
geometric centre. The Velodyne scan has no ring field: rings come from scan order.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gsf_data.convert.bin_file import read_bin
from gsf_data.convert.detect import kitti_root
from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.images import image_file
from gsf_data.geometry.points_in_boxes import count_points_in_boxes_xyz
from gsf_data.geometry.se3 import inverse
from gsf_data.lidar.ring_recovery import NotSpinningLidarError, recover_rings
from gsf_data.store.boxes import Boxes
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

LIDAR = "velodyne"
CAMERAS = {"image_2": "P2", "image_3": "P3"}
FRAME_INTERVAL_NS = 100_000_000


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """KITTI calib file: name -> values (P0..P3 (12,), R0_rect (9,), Tr_velo_to_cam (12,) ...)."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise ConversionError(f"{path}: cannot read KITTI calibration ({e})") from None
    out = {}
    for line in lines:
        key, sep, values = line.partition(":")
        if sep and values.strip():
            try:
                out[key.strip()] = np.array([float(v) for v in values.split()])
            except ValueError:
                raise ConversionError(f"{path}: {key}: expected numbers, got {values!r}") from None
            if not np.isfinite(out[key.strip()]).all():
                raise ConversionError(f"{path}: {key}: expected finite numbers, got {values!r}")
    for key, size in (("R0_rect", 9), ("Tr_velo_to_cam", 12), ("P2", 12)):
        if key not in out or out[key].size != size:
            raise ConversionError(f"{path}: expected {key} with {size} values")
    return out


def rect_from_velo(calib: dict[str, np.ndarray]) -> np.ndarray:
    """(4, 4) rectified camera-0 frame from the Velodyne frame: R0_rect @ Tr_velo_to_cam."""
    r0 = np.eye(4)
    r0[:3, :3] = calib["R0_rect"].reshape(3, 3)
    tr = np.eye(4)
    tr[:3, :] = calib["Tr_velo_to_cam"].reshape(3, 4)
    return r0 @ tr


def camera_from_velo(
    calib: dict[str, np.ndarray], projection: str
) -> tuple[np.ndarray, np.ndarray]:
    """K (3, 3) and (4, 4) cam_from_velo of the rectified camera with projection `P2`/`P3`."""
    P = calib[projection].reshape(3, 4)
    K = P[:, :3]
    shift = np.eye(4)
    shift[:3, 3] = np.linalg.solve(K, P[:, 3])
    return K.copy(), shift @ rect_from_velo(calib)


def read_labels(
    path: Path, velo_from_rect: np.ndarray
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(categories, centres (N, 3), dims (N, 3) l w h, yaw (N,)) in the Velodyne frame."""
    categories, centres, dims, yaws = [], [], [], []
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CorruptInputError(str(path), e.start, "not KITTI label text (not UTF-8)") from None
    at = 0  # byte offset of the line, for errors
    for number, line in enumerate(text.splitlines(keepends=True), 1):
        start, at = at, at + len(line.encode())
        parts = line.split()
        if not parts or parts[0] == "DontCare":
            continue
        try:
            if len(parts) < 15:
                raise ValueError(f"{len(parts)} fields; expected 15")
            h, w, length = (float(v) for v in parts[8:11])
            x, y, z, ry = (float(v) for v in parts[11:15])
            if not np.isfinite([h, w, length, x, y, z, ry]).all() or min(h, w, length) <= 0:
                raise ValueError("expected finite numbers and positive h, w, l")
        except ValueError as e:
            raise CorruptInputError(
                str(path), start, f"line {number}: not a KITTI label ({e}): {line.strip()!r}"
            ) from None
        centre_rect = np.array(
            [x, y - h / 2, z, 1.0]
        )  # location is the bottom centre; y points down
        heading_rect = np.array([np.cos(ry), 0.0, -np.sin(ry)])  # rotation_y = 0 faces camera +x
        heading = velo_from_rect[:3, :3] @ heading_rect
        categories.append(parts[0].lower())
        centres.append((velo_from_rect @ centre_rect)[:3])
        dims.append([length, w, h])
        yaws.append(np.arctan2(heading[1], heading[0]))
    return (
        categories,
        np.array(centres).reshape(-1, 3),
        np.array(dims).reshape(-1, 3),
        np.array(yaws),
    )


def read_scan(path: Path) -> np.ndarray:
    """(N, 4) float32 x, y, z, reflectance of a KITTI Velodyne .bin scan (`bin_file.read_bin`)."""
    return read_bin(path, ("x", "y", "z", "reflectance"))


def kitti_frames(path: Path) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, calibration of its log) for every scan under the KITTI root `path`."""
    root = kitti_root(path)
    scans = sorted((root / "velodyne").glob("*.bin"))
    if not scans:
        raise ConversionError(f"{root / 'velodyne'}: no .bin scans")
    cameras = [c for c in CAMERAS if (root / c).is_dir()]
    for scan_path in scans:
        index = scan_path.stem
        stamp = int(index) * FRAME_INTERVAL_NS if index.isdigit() else 0
        points = read_scan(scan_path)
        try:
            recovery = recover_rings(points[:, 0], points[:, 1], points[:, 2])
        except NotSpinningLidarError as error:  # the same error, naming the scan
            raise NotSpinningLidarError(f"{scan_path}: {error.problem}") from error
        scan = LidarScan.from_points(
            points[:, :3], points[:, 3], timestamp_ns=stamp, ring=recovery.ring
        )
        calib = read_calib(root / "calib" / f"{index}.txt")
        elevations = np.asarray(recovery.elevations, dtype=np.float64)
        calibrations = [
            SensorCalibration(
                sensor=LIDAR,
                kind="lidar",
                ego_from_sensor=np.eye(4),
                model="Velodyne HDL-64E",
                beam_elevations=elevations if np.all(np.diff(elevations) >= 0) else None,
                intensity_units="reflectance",  # KITTI's fourth float is reflectance in [0, 1]
            )
        ]
        images = {}
        for cam in cameras:
            image_path = next(iter(sorted((root / cam).glob(f"{index}.*"))), None)
            if image_path is None:
                raise ConversionError(
                    f"{root / cam}: no image for scan {index}; expected {index}.png"
                )
            K, cam_from_velo = camera_from_velo(calib, CAMERAS[cam])
            image = image_file(image_path, stamp)
            images[cam] = image
            calibrations.append(
                SensorCalibration(
                    sensor=cam,
                    kind="camera",
                    ego_from_sensor=inverse(cam_from_velo),
                    model="KITTI rectified",
                    K=K,
                    width=image.width,
                    height=image.height,
                    distortion_model="none",
                    distortion=np.zeros(0),
                )
            )
        boxes = None
        label_path = root / "label_2" / f"{index}.txt"
        if label_path.is_file():
            categories, centres, dims, yaw = read_labels(label_path, inverse(rect_from_velo(calib)))
            counts = count_points_in_boxes_xyz(scan.x, scan.y, scan.z, centres, dims, yaw)
            boxes = Boxes.create(
                np.array([f"{index}-{i}" for i in range(len(categories))], dtype=object),
                np.array(categories, dtype=object),
                centres,
                dims,
                yaw,
                num_lidar_points_by_sensor={LIDAR: counts},
            )
        frame = Frame(
            log_id=f"kitti-{index}",
            frame_id=0,
            timestamp_ns=stamp,
            split="train" if root.name != "testing" else "test",
            world_from_ego=np.eye(4),
            lidar={LIDAR: scan},
            camera=images,
            boxes=boxes,
            source_id=index,
        )
        yield frame, calibrations
