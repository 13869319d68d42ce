"""All component tables of a batch of frames: the usual way to turn frames into a shard."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import pyarrow as pa

from gsf_data.store.boxes import Boxes
from gsf_data.store.frame import Frame
from gsf_data.store.tables import (
    boxes_table,
    camera_table,
    frames_table,
    lidar_table,
    visibility_table,
)
from gsf_data.store.visibility import Visibility


def _lidar_run(sensor: str, log_id: str, frame_ids: list[int], run: list[Frame]) -> pa.Table:
    """The "lidar/<sensor>" table of a run of one log's frames."""
    return lidar_table(log_id, frame_ids, [f.lidar[sensor] for f in run])


def _camera_run(sensor: str, log_id: str, frame_ids: list[int], run: list[Frame]) -> pa.Table:
    """The "camera/<sensor>" table of a run of one log's frames."""
    return camera_table(log_id, frame_ids, [f.camera[sensor] for f in run])


def frame_tables(frames: Sequence[Frame]) -> dict[str, pa.Table]:
    """Every per-frame component, "boxes" and "visibility" of `frames`, keyed by component name.

    Frames of several logs may be mixed; rows keep the order of `frames`. Every frame must
    have the same LiDAR and camera sensors. "boxes" ("visibility") is included when any frame
    has boxes (visibility); a frame whose boxes (visibility) are None contributes none.
    Calibration is not included: build it with `calibration_table` once per log.
    """
    if not frames:
        raise ValueError("frame_tables: no frames")
    lidar_names, camera_names = sorted(frames[0].lidar), sorted(frames[0].camera)
    for f in frames:
        if sorted(f.lidar) != lidar_names or sorted(f.camera) != camera_names:
            raise ValueError(
                f"frame_tables: frame ({f.log_id!r}, {f.frame_id}) has lidar {sorted(f.lidar)} "
                f"and camera {sorted(f.camera)}; expected {lidar_names} and {camera_names} as "
                "in the first frame"
            )
    # consecutive runs of one log, so each builder gets a single log_id
    runs: list[list[Frame]] = []
    for f in frames:
        if runs and runs[-1][0].log_id == f.log_id:
            runs[-1].append(f)
        else:
            runs.append([f])

    def per_run(build: Callable[[str, list[int], list[Frame]], pa.Table]) -> pa.Table:
        return pa.concat_tables(
            [build(run[0].log_id, [f.frame_id for f in run], run) for run in runs]
        )

    tables = {
        "frames": per_run(
            lambda log, ids, run: frames_table(
                log,
                ids,
                [f.timestamp_ns for f in run],
                [f.split for f in run],
                np.array([f.world_from_ego for f in run]).reshape(len(run), 4, 4),
                [f.source_id for f in run],
            )
        )
    }
    for name in lidar_names:
        tables[f"lidar/{name}"] = per_run(partial(_lidar_run, name))
    for name in camera_names:
        tables[f"camera/{name}"] = per_run(partial(_camera_run, name))
    if any(f.boxes is not None for f in frames):
        tables["boxes"] = per_run(
            lambda log, ids, run: boxes_table(
                log, ids, [Boxes.empty() if f.boxes is None else f.boxes for f in run]
            )
        )
    if any(f.visibility is not None for f in frames):
        tables["visibility"] = per_run(
            lambda log, ids, run: visibility_table(
                log,
                ids,
                [Visibility.empty() if f.visibility is None else f.visibility for f in run],
            )
        )
    return tables
