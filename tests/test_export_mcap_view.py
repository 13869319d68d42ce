"""What a Foxglove or RViz user sees in `gsf-data export-mcap`: truth and prediction apart,
scores readable, /tf_static latched for `ros2 bag play`; read back with the mcap reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from gsf_data.convert.export_mcap import (
    BOXES_TOPIC,
    GROUND_TRUTH_RGB,
    IGNORED_RGB,
    PREDICTION_RGB,
    PREDICTIONS_TOPIC,
    export_mcap,
    marker_array,
)
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset


def exported(tmp_path: Path) -> tuple[Path, Dataset]:
    data = tmp_path / "synth"
    synthesize(data, SynthSpec(logs=1, frames=1, rig="none", seed=5), progress=False)
    ds = Dataset.open(data)
    boxes = ds.frame(0, ["boxes"]).boxes
    assert boxes is not None and len(boxes) >= 2
    run = tmp_path / "run"
    run.mkdir()
    columns = {
        n: getattr(boxes, n)[:2] for n in ("x", "y", "z", "length", "width", "height", "yaw")
    }
    pq.write_table(
        pa.table(
            {
                "log_id": [ds.log_ids[0]] * 2,
                "frame_id": [0, 0],
                "category": list(boxes.category[:2]),
                **columns,
                "score": [0.875, 0.25],
            }
        ),
        run / "predictions.parquet",
    )
    out = tmp_path / "log.mcap"
    export_mcap(data, out, predictions=run, progress=False)
    return out, ds


def markers(path: Path, topic: str) -> list:
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [m for *_, msg in reader.iter_decoded_messages(topics=[topic]) for m in msg.markers]


def rgb(marker) -> tuple[float, float, float]:
    return (marker.color.r, marker.color.g, marker.color.b)


def test_predictions_coloured_apart_with_class_and_score(tmp_path: Path) -> None:
    out, ds = exported(tmp_path)
    boxes = ds.frame(0, ["boxes"]).boxes
    truth = markers(out, BOXES_TOPIC)
    cubes = [m for m in truth if m.type == 1]
    assert len(cubes) == len(boxes)
    expected = [GROUND_TRUTH_RGB if v else IGNORED_RGB for v in boxes.valid]
    np.testing.assert_allclose([rgb(c) for c in cubes], expected, atol=1e-6)
    labels = [m for m in truth if m.type == 9]
    assert [m.text for m in labels] == [
        f"{c} {t}" for c, t in zip(boxes.category, boxes.track_id, strict=True)
    ]
    predicted = markers(out, PREDICTIONS_TOPIC)
    cubes = [m for m in predicted if m.type == 1]
    assert all(np.allclose(rgb(c), PREDICTION_RGB) for c in cubes)
    assert not np.allclose(PREDICTION_RGB, GROUND_TRUTH_RGB)
    texts = [m.text for m in predicted if m.type == 9]
    assert texts == [f"{boxes.category[0]} 0.88", f"{boxes.category[1]} 0.25"]
    # each label floats above its box
    label, cube = next(m for m in predicted if m.type == 9), cubes[0]
    assert label.pose.position.z > cube.pose.position.z + cube.scale.z / 2


def test_ignored_ground_truth_is_grey() -> None:
    boxes = Boxes.create(
        np.array(["a", "b"], dtype=object),
        np.array(["car", "car"], dtype=object),
        np.zeros((2, 3)),
        np.ones((2, 3)),
        np.zeros(2),
        valid=[True, False],
    )
    cubes = [m for m in marker_array(boxes, 0)["markers"] if m.get("type") == 1]
    assert [tuple(c["color"][k] for k in "rgb") for c in cubes] == [GROUND_TRUTH_RGB, IGNORED_RGB]


def test_tf_static_is_latched(tmp_path: Path) -> None:
    out, _ = exported(tmp_path)
    with out.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    qos = channels["/tf_static"].metadata["offered_qos_profiles"]
    assert "durability: 1" in qos and "reliability: 1" in qos and "depth: 1" in qos
    assert "offered_qos_profiles" not in channels["/tf"].metadata
