"""`gsf-data visibility`: each box's visibility in a dataset, written as a derived dataset.

The output's parent is the input (itself possibly derived, e.g. an LD child); it holds only
"visibility" (one row per (box, sensor): the chosen LiDAR and every camera) and "boxes" (the
input's boxes with `visibility` and `valid` set; every other column as it was). A box's
`visibility` is its largest camera fraction (the camera that sees the most of it; fractions
of cameras with overlapping views are not added, since they see the same surface), or its
LiDAR fraction in a dataset without cameras; `valid` = visibility >= threshold, replacing
the input's flag so a rerun with another threshold can both raise and lower it.

Shards are written one by one and committed; a rerun skips committed shards, so an
interrupted job resumes. The settings are claimed (`jobs.writing_job`: recorded while the job
runs and in the manifest's provenance afterwards): rerunning with other settings is an error
rather than a mix.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gsf_data.errors import DatasetError
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.jobs.shard_jobs import Executor
from gsf_data.jobs.writing_job import OutputClaim, OutputDescription, run_writing_job
from gsf_data.store import component as comp
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import Manifest
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import write_shard
from gsf_data.store.tables import visibility_table
from gsf_data.store.visibility import Visibility
from gsf_data.visibility.defaults import DEFAULT_SUFFIX, DEFAULT_THRESHOLD
from gsf_data.visibility.visible_fraction import VisibilityConfig, box_visibility, frame_visibility

COMMAND = "gsf-data visibility"


def default_output(dataset: Path | str) -> Path:
    """Where the job writes without --out: a sibling directory named DATASET + "_vis"."""
    root = Path(dataset).absolute()
    return root.parent / f"{root.name}{DEFAULT_SUFFIX}"


def choose_lidar(ds: Dataset, name: str | None) -> str:
    """The LiDAR to judge visibility with: `name`, or the dataset's only LiDAR."""
    available = list(ds.lidar_sensors)
    if name is not None:
        if name not in available:
            raise DatasetError(
                f"{ds.root}: no LiDAR {name!r}; available LiDARs: {available or 'none'}"
            )
        return name
    if len(available) == 1:
        return available[0]
    if not available:
        raise DatasetError(f"{ds.root}: no LiDAR component; visibility needs a LiDAR scan")
    raise DatasetError(
        f"{ds.root} has several LiDARs {available}; expected the one to judge with",
        field="lidar",
    )


def run_visibility(
    dataset: Path | str,
    out: Path | str | None = None,
    *,
    lidar: str | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    config: VisibilityConfig | None = None,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
) -> Manifest:
    """Compute visibility for every box of `dataset` and write the derived dataset `out`
    (default `default_output(dataset)`); returns its manifest. Shards run as jobs of
    `executor` (default: `workers` local processes).

    A finished output with the same settings is left as it is (nothing to do); committed
    shards of an interrupted run are kept. DatasetError for a dataset without boxes or
    without the LiDAR, for a log lacking a sensor's calibration, or for an output that holds
    something else.
    """
    if not 0.0 <= threshold <= 1.0:
        raise DatasetError(f"expected a value in [0, 1], got {threshold}", field="threshold")
    config = config or VisibilityConfig()
    ds = Dataset.open(dataset)
    lidar = choose_lidar(ds, lidar)
    if comp.BOXES not in ds.components:
        raise DatasetError(f"{ds.root}: no 'boxes' component; there is nothing to judge")
    root = Path(out).absolute() if out is not None else default_output(ds.root)
    check_outside_inputs(root, dataset_inputs(ds))
    spec = {
        "lidar": lidar,
        "threshold": float(threshold),
        "cameras": list(ds.camera_sensors),
        "config": dataclasses.asdict(config),
    }
    return run_writing_job(
        root,
        OutputClaim(COMMAND, spec, parent=ds.root),
        ds.shard_names,
        partial(
            visibility_shard, ds.root, root, lidar, tuple(ds.camera_sensors), threshold, config
        ),
        lambda _: OutputDescription(provenance={"input": str(ds.root)}),
        executor=executor,
        workers=workers,
        desc="visibility",
        names=lambda k: f"shard {ds.shard_names[k]} of {ds.root}",
        progress=progress,
    )


