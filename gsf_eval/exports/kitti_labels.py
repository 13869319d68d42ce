"""KITTI object-benchmark result files: one text file per frame, a line per detection.

Each line has KITTI's 16 columns: type, truncated, occluded, alpha, the 2D box (left, top,
right, bottom, pixels), dimensions (height, width, length, metres), location (the bottom
centre: half a height along the camera's +y from the box centre, as KITTI's upright boxes
have it), rotation_y (radians about the camera's y axis, 0 facing the camera's +x) and the
score. Truncation and occlusion are -1, as in results. Location and rotation are in
the frame of one camera of the dataset (OpenCV axes: x right, y down, z forward): "image_2"
when the dataset has it (a converted KITTI log), else the first camera, or the one named. For a
converted KITTI log this is the rectified frame of image_2, which differs from KITTI's
rectified camera-0 label frame by image_2's baseline K^-1 P2[:, 3] (about 6 cm along x).
The 2D box is the projection of the 8 corners through K, clipped to the image; detections
centred behind the camera or projecting outside the image are left out (KITTI scores only
objects in the image). Files are named by `frames.source_id` (the KITTI frame name of a
converted log), else <log_id>_<frame_id>; every evaluated frame gets one, empty or not.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gsf_data.geometry.box_corners import box_corners
from gsf_data.geometry.se3 import inverse, wrap_angle
from gsf_data.store.atomic import atomic_write_bytes
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_eval.errors import EvaluationError
from gsf_eval.exports.inputs import ExportInputs
from gsf_eval.protocols.classes import nuscenes_class

DEFAULT_CAMERA = "image_2"
# KITTI's types for gsf's and nuScenes' classes
_TYPES = {
    "car": "Car",
    "van": "Van",
    "truck": "Truck",
    "pedestrian": "Pedestrian",
    "person_sitting": "Person_sitting",
    "cyclist": "Cyclist",
    "bicycle": "Cyclist",
    "tram": "Tram",
    "misc": "Misc",
}


def kitti_type(category: str) -> str | None:
    """KITTI's type for a gsf category (its own name, or through its nuScenes class)."""
    name = category.lower()
    return _TYPES.get(name) or _TYPES.get(nuscenes_class(name) or "")


def write_kitti_labels(
    inputs: ExportInputs,
    out: Path,
    camera: str | None = None,
    kitti_calib: Path | None = None,
) -> list[str]:
    """One file per evaluated frame in `out`; returns notes on what was left out.

    kitti_calib: the KITTI calib/ folder of the converted frames: locations then go to
    KITTI's rectified camera-0 frame (the label files' own), image_2's frame less its baseline
    K^-1 P2[:, 3] read from calib/<frame>.txt (P3 for image_3).
    """
    dataset, pred = inputs.dataset, inputs.pred
    cameras = dataset.camera_sensors
    chosen = camera or (DEFAULT_CAMERA if DEFAULT_CAMERA in cameras else None)
    chosen = chosen or (cameras[0] if cameras else None)
    if chosen is None or chosen not in cameras:
        raise EvaluationError(
            f"{dataset.root}: no camera {chosen!r}; expected one of {list(cameras)} (KITTI labels "
            "are in a camera frame)",
            field="camera",
        )
    lines: list[list[str]] = [[] for _ in range(len(inputs.truth.frames))]
    left_out = {"type": 0, "view": 0}
    frames = inputs.truth.frames
    for code, log_id in enumerate(frames.logs):
        rows = np.flatnonzero(frames.log_code[pred.boxes.frame] == code)
        if len(rows) == 0:
            continue
        calibration = dataset.calibration(str(log_id))[chosen]
        assert calibration.K is not None and calibration.width and calibration.height
        offsets = np.zeros((len(rows), 3))
        if kitti_calib is not None:
            offsets = _camera0_offsets(inputs, rows, kitti_calib, chosen)
        for row, line in _log_lines(inputs, rows, calibration, left_out, offsets):
            lines[pred.boxes.frame[row]].append(line)
    _check_label_folder(out)
    # written beside it and swapped in whole: a KITTI evaluator scores every file of the
    # folder, so an earlier export's frames must not survive in it
    staged = out.parent / f".{out.name}.staging"
    shutil.rmtree(staged, ignore_errors=True)
    staged.mkdir(parents=True)
    try:
        for name, frame_lines in zip(inputs.frame_names(), lines, strict=True):
            atomic_write_bytes(staged / f"{name}.txt", "".join(frame_lines).encode())
        old = out.parent / f".{out.name}.replaced"
        if out.exists():
            out.rename(old)
        staged.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staged, ignore_errors=True)
    frame_text = (
        f"KITTI's rectified camera-0 frame (baselines from {kitti_calib})"
        if kitti_calib is not None
        else f"the frame of camera {chosen!r}"
    )
    notes = [f"KITTI labels in {frame_text}"]
    if left_out["type"]:
        notes.append(f"{left_out['type']} detections of categories without a KITTI type left out")
    if left_out["view"]:
        notes.append(f"{left_out['view']} detections outside camera {chosen!r}'s image left out")
    return notes


