"""What every export reads: a run's detections with the frames they belong to.

The frames come from the run's dataset (or one given): their poses, timestamps and the
source's own names for them (`frames.source_id`: a nuScenes sample token, a KITTI frame
name), so that an export of a converted log names the original samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsf_data.store.dataset import Dataset
from gsf_eval.box_table import locate_frames
from gsf_eval.errors import EvaluationError
from gsf_eval.ground_truth import GroundTruth, load_ground_truth
from gsf_eval.predictions import Predictions, load_predictions
from gsf_eval.run_dir import read_run


@dataclass(frozen=True, eq=False)
class ExportInputs:
    """A run's detections and their frames.

    truth: the frames of the split (with world_from_ego) and the dataset; pred: the
    detections, ego frame; timestamp_ns: (F,) int64 per frame; source_id: (F,) object str
    or None per frame; name: the run's name.
    """

    truth: GroundTruth
    pred: Predictions
    timestamp_ns: np.ndarray
    source_id: np.ndarray
    name: str

    @property
    def dataset(self) -> Dataset:
        assert self.truth.dataset is not None
        return self.truth.dataset

    def frame_names(self) -> list[str]:
        """Each frame's source name, or "<log_id>_<frame_id:06d>" where the source had none."""
        frames = self.truth.frames
        return [
            str(self.source_id[i]) if self.source_id[i] is not None else _own_name(frames.key(i))
            for i in range(len(frames))
        ]


def _own_name(key: tuple[str, int]) -> str:
    return f"{key[0]}_{key[1]:06d}"


def export_inputs(
    run_dir: Path | str, *, dataset: Path | str | None = None, split: str | None = None
) -> ExportInputs:
    """The detections of RUN_DIR/predictions.parquet against the frames of the run's dataset
    (or `dataset`), split run.json's (or `split`)."""
    run = read_run(run_dir)
    source = dataset if dataset is not None else run.dataset
    if source is None or not Path(source).is_dir():
        raise EvaluationError(
            f"{run.path / 'run.json'}: no dataset directory to export against (got {source}); "
            "expected run.json to name the gsf dataset, or one given",
            field="dataset",
        )
    use_split = split if split is not None else run.split
    truth = load_ground_truth(
        source, use_split, with_camera_columns=False, with_protocol_columns=True
    )
    pred = load_predictions(run.predictions, truth.frames, truth.source)
    assert truth.dataset is not None
    table = truth.dataset.read_component(
        "frames", columns=["log_id", "frame_id", "timestamp_ns", "source_id"]
    )
    at = locate_frames(table, truth.frames, f"{source}/frames", str(source), strict=False)
    hit = at >= 0
    stamps = np.zeros(len(truth.frames), dtype=np.int64)
    stamps[at[hit]] = table.column("timestamp_ns").to_numpy()[hit]
    names = np.full(len(truth.frames), None, dtype=object)
    names[at[hit]] = np.asarray(table.column("source_id").to_pylist(), dtype=object)[hit]
    return ExportInputs(truth, pred, stamps, names, run.name)
