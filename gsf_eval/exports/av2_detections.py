"""An Argoverse 2 detections file: the feather table av2's detection evaluation reads.

One row per detection with AV2's columns: tx_m, ty_m, tz_m (box centre, metres, ego frame at
the sweep), length_m, width_m, height_m, qw, qx, qy, qz (rotation about z from the yaw), score,
log_id, timestamp_ns (the frame's time) and category in AV2's upper-case names
(REGULAR_VEHICLE, PEDESTRIAN, ...). gsf's ego frame is AV2's for a converted AV2 log; the log
id and timestamp are the frame's own, so an export of a converted log names AV2's sweeps.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.feather as feather

from gsf_data.geometry.quaternion import yaw_quaternions
from gsf_data.store.atomic import atomic_path
from gsf_eval.exports.inputs import ExportInputs
from gsf_eval.protocols.classes import nuscenes_class

AV2_COLUMNS = (
    "tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz",
    "score", "log_id", "timestamp_ns", "category",
)  # fmt: skip
# AV2 categories for gsf's short names and nuScenes' classes; AV2's own pass through
_CATEGORIES = {
    "car": "REGULAR_VEHICLE",
    "van": "REGULAR_VEHICLE",
    "truck": "TRUCK",
    "bus": "BUS",
    "trailer": "VEHICULAR_TRAILER",
    "construction_vehicle": "LARGE_VEHICLE",
    "pedestrian": "PEDESTRIAN",
    "cyclist": "BICYCLIST",
    "bicycle": "BICYCLE",
    "motorcycle": "MOTORCYCLE",
    "traffic_cone": "CONSTRUCTION_CONE",
    "barrier": "CONSTRUCTION_BARREL",
}


def av2_category(category: str) -> str:
    """AV2's name for a gsf category (an upper-case AV2 name is kept as it is)."""
    if category.isupper():
        return category
    name = category.lower()
    mapped = _CATEGORIES.get(name) or _CATEGORIES.get(nuscenes_class(name) or "")
    return mapped or name.upper()


def write_av2_detections(inputs: ExportInputs, path: Path) -> list[str]:
    """The feather file at `path`; returns notes."""
    boxes, pred = inputs.pred.boxes, inputs.pred
    assert boxes.z is not None and boxes.height is not None
    frames = inputs.truth.frames
    quaternions = yaw_quaternions(boxes.yaw)  # (x, y, z, w)
    table = pa.table(
        {
            "tx_m": boxes.x,
            "ty_m": boxes.y,
            "tz_m": boxes.z,
            "length_m": boxes.length,
            "width_m": boxes.width,
            "height_m": boxes.height,
            "qw": quaternions[:, 3],
            "qx": quaternions[:, 0],
            "qy": quaternions[:, 1],
            "qz": quaternions[:, 2],
            "score": pred.score,
            "log_id": pa.array(frames.logs[frames.log_code[boxes.frame]].tolist(), pa.string()),
            "timestamp_ns": inputs.timestamp_ns[boxes.frame],
            "category": pa.array([av2_category(str(c)) for c in boxes.category], pa.string()),
        }
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        feather.write_feather(table, tmp, compression="uncompressed")
    return [f"{table.num_rows} detections in AV2's ego frame"]
