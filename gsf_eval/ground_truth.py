"""Ground truth: the boxes of the evaluated frames, from a gsf dataset or a bare boxes Parquet.

A dataset gives every frame of the asked-for split (frames without boxes included, so a
detection there is a false positive, not an error) and the camera calibration and visibility
that region filters and camera depth need. A bare Parquet has the boxes component's columns
(docs/format.md), `valid` optional (all valid without it); its frames are those it has rows
for.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from gsf_data.store import arrow
from gsf_data.store.dataset import Dataset
from gsf_data.store.tables import poses as pose_matrices
from gsf_eval.box_table import (
    BEV_COLUMNS,
    GEOMETRY_COLUMNS,
    BoxArrays,
    ColumnKind,
    boxes_from_table,
    checked_table,
    locate_frames,
)
from gsf_eval.errors import EvaluationError
from gsf_eval.frame_index import FrameIndex
from gsf_eval.parquet_input import read_parquet

REQUIRED_COLUMNS: dict[str, ColumnKind] = {
    "log_id": "string",
    "frame_id": "integer",
    "category": "string",
    **{name: "number" for name in GEOMETRY_COLUMNS},
}
OPTIONAL_COLUMNS: dict[str, ColumnKind] = {
    "valid": "bool",
    "track_id": "string",
    "num_lidar_points": "integer",
}
# what the benchmark protocols (gsf_eval/protocols) read besides the BEV columns
PROTOCOL_COLUMNS = ("z", "height", "num_lidar_points")


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Ground-truth boxes of the evaluated frames.

    frames: every evaluated frame; boxes: (N,) boxes, ego frame; valid: (N,) bool, False for
    an ignored box (never a false negative; a detection matching it is dropped); track_id:
    (N,) object str, or None where the source has none; source: where it came from, for
    messages; dataset: the dataset it was read from (calibration, visibility), None for a
    bare table. num_points: (N,) int64 LiDAR points inside each box (`num_lidar_points`), None
    where not read or absent; world_from_ego: (F, 4, 4) float64 pose of every frame, None
    where not read or for a bare table (the benchmark protocols read both).
    """

    frames: FrameIndex
    boxes: BoxArrays
    valid: np.ndarray
    track_id: np.ndarray | None
    source: str
    dataset: Dataset | None = None
    num_points: np.ndarray | None = None
    world_from_ego: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.boxes)


def load_ground_truth(
    path: Path | str,
    split: str | None = None,
    *,
    with_camera_columns: bool = True,
    with_protocol_columns: bool = False,
) -> GroundTruth:
    """Ground truth from a dataset directory (frames of `split`, all for None) or a Parquet file.

    A bare Parquet file has no splits; `split` is then ignored here (`evaluate_run` refuses a
    split asked for explicitly, and scores only the frames its predictions cover). Exact
    duplicate rows of a bare table are refused. with_camera_columns=False
    skips a dataset's z and track_id columns, which only camera filters and camera depth
    need (reading a column of a large dataset costs about as much as matching it);
    with_protocol_columns=True reads what the nuScenes and Waymo protocols need besides: z,
    height, num_lidar_points and each frame's world_from_ego.
    """
    path = Path(path)
    if path.is_dir():
        return _from_dataset(Dataset.open(path), split, with_camera_columns, with_protocol_columns)
    if not path.exists():
        raise EvaluationError(
            f"{path}: not found; expected a gsf dataset directory or a boxes Parquet file"
        )
    table = read_parquet(path, "a boxes Parquet file (or a dataset)")
    return ground_truth_from_table(table, str(path))


def ground_truth_from_table(table: pa.Table, where: str) -> GroundTruth:
    """Ground truth from a bare boxes table: its frames are the ones it has rows for.

    A row repeated exactly (in every column read) is refused: it would count one object twice
    (usually a table concatenated with itself, or shards read twice).
    """
    table = checked_table(table, where, REQUIRED_COLUMNS)
    table = _checked_optional(table, where)
    _refuse_duplicate_rows(table, where)
    frames = _distinct_frames(table, where)
    positions = locate_frames(table, frames, where, where, strict=True)
    return _with_boxes(table, frames, positions, where, source=where, dataset=None)


