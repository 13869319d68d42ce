"""Finding frames of a dataset by key: a log's frames in a frame-id range, or the position of
one (log_id, frame_id), from the reader's cached frame keys (no second read of the frames)."""

from __future__ import annotations

import numpy as np

from gsf_data.store.dataset import Dataset


def all_frame_keys(ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(F,) object log ids and (F,) int64 frame ids of every frame, in dataset order."""
    keys = [ds.shard_frame_keys(shard) for shard in range(len(ds.shard_names))]
    if not keys:
        return np.zeros(0, dtype=object), np.zeros(0, dtype=np.int64)
    return np.concatenate([k.log_id for k in keys]), np.concatenate([k.frame_id for k in keys])


def log_frame_indices(ds: Dataset, log_id: str, frames: tuple[int, int] | None) -> list[int]:
    """Positions of the frames of `log_id` whose ids lie in [start, stop) (all for None)."""
    logs, ids = all_frame_keys(ds)
    chosen = logs == log_id
    if frames is not None:
        chosen &= (ids >= frames[0]) & (ids < frames[1])
    return [int(i) for i in np.flatnonzero(chosen)]


def frame_positions(ds: Dataset) -> dict[tuple[str, int], int]:
    """Every frame's position by (log_id, frame_id)."""
    logs, ids = all_frame_keys(ds)
    return {(str(log), int(f)): i for i, (log, f) in enumerate(zip(logs, ids, strict=True))}