def _check_label_folder(out: Path) -> None:
    """EvaluationError unless `out` is new, empty, or an earlier label export (.txt files
    only), which the export then replaces whole."""
    if not out.exists():
        return
    if not out.is_dir():
        raise EvaluationError(f"{out}: is not a folder; expected a folder for KITTI label files")
    other = sorted(p.name for p in out.iterdir() if p.suffix != ".txt" or not p.is_file())
    if other:
        raise EvaluationError(
            f"{out}: holds {other[:3]} besides label files; expected a new folder or an "
            "earlier KITTI label export (which is replaced whole)"
        )


def _log_lines(
    inputs: ExportInputs,
    rows: np.ndarray,
    calibration: SensorCalibration,
    left_out: dict[str, int],
    offsets: np.ndarray,
) -> Iterator[tuple[int, str]]:
    """(row, line) of the detections `rows` of one log whose camera is `calibration`;
    offsets (R, 3) metres subtracted from each location (camera 0's baseline, or zeros)."""
    boxes, score = inputs.pred.boxes, inputs.pred.score
    assert boxes.z is not None and boxes.height is not None
    cam_from_ego = inverse(calibration.ego_from_sensor)
    rotation, shift = cam_from_ego[:3, :3], cam_from_ego[:3, 3]
    dims = np.stack([boxes.length[rows], boxes.width[rows], boxes.height[rows]], axis=1)
    centres = np.stack([boxes.x[rows], boxes.y[rows], boxes.z[rows]], axis=1)
    corners = box_corners(centres, dims, boxes.yaw[rows]) @ rotation.T + shift
    heading = np.stack([np.cos(boxes.yaw[rows]), np.sin(boxes.yaw[rows]), 0 * dims[:, 0]], axis=1)
    direction = heading @ rotation.T
    rotation_y = np.arctan2(-direction[:, 2], direction[:, 0])
    centre_cam = centres @ rotation.T + shift - offsets
    # KITTI's boxes stand on the camera's x-z plane: the bottom is half a height down its +y
    location = centre_cam + np.stack([0 * dims[:, 2], dims[:, 2] / 2, 0 * dims[:, 2]], axis=1)
    alpha = wrap_angle(rotation_y - np.arctan2(centre_cam[:, 0], centre_cam[:, 2]))
    K = calibration.K
    assert K is not None and calibration.width is not None and calibration.height is not None
    width, height = float(calibration.width), float(calibration.height)
    for k, row in enumerate(rows):
        kind = kitti_type(str(boxes.category[row]))
        if kind is None:
            left_out["type"] += 1
            continue
        points = corners[k]
        if centre_cam[k, 2] <= 0 or (points[:, 2] <= 0.1).all():
            left_out["view"] += 1
            continue
        front = points[points[:, 2] > 0.1]
        uv = (front @ K.T)[:, :2] / front[:, 2:3]
        left, top = np.clip(uv.min(axis=0), 0, [width - 1, height - 1])
        right, bottom_px = np.clip(uv.max(axis=0), 0, [width - 1, height - 1])
        if right <= left or bottom_px <= top:
            left_out["view"] += 1
            continue
        h, w, length = dims[k, 2], dims[k, 1], dims[k, 0]
        x, y, z = location[k]
        yield (
            int(row),
            (
                f"{kind} -1 -1 {alpha[k]:.4f} {left:.2f} {top:.2f} {right:.2f} {bottom_px:.2f} "
                f"{h:.4f} {w:.4f} {length:.4f} {x:.4f} {y:.4f} {z:.4f} {rotation_y[k]:.4f} "
                f"{score[row]:.6f}\n"
            ),
        )


def _camera0_offsets(
    inputs: ExportInputs, rows: np.ndarray, calib_dir: Path, camera: str
) -> np.ndarray:
    """(R, 3) the baseline K^-1 P[:, 3] of `camera` (P2 for image_2, P3 for image_3) from
    calib_dir/<frame name>.txt of each detection's frame."""
    from gsf_data.convert.sources.kitti import CAMERAS, read_calib

    if camera not in CAMERAS:
        raise EvaluationError(
            f"camera {camera!r} is not a KITTI camera (needed to read its calib files); expected "
            f"{sorted(CAMERAS)}",
            field="kitti_calib",
        )
    names = inputs.frame_names()
    baselines: dict[int, np.ndarray] = {}
    for frame in np.unique(inputs.pred.boxes.frame[rows]):
        path = calib_dir / f"{names[frame]}.txt"
        if not path.is_file():
            raise EvaluationError(
                f"{path}: not found; expected the KITTI calib file of frame {names[frame]!r}",
                field="kitti_calib",
            )
        projection = read_calib(path)[CAMERAS[camera]].reshape(3, 4)
        baselines[int(frame)] = np.linalg.solve(projection[:, :3], projection[:, 3])
    return np.array([baselines[int(f)] for f in inputs.pred.boxes.frame[rows]])


def read_kitti_labels(path: Path) -> list[dict[str, float | str]]:
    """The lines of a KITTI label or result file as dicts (the 15 label columns and, where
    present, the score): the reader the tests check exports with."""
    names = ["type", "truncated", "occluded", "alpha", "left", "top", "right", "bottom",
             "height", "width", "length", "x", "y", "z", "rotation_y", "score"]  # fmt: skip
    out = []
    for line in path.read_text().splitlines():
        values = line.split()
        if len(values) not in (15, 16):
            raise EvaluationError(f"{path}: a line of {len(values)} columns; expected 15 or 16")
        out.append({n: v if n == "type" else float(v) for n, v in zip(names, values, strict=False)})
    return out
