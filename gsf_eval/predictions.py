"""Detections to score: `predictions.parquet` of a run directory (docs/format.md, run dir).

One row per detection: log_id, frame_id, category, x, y, z, length, width, height, yaw (box
in the ego frame, metres and radians) and score (higher is more confident). Every frame named
must be one of the ground truth's: a detection for a frame that is not evaluated is an error,
not a silent drop, since it usually means the wrong split or dataset.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from gsf_eval.box_table import (
    GEOMETRY_COLUMNS,
    BoxArrays,
    ColumnKind,
    boxes_from_table,
    checked_table,
    float_column,
    locate_frames,
    row_key,
)
from gsf_eval.errors import EvaluationError
from gsf_eval.frame_index import FrameIndex
from gsf_eval.parquet_input import read_parquet

REQUIRED_COLUMNS: dict[str, ColumnKind] = {
    "log_id": "string",
    "frame_id": "integer",
    "category": "string",
    **{name: "number" for name in GEOMETRY_COLUMNS},
    "score": "number",
}


@dataclass(frozen=True, eq=False)
class Predictions:
    """N detections: boxes (ego frame) and score (N,) float64, in the file's row order."""

    boxes: BoxArrays
    score: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.boxes)


def load_predictions(path: Path | str, frames: FrameIndex, against: str) -> Predictions:
    """Read and check a predictions Parquet against the frames of the ground truth `against`."""
    path = Path(path)
    if not path.is_file():
        problem = "is a directory" if path.is_dir() else "not found"
        raise EvaluationError(
            f"{path}: {problem}; expected the run's detections, a Parquet file (columns "
            f"{list(REQUIRED_COLUMNS)})"
        )
    table = read_parquet(path)
    return predictions_from_table(table, frames, str(path), against)


def predictions_from_table(
    table: pa.Table, frames: FrameIndex, where: str, against: str
) -> Predictions:
    """Detections from an Arrow table with the predictions columns (extra columns are ignored).

    where: the file, for messages; against: the ground truth's description.
    """
    table = checked_table(table, where, REQUIRED_COLUMNS)
    score = float_column(table, "score")
    bad = ~np.isfinite(score)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise EvaluationError(
            f"{where}: column 'score' is {score[row]} at row {row} (frame "
            f"{row_key(table, row)}); expected a finite confidence for every detection"
        )
    positions = locate_frames(table, frames, where, against, strict=True)
    return Predictions(boxes=boxes_from_table(table, positions, where), score=score, source=where)
