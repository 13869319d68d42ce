"""`gsf-data export-rerun`: a Rerun recording of one log, read back with Rerun's own reader."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset

COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


def read_rrd(path: Path) -> dict[str, list]:
    """{entity path: [record batch, ...]} of a recording."""
    import rerun.chunk

    out: dict[str, list] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for chunk in rerun.chunk.RrdReader(path).stream():
            out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches: list, name: str) -> list:
    return [v for b in batches if name in b.schema.names for v in b.column(name).to_pylist()]


def test_points_boxes_images_and_predictions_on_one_timeline(tmp_path: Path) -> None:
    data = tmp_path / "synth"
    spec = SynthSpec(logs=1, frames=2, rig="panoramic", image_width=64, image_height=36)
    synthesize(data, spec, progress=False)
    ds = Dataset.open(data)
    boxes = ds.read_component("boxes").select(COLUMNS).to_pandas()
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(
        pa.Table.from_pandas(boxes.assign(score=0.75), preserve_index=False),
        run / "predictions.parquet",
    )
    (run / "run.json").write_text(json.dumps({"dataset": str(data)}))
    out = tmp_path / "log.rrd"
    result = CliRunner().invoke(
        main, ["export-rerun", str(data), "--out", str(out), "--predictions", str(run)]
    )
    assert result.exit_code == 0, result.output
    entities = read_rrd(out)
    frame = ds.frame(0)
    lidar = next(iter(frame.lidar))
    points = entities[f"/world/ego/{lidar}"]
    assert sorted(column(points, "frame")) == [0, 1]
    first = next(b for b in points if "Points3D:positions" in b.schema.names)
    assert len(first.column("Points3D:positions")[0]) == len(frame.lidar[lidar])
    for camera in frame.camera:
        names = {n for b in entities[f"/world/ego/{camera}"] for n in b.schema.names}
        assert {
            "EncodedImage:blob",
            "Pinhole:image_from_camera",
            "Transform3D:translation",
        } <= names
    truth = column(entities["/world/ego/boxes/ground_truth"], "Boxes3D:labels")
    assert len(truth[0]) == int((frame.boxes.valid).sum())
    predicted = column(entities["/world/ego/boxes/prediction"], "Boxes3D:labels")
    assert all(label.endswith(" 0.75") for label in predicted[0])
    poses = column(entities["/world/ego"], "Transform3D:translation")
    np.testing.assert_allclose(poses[0][0], frame.world_from_ego[:3, 3], atol=1e-5)
