"""Conversion under parallel workers and export with predictions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from real_data import real_file

from gsf_data.convert.convert_job import convert
from gsf_data.convert.export_mcap import PREDICTIONS_TOPIC, export_mcap
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import Manifest

SICK = ("mcap/sick_rms_lms_ros2.mcap", "ros1/sick_rms_lms_pointcloud2.bag")


def hashes(root: Path) -> dict[str, str]:
    return {f.path: f.sha256 for f in Manifest.load(root).files()}


def test_two_workers_write_the_same_bytes_as_one(tmp_path: Path) -> None:
    inputs = [real_file(p) for p in SICK]
    one = convert(plan_inputs(inputs, None, None), tmp_path / "one", workers=1, progress=False)
    two = convert(plan_inputs(inputs, None, None), tmp_path / "two", workers=2, progress=False)
    assert one.manifest is not None and two.manifest is not None
    assert one.manifest.num_frames == two.manifest.num_frames > 0
    assert hashes(tmp_path / "one") == hashes(tmp_path / "two")


def test_export_writes_predictions_as_markers(tmp_path: Path) -> None:
    data = tmp_path / "synth"
    synthesize(data, SynthSpec(logs=1, frames=2, rig="none", seed=3), progress=False)
    ds = Dataset.open(data)
    frame = ds.frame(1, ["boxes"])
    # a run directory whose detections are the frame's first three ground-truth boxes
    keep = slice(0, 3)
    boxes = frame.boxes
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(
        pa.table(
            {
                "log_id": [frame.log_id] * 3,
                "frame_id": [frame.frame_id] * 3,
                "category": list(boxes.category[keep]),
                "x": boxes.x[keep],
                "y": boxes.y[keep],
                "z": boxes.z[keep],
                "length": boxes.length[keep],
                "width": boxes.width[keep],
                "height": boxes.height[keep],
                "yaw": boxes.yaw[keep],
                "score": [0.9, 0.8, 0.7],
            }
        ),
        run / "predictions.parquet",
    )
    out = tmp_path / "log.mcap"
    assert export_mcap(data, out, predictions=run, progress=False) == 2
    with out.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        markers = [
            message.markers
            for _, _, _, message in reader.iter_decoded_messages(topics=[PREDICTIONS_TOPIC])
        ]
    cubes = [m for frame_markers in markers for m in frame_markers if m.type == 1]
    assert len(cubes) == 3
    centres = sorted((round(c.pose.position.x, 3), round(c.pose.position.y, 3)) for c in cubes)
    expected = sorted(zip(np.round(boxes.x[keep], 3), np.round(boxes.y[keep], 3), strict=True))
    assert centres == [tuple(map(float, e)) for e in expected]
