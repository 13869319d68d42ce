"""`gsf-data export-mcap`: one log of a dataset as a ROS 2 MCAP that Foxglove and RViz open.

Topics: `/tf_static` (base_link -> every sensor's frame, named after the sensor; cameras in
the OpenCV optical convention), `/tf` (map -> base_link per frame), `/<lidar>/points`
(PointCloud2: float32 x, y, z, intensity, and int16 ring / int32 azimuth_idx where known),
`/<camera>/image/compressed` + `/<camera>/camera_info`, `/boxes` (ground truth) and
`/predictions` (from a run dir) as MarkerArray cubes. `gsf-data convert` of the file
reproduces the log: that is what the names and fields are chosen for.

Styling, so that a viewer tells truth from prediction at a glance: ground truth is green
(grey where `valid` is false: ignored in scoring), predictions orange, every box with a
text label above it (ground truth: category and track id; predictions: category and score).
visualization_msgs/MarkerArray rather than foxglove.SceneUpdate: Foxglove, RViz and
`ros2 bag play` all show it, and `gsf-data convert` reads it back (its cubes; the text
markers are skipped). `/tf_static` carries rosbag2's `offered_qos_profiles` metadata with
transient_local durability, so `ros2 bag play` latches it for late subscribers as the
original publisher would.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.pointcloud2 import encode_points
from gsf_data.convert.ros2_schemas import definition, schema_name
from gsf_data.geometry.quaternion import matrix_to_quaternion, yaw_quaternions
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.progress import progress_bar
from gsf_data.store.dataset import Dataset
from gsf_data.store.frame import Boxes, CameraImage, Frame, LidarScan, SensorCalibration
from gsf_data.store.frame_lookup import log_frame_indices

if TYPE_CHECKING:
    from mcap.records import Schema
    from mcap_ros2.writer import Writer

# (r, g, b) of the cubes; a cube's alpha is 0.8 so the points inside stay visible
GROUND_TRUTH_RGB = (0.2, 0.8, 0.2)
IGNORED_RGB = (0.6, 0.6, 0.6)
PREDICTION_RGB = (1.0, 0.5, 0.0)
CUBE, TEXT_VIEW_FACING, DELETEALL = 1, 9, 3
LABEL_HEIGHT_M = 0.5  # text height of the labels above the boxes
# rosbag2's record of a latched publisher (reliable, transient_local, keep last 1): what
# `ros2 bag play` reads to offer /tf_static to late subscribers
_INFINITE = "\n    sec: 2147483647\n    nsec: 4294967295"
LATCHED_QOS = (
    "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n"
    f"  deadline:{_INFINITE}\n  lifespan:{_INFINITE}\n  liveliness: 1\n"
    f"  liveliness_lease_duration:{_INFINITE}\n  avoid_ros_namespace_conventions: false"
)
EGO_FRAME = "base_link"
WORLD_FRAME = "map"
BOXES_TOPIC = "/boxes"
PREDICTIONS_TOPIC = "/predictions"


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _header(ns: int, frame: str) -> dict[str, Any]:
    return {"stamp": _stamp(ns), "frame_id": frame}


def _transform(parent: str, child: str, pose: np.ndarray, ns: int) -> dict[str, Any]:
    q = matrix_to_quaternion(pose[:3, :3])
    t = pose[:3, 3]
    return {
        "header": _header(ns, parent),
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
            "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
        },
    }


def pointcloud2(scan: LidarScan, frame: str) -> dict[str, Any]:
    """A PointCloud2 message (as a dict) of a scan in its sensor frame."""
    columns: dict[str, np.ndarray] = {
        "x": scan.x,
        "y": scan.y,
        "z": scan.z,
        "intensity": scan.intensity,
    }
    if scan.ring is not None:
        columns["ring"] = scan.ring
    if scan.azimuth_idx is not None:
        columns["azimuth_idx"] = scan.azimuth_idx
    fields, step, data = encode_points(columns)
    return {
        "header": _header(scan.timestamp_ns, frame),
        "height": 1,
        "width": len(scan),
        "fields": [
            {"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": 1} for f in fields
        ],
        "is_bigendian": False,
        "point_step": step,
        "row_step": step * len(scan),
        "data": data,
        "is_dense": True,
    }


def camera_info(calib: SensorCalibration, ns: int) -> dict[str, Any]:
    """A CameraInfo (dict) of a camera calibration: K as recorded, P = [K | 0], R = I."""
    assert calib.K is not None
    K = calib.K
    return {
        "header": _header(ns, calib.sensor),
        "height": calib.height,
        "width": calib.width,
        "distortion_model": "plumb_bob"
        if calib.distortion_model in (None, "none")
        else calib.distortion_model,
        "d": [float(v) for v in (calib.distortion if calib.distortion is not None else [])],
        "k": [float(v) for v in K.reshape(-1)],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [float(v) for v in np.c_[K, np.zeros(3)].reshape(-1)],
    }


def marker_array(boxes: Boxes, ns: int, scores: np.ndarray | None = None) -> dict[str, Any]:
    """MarkerArray (dict): a DELETEALL, then per box a CUBE (ns = category, text = track id)
    and a TEXT_VIEW_FACING label above it, in base_link. scores: (N,) for predictions (orange,
    labelled "category score"); None for ground truth (green, grey where not valid,
    labelled "category track")."""
    markers: list[dict[str, Any]] = [{"header": _header(ns, EGO_FRAME), "action": DELETEALL}]
    quaternions = yaw_quaternions(boxes.yaw)
    for i in range(len(boxes)):
        category = str(boxes.category[i])
        if scores is None:
            ignored = boxes.valid is not None and not bool(boxes.valid[i])
            rgb = IGNORED_RGB if ignored else GROUND_TRUTH_RGB
            label = f"{category} {boxes.track_id[i]}"
        else:
            rgb, label = PREDICTION_RGB, f"{category} {float(scores[i]):.2f}"
        centre = {"x": float(boxes.x[i]), "y": float(boxes.y[i]), "z": float(boxes.z[i])}
        colour = {"r": rgb[0], "g": rgb[1], "b": rgb[2], "a": 0.8}
        markers.append(
            {
                "header": _header(ns, EGO_FRAME),
                "ns": category,
                "id": i,
                "type": CUBE,
                "action": 0,
                "pose": {
                    "position": centre,
                    "orientation": {
                        "x": 0.0,
                        "y": 0.0,
                        "z": float(quaternions[i, 2]),
                        "w": float(quaternions[i, 3]),
                    },
                },
                "scale": {
                    "x": float(boxes.length[i]),
                    "y": float(boxes.width[i]),
                    "z": float(boxes.height[i]),
                },
                "color": colour,
                "text": str(boxes.track_id[i]),
            }
        )
        above = dict(centre, z=centre["z"] + float(boxes.height[i]) / 2 + LABEL_HEIGHT_M)
        markers.append(
            {
                "header": _header(ns, EGO_FRAME),
                "ns": f"{category}/label",
                "id": i,
                "type": TEXT_VIEW_FACING,
                "action": 0,
                "pose": {
                    "position": above,
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
                "scale": {"x": 0.0, "y": 0.0, "z": LABEL_HEIGHT_M},
                "color": dict(colour, a=1.0),
                "text": label,
            }
        )
    return {"markers": markers}


def _predictions(run_dir: Path, log_id: str) -> dict[int, tuple[Boxes, np.ndarray]]:
    import pyarrow.parquet as pq

    path = Path(run_dir) / "predictions.parquet"
    try:
        table = pq.read_table(path).to_pandas()
    except (OSError, ValueError) as e:
        raise ConversionError(f"{path}: cannot read predictions ({e})") from None
    logs = sorted(set(table["log_id"].astype(str)))
    if len(table) and log_id not in logs:  # another dataset's or split's run: nothing to draw
        raise ConversionError(
            f"{path}: no detections of log {log_id!r} (it has detections of {logs[:4]}"
            f"{' ...' if len(logs) > 4 else ''}); expected the run of this dataset's log",
            field="run_dir",
        )
    table = table[table["log_id"] == log_id]
    out = {}
    for frame_id, rows in table.groupby("frame_id"):
        boxes = Boxes.create(
            np.array([f"pred-{i}" for i in range(len(rows))], dtype=object),
            rows["category"].astype(str).to_numpy(dtype=object),
            rows[["x", "y", "z"]].to_numpy(),
            rows[["length", "width", "height"]].to_numpy(),
            rows["yaw"].to_numpy(),
        )
        out[int(frame_id)] = (boxes, rows["score"].to_numpy())
    return out


def export_mcap(
    dataset: Path | str,
    out: Path | str,
    *,
    log_id: str | None = None,
    frames: tuple[int, int] | None = None,
    predictions: Path | None = None,
    chunk_size: int = 4 * 2**20,
    progress: bool = True,
) -> int:
    """Write one log of `dataset` to the MCAP file `out` (atomically); return the frame count.

    log_id: required when the dataset holds several logs; frames: (start, stop) frame ids.
    """
    from mcap_ros2.writer import Writer

    from gsf_data.store.atomic import atomic_path

    ds = Dataset.open(dataset)
    check_outside_inputs(out, [*dataset_inputs(ds), ("run directory", predictions)])
    log_id = export_log(ds, dataset, log_id)
    indices = list(log_frame_indices(ds, log_id, frames))
    if not indices:
        raise ConversionError(f"{dataset}: log {log_id!r} has no frames in {frames}")
    calibration = ds.calibration(log_id)
    preds = {} if predictions is None else _predictions(predictions, log_id)
    count = 0
    with atomic_path(Path(out)) as tmp, open(tmp, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size)
        log = _LogWriter(writer, calibration)
        for index in progress_bar(indices, desc="export frames", unit="frame", enabled=progress):
            frame = ds.frame(index)
            if count == 0:
                log.write_static_transforms(frame.timestamp_ns)
            log.write_frame(frame, preds.get(frame.frame_id))
            count += 1
        writer.finish()  # type: ignore[no-untyped-call]  # mcap_ros2 leaves finish unannotated
    return count


def export_log(ds: Dataset, dataset: Path | str, log_id: str | None) -> str:
    """The log to export: `log_id`, or the dataset's only log; ConversionError otherwise."""
    if log_id is None:
        if len(ds.log_ids) != 1:
            raise ConversionError(
                f"{dataset} holds logs {list(ds.log_ids)}; expected the one to export",
                field="log_id",
            )
        return str(ds.log_ids[0])
    if log_id not in ds.log_ids:
        raise ConversionError(f"{dataset}: no log {log_id!r}; logs: {list(ds.log_ids)}")
    return log_id


