"""`gsf-data export-rerun`: one log as a Rerun recording (.rrd) to open in the Rerun viewer.

Entities, on the timelines `frame` (frame id) and `time` (the frame's timestamp):
`world/ego` (world_from_ego per frame), `world/ego/<lidar>` (its static extrinsics and the
sweep as Points3D in the sensor frame, coloured by height in the ego frame),
`world/ego/<camera>` (static extrinsics, a Pinhole with the intrinsics in OpenCV's axes, and
each image), `world/ego/boxes/<role>` (Boxes3D in the ego frame, one entity per role of
`gsf_data.render.styles`: ground truth green or grey where ignored, a run's detections orange,
or once the run is scored true and false positives, misses, ...; labelled with class and
track or score). rerun-sdk is an extra (`pip install gsf[rerun]`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.geometry.quaternion import yaw_quaternions
from gsf_data.geometry.se3 import transform_points
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.progress import progress_bar
from gsf_data.render.render_job import RunBoxes, frame_layers, run_boxes
from gsf_data.render.styles import STYLES, point_colours
from gsf_data.store.atomic import atomic_path
from gsf_data.store.dataset import Dataset
from gsf_data.store.frame import Frame
from gsf_data.store.frame_lookup import log_frame_indices

APPLICATION = "gsf"


def export_rerun(
    dataset: Path | str,
    out: Path | str,
    *,
    log_id: str | None = None,
    frames: tuple[int, int] | None = None,
    predictions: Path | str | None = None,
    progress: bool = True,
) -> int:
    """Write one log of `dataset` to the .rrd file `out` (atomically); the frame count."""
    try:
        import rerun as rr
    except ImportError:
        raise ConversionError(
            "export-rerun needs rerun-sdk; install gsf's extra (pip install 'gsf[rerun]')"
        ) from None
    from gsf_data.convert.export_mcap import export_log

    ds = Dataset.open(dataset)
    check_outside_inputs(out, [*dataset_inputs(ds), ("run directory", predictions)])
    log = export_log(ds, dataset, log_id)
    indices = log_frame_indices(ds, log, frames)
    if not indices:
        raise ConversionError(f"{dataset}: log {log!r} has no frames in {frames}", field="frames")
    run = run_boxes(Path(predictions)) if predictions is not None else None
    if run is not None and predictions is not None:
        run.check_covers(log, Path(predictions) / "predictions.parquet")
    with atomic_path(Path(out)) as tmp:
        recording = rr.RecordingStream(APPLICATION, recording_id=f"{Path(dataset).name}/{log}")
        recording.save(tmp)
        for count, index in enumerate(
            progress_bar(indices, desc="export frames", unit="frame", enabled=progress)
        ):
            frame = ds.frame(index)
            if count == 0:
                _static(recording, frame, rr)
            _log_frame(recording, frame, run, rr)
        recording.disconnect()
    return len(indices)


def _static(recording: Any, frame: Frame, rr: Any) -> None:
    """Each sensor's extrinsics, and each camera's intrinsics, once."""
    recording.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, calibration in frame.calibration.items():
        pose = calibration.ego_from_sensor
        recording.log(
            f"world/ego/{name}",
            rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
            static=True,
        )
        if calibration.kind == "camera" and calibration.K is not None:
            recording.log(
                f"world/ego/{name}",
                rr.Pinhole(
                    image_from_camera=calibration.K,
                    resolution=[calibration.width, calibration.height],
                    camera_xyz=rr.ViewCoordinates.RDF,  # OpenCV's axes
                ),
                static=True,
            )


def _log_frame(recording: Any, frame: Frame, run: RunBoxes | None, rr: Any) -> None:
    recording.set_time("frame", sequence=frame.frame_id)
    recording.set_time("time", timestamp=np.datetime64(frame.timestamp_ns, "ns"))
    pose = frame.world_from_ego
    recording.log("world/ego", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
    for name, scan in frame.lidar.items():
        xyz = scan.xyz.astype(np.float64)
        height = transform_points(frame.calibration[name].ego_from_sensor, xyz)[:, 2]
        colours = point_colours(height, -0.5, 3.0)
        recording.log(f"world/ego/{name}", rr.Points3D(xyz, colors=colours, radii=0.03))
    for name, image in frame.camera.items():
        media = "image/png" if image.encoding == "png" else "image/jpeg"
        recording.log(f"world/ego/{name}", rr.EncodedImage(contents=image.data, media_type=media))
    for layer in frame_layers(frame, run):
        boxes = layer.boxes
        if len(boxes) == 0:
            continue
        recording.log(
            f"world/ego/boxes/{layer.role}",
            rr.Boxes3D(
                centers=boxes.centres,
                half_sizes=boxes.dims / 2,
                quaternions=yaw_quaternions(boxes.yaw),
                labels=layer.labels,
                colors=STYLES[layer.role].rgb,
            ),
        )
