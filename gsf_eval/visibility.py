"""Per-camera visibility of ground-truth boxes, for the `--visible-in` region filter.

A visibility table has one row per box per sensor, keyed by log_id (string), frame_id (int64)
and track_id (string, the box's track in that frame), in either of two layouts:

- the dataset's `visibility` component (`gsf-data visibility`): sensor (string), kind
  ("camera" | "lidar"; only camera rows count here) and visible_fraction (float, NaN where
  undefined);
- a plain table: camera (string, a camera sensor name) and fraction (float).

The fraction is the visible share of the box in [0, 1]. A box is visible in a camera when its
fraction there is above the threshold; a box without a row for a camera, or with NaN, is not.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from gsf_data.store import arrow
from gsf_data.store.dataset import Dataset
from gsf_eval.box_table import ColumnKind, checked_table, float_column, locate_frames, row_key
from gsf_eval.errors import EvaluationError
from gsf_eval.ground_truth import GroundTruth

COMPONENT = "visibility"
KEY_COLUMNS: dict[str, ColumnKind] = {
    "log_id": "string",
    "frame_id": "integer",
    "track_id": "string",
}
COMPONENT_COLUMNS: dict[str, ColumnKind] = {
    "sensor": "string",
    "kind": "string",
    "visible_fraction": "number",
}
PLAIN_COLUMNS: dict[str, ColumnKind] = {"camera": "string", "fraction": "number"}


def read_visibility_table(path: Path | str) -> pa.Table:
    """A visibility table from a Parquet file or a directory of Parquet shards."""
    path = Path(path)
    if not path.exists():
        raise EvaluationError(f"{path}: not found; expected a visibility Parquet table")
    try:
        table = pq.read_table(path, page_checksum_verification=True)
    except (pa.ArrowException, OSError) as e:
        raise EvaluationError(f"{path}: cannot read Parquet ({e})") from None
    return camera_fractions(table, str(path))


def dataset_visibility(dataset: Dataset) -> tuple[pa.Table, str]:
    """The dataset's visibility component (its own or a parent's) and where it came from."""
    if COMPONENT not in dataset.components:
        raise EvaluationError(
            f"{dataset.root}: no {COMPONENT!r} component (nor in a parent); expected per-camera "
            "visibility from `gsf-data visibility`, or a visibility table given instead",
            field="visibility",
        )
    table = dataset.read_component(COMPONENT)
    where = f"{dataset.owner(COMPONENT).root}/{COMPONENT}"
    return camera_fractions(table, where), where


def camera_fractions(table: pa.Table, where: str) -> pa.Table:
    """The table's camera rows as columns log_id, frame_id, track_id, camera, fraction."""
    if "visible_fraction" in table.column_names or "sensor" in table.column_names:
        table = checked_table(table, where, {**KEY_COLUMNS, **COMPONENT_COLUMNS})
        table = table.filter(pc.equal(table.column("kind"), "camera"))
        camera, fraction = table.column("sensor"), table.column("visible_fraction")
    else:
        table = checked_table(table, where, {**KEY_COLUMNS, **PLAIN_COLUMNS})
        camera, fraction = table.column("camera"), table.column("fraction")
    return pa.table(
        {
            "log_id": table.column("log_id"),
            "frame_id": table.column("frame_id"),
            "track_id": table.column("track_id"),
            "camera": camera,
            "fraction": pc.cast(fraction, pa.float64()),
        }
    )


def visible_in_all(
    gt: GroundTruth,
    table: pa.Table,
    cameras: Sequence[str],
    min_fraction: float,
    where: str,
) -> np.ndarray:
    """(N,) bool: each ground-truth box has fraction > min_fraction in every camera named.

    table: as from `camera_fractions`. Rows for frames not evaluated are ignored.
    """
    if gt.track_id is None:
        raise EvaluationError(
            f"{gt.source}: no track_id column; expected it to join boxes to their visibility"
        )
    present = set(pc.unique(table.column("camera")).to_pylist())
    missing = [c for c in cameras if c not in present]
    if missing:
        raise EvaluationError(
            f"{where}: no rows for cameras {missing}; expected cameras among {sorted(present)}"
        )
    _refuse_uncovered_frames(gt, table, where)
    import pandas as pd  # its MultiIndex joins boxes to rows; only --visible-in needs it

    visible = np.ones(len(gt), dtype=bool)
    boxes = pd.MultiIndex.from_arrays([gt.boxes.frame, gt.track_id])
    for camera in cameras:
        rows = table.filter(pc.equal(table.column("camera"), camera))
        frames = locate_frames(rows, gt.frames, where, gt.source, strict=False)
        keep = frames >= 0
        rows = rows.filter(arrow.booleans(keep))
        frames = frames[keep]
        track = arrow.to_objects(rows.column("track_id"))
        keys = pd.MultiIndex.from_arrays([frames, track])
        repeated = keys.duplicated()
        if repeated.any():
            row = int(np.flatnonzero(repeated)[0])
            raise EvaluationError(
                f"{where}: box {track[row]!r} of frame {row_key(rows, row)} has more than one "
                f"row for camera {camera!r}; expected one row per box per camera"
            )
        fraction = float_column(rows, "fraction")
        at = keys.get_indexer(boxes)
        seen = at >= 0
        looked_up = np.full(len(gt), np.nan)
        looked_up[seen] = fraction[at[seen]]
        # NaN (undefined) compares False: such a box does not count as visible
        visible &= seen & (looked_up > min_fraction)
    return visible


def _refuse_uncovered_frames(gt: GroundTruth, table: pa.Table, where: str) -> None:
    """EvaluationError naming the evaluated frames with ground truth that `table` has no row
    for (any camera): their boxes would all count as invisible while the detections there
    still count, which scores a table covering only some logs as if the detector failed."""
    with_boxes = np.zeros(len(gt.frames), dtype=bool)
    with_boxes[gt.boxes.frame] = True
    covered = np.zeros(len(gt.frames), dtype=bool)
    frames = locate_frames(table, gt.frames, where, gt.source, strict=False)
    covered[frames[frames >= 0]] = True
    missing = np.flatnonzero(with_boxes & ~covered)
    if len(missing) == 0:
        return
    logs = sorted({str(gt.frames.logs[c]) for c in gt.frames.log_code[missing]})
    shown = ", ".join(repr(log) for log in logs[:5]) + (
        f" and {len(logs) - 5} more" if len(logs) > 5 else ""
    )
    raise EvaluationError(
        f"{where}: no rows for {len(missing)} of the {int(with_boxes.sum())} evaluated frames "
        f"with ground truth (first {gt.frames.key(int(missing[0]))}; logs {shown}); expected "
        f"the visibility of every evaluated frame of {gt.source} (a table covering every log "
        "evaluated, e.g. all shards of `gsf-data visibility`'s component)"
    )