_MESSAGE_TYPES = (
    "tf2_msgs/TFMessage",
    "sensor_msgs/PointCloud2",
    "sensor_msgs/CompressedImage",
    "sensor_msgs/CameraInfo",
    "visualization_msgs/MarkerArray",
)


class _LogWriter:
    """Writes one log's messages through an mcap_ros2 Writer (topics as in the module
    docstring); calibration: the log's sensors by name."""

    def __init__(self, writer: Writer, calibration: dict[str, SensorCalibration]) -> None:
        self.writer = writer
        self.calibration = calibration
        self.schemas: dict[str, Schema] = {
            t: writer.register_msgdef(schema_name(t), definition(t)) for t in _MESSAGE_TYPES
        }
        self._latch("/tf_static", "tf2_msgs/TFMessage")

    def _latch(self, topic: str, message_type: str) -> None:
        """Register `topic` with rosbag2's offered-QoS metadata of a latched publisher.

        mcap_ros2's Writer registers channels without metadata on first write; registering
        the channel here first (on its underlying mcap writer) and telling it the id is the
        one way to give a channel metadata through it.
        """
        channel = self.writer._writer.register_channel(
            topic=topic,
            message_encoding="cdr",
            schema_id=self.schemas[message_type].id,
            metadata={"offered_qos_profiles": LATCHED_QOS},
        )
        self.writer._channel_ids[topic] = channel

    def _write(self, topic: str, message_type: str, message: dict[str, Any], ns: int) -> None:
        self.writer.write_message(topic, self.schemas[message_type], message, ns)

    def write_static_transforms(self, ns: int) -> None:
        """/tf_static: base_link -> every sensor, stamped `ns` (the first frame's time)."""
        static = [
            _transform(EGO_FRAME, c.sensor, c.ego_from_sensor, ns)
            for c in self.calibration.values()
        ]
        self._write("/tf_static", "tf2_msgs/TFMessage", {"transforms": static}, ns)

    def write_frame(self, frame: Frame, predicted: tuple[Boxes, np.ndarray] | None) -> None:
        """The frame's pose, sweeps, images, boxes and `predicted` (boxes, scores), if any."""
        ns = frame.timestamp_ns
        pose = _transform(WORLD_FRAME, EGO_FRAME, frame.world_from_ego, ns)
        self._write("/tf", "tf2_msgs/TFMessage", {"transforms": [pose]}, ns)
        for name, scan in frame.lidar.items():
            self._write(f"/{name}/points", "sensor_msgs/PointCloud2", pointcloud2(scan, name), ns)
        for name, image in frame.camera.items():
            self._write_image(name, image, ns)
        if frame.boxes is not None:
            self._write(
                BOXES_TOPIC, "visualization_msgs/MarkerArray", marker_array(frame.boxes, ns), ns
            )
        if predicted is not None:
            boxes, scores = predicted
            self._write(
                PREDICTIONS_TOPIC,
                "visualization_msgs/MarkerArray",
                marker_array(boxes, ns, scores),
                ns,
            )

    def _write_image(self, name: str, image: CameraImage, ns: int) -> None:
        """A camera's CameraInfo and CompressedImage, stamped with the image's own time."""
        info = camera_info(self.calibration[name], image.timestamp_ns)
        self._write(f"/{name}/camera_info", "sensor_msgs/CameraInfo", info, ns)
        message = {
            "header": _header(image.timestamp_ns, name),
            "format": image.encoding,
            "data": image.data,
        }
        self._write(f"/{name}/image/compressed", "sensor_msgs/CompressedImage", message, ns)