def visibility_shard(
    source: Path,
    root: Path,
    lidar: str,
    cameras: tuple[str, ...],
    threshold: float,
    config: VisibilityConfig,
    shard: int,
) -> None:
    """Compute and commit shard `shard` of the visibility dataset at `root` (one job)."""
    ds = Dataset.open(source)
    start = int(sum(s.rows for s in ds.manifest.shards[:shard]))
    frames = range(start, start + int(ds.manifest.shards[shard].rows))
    tables = _shard_tables(ds, shard, frames, lidar, cameras, threshold, config)
    write_shard(root, ds.shard_names[shard], tables)


def _shard_tables(
    ds: Dataset,
    shard: int,
    frames: range,
    lidar: str,
    cameras: Sequence[str],
    threshold: float,
    config: VisibilityConfig,
) -> dict[str, pa.Table]:
    """The shard's "boxes" (visibility and valid set) and "visibility" tables."""
    components = [f"lidar/{lidar}", comp.BOXES]
    runs: list[tuple[str, list[int], list[Visibility]]] = []
    values, flags, track_ids = [], [], []
    for index in frames:
        frame = ds.frame(index, components)
        boxes = frame.boxes if frame.boxes is not None else Boxes.empty()
        if len(boxes):
            calibration = _calibrations(ds, frame.log_id, frame.calibration, lidar, cameras)
            visibility = frame_visibility(
                frame.lidar[lidar], calibration[0], calibration[1:], boxes, config
            )
            value, valid = box_visibility(visibility, boxes, threshold, cameras, lidar)
        else:
            visibility = Visibility.empty()
            value, valid = np.zeros(0, np.float32), np.zeros(0, bool)
        if not runs or runs[-1][0] != frame.log_id:
            runs.append((frame.log_id, [], []))
        runs[-1][1].append(frame.frame_id)
        runs[-1][2].append(visibility)
        values.append(value)
        flags.append(valid)
        track_ids.append(boxes.track_id)

    boxes_table = _boxes_file(ds, shard)
    ordered = np.concatenate(track_ids) if track_ids else np.zeros(0, object)
    stored = np.asarray(boxes_table.column("track_id").to_numpy(zero_copy_only=False), object)
    if len(stored) != len(ordered) or not np.array_equal(stored, ordered):
        raise DatasetError(
            f"{ds.owner(comp.BOXES).root}: boxes of shard {ds.shard_names[shard]!r} differ "
            "from those read frame by frame; expected boxes grouped by frame in frame order"
        )
    value = np.concatenate(values) if values else np.zeros(0, np.float32)
    valid = np.concatenate(flags) if flags else np.zeros(0, bool)
    boxes_table = boxes_table.set_column(
        boxes_table.schema.get_field_index("visibility"),
        boxes_table.schema.field("visibility"),
        pa.array(value, pa.float32(), mask=np.isnan(value)),
    ).set_column(
        boxes_table.schema.get_field_index("valid"),
        boxes_table.schema.field("valid"),
        pa.array(valid, pa.bool_()),
    )
    visibility_rows = pa.concat_tables(
        [visibility_table(log, ids, parts) for log, ids, parts in runs]
        or [visibility_table("", [], [])]
    )
    return {comp.BOXES: boxes_table, comp.VISIBILITY: visibility_rows}


def _calibrations(
    ds: Dataset,
    log_id: str,
    calibration: dict[str, SensorCalibration],
    lidar: str,
    cameras: Sequence[str],
) -> list[SensorCalibration]:
    """[the LiDAR's, then each camera's] calibration of the log; DatasetError if one is
    missing."""
    missing = [name for name in (lidar, *cameras) if name not in calibration]
    if missing:
        raise DatasetError(
            f"{ds.root}: log {log_id!r} has no calibration for {missing}; expected a "
            "calibration row for every sensor of every log (run gsf-data validate)"
        )
    return [calibration[name] for name in (lidar, *cameras)]


def _boxes_file(ds: Dataset, shard: int) -> pa.Table:
    """The boxes of one shard as stored (the dataset, or the parent owning them)."""
    owner = ds.owner(comp.BOXES)
    path = owner.root / owner.manifest.components[comp.BOXES][shard].path
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(
            f"{path}: cannot read Parquet ({e}); expected a complete boxes file"
        ) from None