def _from_dataset(
    ds: Dataset, split: str | None, with_camera_columns: bool, with_protocol_columns: bool
) -> GroundTruth:
    # the reader's cached frame keys: the frames shards are read once, for its checks and ours
    keys = [ds.shard_frame_keys(shard) for shard in range(len(ds.shard_names))]
    log_id = arrow.strings(np.concatenate([k.log_id for k in keys]))
    frame_id = np.concatenate([k.frame_id for k in keys])
    frames = FrameIndex.of(log_id, frame_id, f"{ds.root}/frames")
    columns = ["log_id", "frame_id", "category", *BEV_COLUMNS, "valid"]
    if with_camera_columns:
        columns += ["z", "track_id"]
    if with_protocol_columns:
        columns += [c for c in PROTOCOL_COLUMNS if c not in columns]
    table = ds.read_component("boxes", columns=columns)
    positions = locate_frames(table, frames, f"{ds.root}/boxes", str(ds.root), strict=True)
    source = str(ds.root)
    poses = _poses(ds) if with_protocol_columns else None
    if split is not None:
        # ds.frame_indices raises, naming the splits there are, for an unknown split
        evaluated = np.zeros(len(frames), dtype=bool)
        evaluated[ds.frame_indices(split)] = True
        renumber = np.cumsum(evaluated) - 1
        keep = evaluated[positions]
        table = table.filter(arrow.booleans(keep))
        positions = renumber[positions[keep]]
        frames = frames.take(np.flatnonzero(evaluated))
        poses = None if poses is None else poses[evaluated]
        source = f"{ds.root} (split {split!r})"
    truth = _with_boxes(table, frames, positions, f"{ds.root}/boxes", source=source, dataset=ds)
    return truth if poses is None else dataclasses.replace(truth, world_from_ego=poses)


def _poses(ds: Dataset) -> np.ndarray:
    """(F, 4, 4) world_from_ego of every frame, in the frames component's order (that of the
    reader's frame keys: the key columns need no second read)."""
    column = ds.read_component("frames", columns=["world_from_ego"]).column(0)
    return pose_matrices(column)


def _with_boxes(
    table: pa.Table,
    frames: FrameIndex,
    positions: np.ndarray,
    where: str,
    *,
    source: str,
    dataset: Dataset | None,
) -> GroundTruth:
    boxes = boxes_from_table(table, positions, where)
    valid = (
        arrow.to_booleans(table.column("valid"))
        if "valid" in table.column_names
        else np.ones(len(boxes), dtype=bool)
    )
    track_id = (
        arrow.to_objects(table.column("track_id")) if "track_id" in table.column_names else None
    )
    num_points = (
        arrow.to_numpy(table.column("num_lidar_points")).astype(np.int64)
        if "num_lidar_points" in table.column_names
        else None
    )
    return GroundTruth(
        frames=frames,
        boxes=boxes,
        valid=valid,
        track_id=track_id,
        source=source,
        dataset=dataset,
        num_points=num_points,
    )


def _checked_optional(table: pa.Table, where: str) -> pa.Table:
    present = {k: v for k, v in OPTIONAL_COLUMNS.items() if k in table.column_names}
    return checked_table(table, where, present) if present else table


def _distinct_frames(table: pa.Table, where: str) -> FrameIndex:
    keys = table.select(["log_id", "frame_id"]).group_by(["log_id", "frame_id"]).aggregate([])
    return FrameIndex.of(keys.column("log_id"), arrow.to_numpy(keys.column("frame_id")), where)


def in_frames(gt: GroundTruth, frames: np.ndarray) -> GroundTruth:
    """`gt` cut to the frames at (K,) increasing positions `frames`: their boxes, renumbered."""
    keep = np.zeros(len(gt.frames), dtype=bool)
    keep[frames] = True
    renumber = np.cumsum(keep) - 1
    rows = keep[gt.boxes.frame]
    boxes = gt.boxes.take(rows)
    return dataclasses.replace(
        gt,
        frames=gt.frames.take(np.flatnonzero(keep)),
        boxes=dataclasses.replace(boxes, frame=renumber[boxes.frame]),
        valid=gt.valid[rows],
        track_id=None if gt.track_id is None else gt.track_id[rows],
        num_points=None if gt.num_points is None else gt.num_points[rows],
        world_from_ego=None if gt.world_from_ego is None else gt.world_from_ego[keep],
    )


def _refuse_duplicate_rows(table: pa.Table, where: str) -> None:
    """EvaluationError naming the first box whose row repeats another in every column read."""
    columns = [c for c in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if c in table.column_names]
    if table.num_rows < 2:
        return
    counts = table.select(columns).group_by(columns).aggregate([("log_id", "count")])
    repeated = counts.filter(pc.greater(counts.column("log_id_count"), 1))
    if repeated.num_rows == 0:
        return
    first = repeated.slice(0, 1).to_pylist()[0]
    track = f"track {first['track_id']!r}" if "track_id" in first else "no track_id column"
    extra = int(pc.sum(repeated.column("log_id_count")).as_py()) - repeated.num_rows
    raise EvaluationError(
        f"{where}: {extra} duplicate rows (rows that repeat another row exactly), e.g. frame "
        f"({first['log_id']!r}, {first['frame_id']}), {track}, {first['category']} at "
        f"x={first['x']:g}, y={first['y']:g} (appearing {first['log_id_count']} times); "
        "expected each box once (was the table concatenated twice?)"
    )
