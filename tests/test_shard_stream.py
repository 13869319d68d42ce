"""ShardStream writes the bytes write_shard writes; the grid point counter matches a direct one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from dataset_factory import LIDAR, make_log

from gsf_data.geometry.points_in_boxes import count_points_in_boxes, count_points_in_boxes_xyz
from gsf_data.geometry.se3 import transform_points
from gsf_data.store import component as comp
from gsf_data.store import parquet_file
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.shard import FRAMES_PER_ROW_GROUP, committed_shard, write_shard
from gsf_data.store.shard_stream import ShardStream
from gsf_data.store.tables import calibration_table


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*.parquet"))
        if "_staging" not in p.parts
    }


@pytest.mark.parametrize("background", [True, False])
def test_stream_writes_the_bytes_write_shard_writes(tmp_path: Path, background: bool) -> None:
    # more frames than an object row group, ending in a short batch
    log = make_log("log-a", "train", 70, np.random.default_rng(3))
    tables = frame_tables(log.frames)
    tables["calibration"] = calibration_table(log.log_id, log.calibration)
    write_shard(tmp_path / "whole", "part-00000", tables)

    stream = ShardStream(tmp_path / "stream", "part-00000", background=background)
    for start in range(0, len(log.frames), FRAMES_PER_ROW_GROUP):
        stream.append(frame_tables(log.frames[start : start + FRAMES_PER_ROW_GROUP]))
    record = stream.commit(calibration_table(log.log_id, log.calibration))

    assert _files(tmp_path / "stream") == _files(tmp_path / "whole")
    assert committed_shard(tmp_path / "stream", "part-00000") == record
    assert record == committed_shard(tmp_path / "whole", "part-00000")
    boxes = pq.ParquetFile(tmp_path / "stream" / "boxes" / "part-00000.parquet")
    assert boxes.num_row_groups == 2


def test_stream_flushes_files_to_disk_as_they_grow(tmp_path: Path, monkeypatch) -> None:
    """Each file is synced once SYNC_BYTES of it are unsynced (here: after every row group),
    not only at close, and the bytes are those of an unsynced write."""
    log = make_log("log-a", "train", 12, np.random.default_rng(7))
    synced: list[int] = []
    sync = getattr(parquet_file.os, "fdatasync", parquet_file.os.fsync)

    def counting(fd: int) -> None:
        synced.append(fd)
        sync(fd)

    monkeypatch.setattr(parquet_file, "SYNC_BYTES", 1)
    monkeypatch.setattr(parquet_file.os, "fdatasync", counting, raising=False)
    stream = ShardStream(tmp_path / "stream", "part-00000")
    for start in range(0, len(log.frames), FRAMES_PER_ROW_GROUP):
        stream.append(frame_tables(log.frames[start : start + FRAMES_PER_ROW_GROUP]))
    stream.commit(calibration_table(log.log_id, log.calibration))
    sensor_files = [
        n
        for n in frame_tables(log.frames[:1])
        if comp.is_per_frame(n) and not comp.has_small_rows(n)
    ]
    assert len(synced) >= 3 * len(sensor_files)  # three row groups of each sensor's file
    write_shard(tmp_path / "whole", "part-00000", frame_tables(log.frames))
    assert _files(tmp_path / "stream") == _files(tmp_path / "whole")


def test_stream_abort_leaves_nothing(tmp_path: Path) -> None:
    log = make_log("log-a", "train", 8, np.random.default_rng(4))
    stream = ShardStream(tmp_path, "part-00000")
    stream.append(frame_tables(log.frames[:4]))
    stream.abort()
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]
    assert committed_shard(tmp_path, "part-00000") is None


def test_stream_rejects_a_batch_after_a_short_one(tmp_path: Path) -> None:
    log = make_log("log-a", "train", 8, np.random.default_rng(5))
    stream = ShardStream(tmp_path, "part-00000")
    stream.append(frame_tables(log.frames[:2]))
    with pytest.raises(ValueError, match="fewer only in the last"):
        stream.append(frame_tables(log.frames[2:6]))
    stream.abort()


def test_float_columns_are_not_dictionary_encoded(tmp_path: Path) -> None:
    log = make_log("log-a", "train", 4, np.random.default_rng(6))
    write_shard(tmp_path, "part-00000", frame_tables(log.frames))
    meta = pq.ParquetFile(tmp_path / "lidar" / LIDAR / "part-00000.parquet").metadata
    columns = {meta.schema.column(i).path: meta.row_group(0).column(i) for i in range(6)}
    assert "RLE_DICTIONARY" not in columns["x.list.element"].encodings
    assert "RLE_DICTIONARY" in columns["log_id"].encodings
    assert columns["x.list.element"].compression == parquet_file.COMPRESSION.upper()


def _direct_count(points: np.ndarray, centres, dims, yaw) -> np.ndarray:
    counts = []
    for c, d, a in zip(centres, dims, yaw, strict=True):
        dx, dy = points[:, 0] - c[0], points[:, 1] - c[1]
        local_x = np.cos(a) * dx + np.sin(a) * dy
        local_y = -np.sin(a) * dx + np.cos(a) * dy
        inside = (
            (np.abs(local_x) <= d[0] / 2)
            & (np.abs(local_y) <= d[1] / 2)
            & (np.abs(points[:, 2] - c[2]) <= d[2] / 2)
        )
        counts.append(int(inside.sum()))
    return np.array(counts, dtype=np.int32)


@pytest.mark.parametrize("seed", range(4))
def test_grid_counter_matches_a_direct_count(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = (rng.normal(size=(20_000, 3)) * [30, 30, 2]).astype(np.float32)
    points[::101] = np.nan
    k = 60
    centres = rng.normal(size=(k, 3)) * [30, 30, 1]
    dims = rng.uniform(0.5, 15, size=(k, 3))
    yaw = rng.uniform(-np.pi, np.pi, k)
    ego_from_sensor = np.eye(4)
    ego_from_sensor[:3, :3] = np.array(
        [[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]]
    )
    ego_from_sensor[:3, 3] = [0.5, -0.2, 1.8]

    expected = _direct_count(points.astype(np.float64), centres, dims, yaw)
    np.testing.assert_array_equal(count_points_in_boxes(points, centres, dims, yaw), expected)
    in_ego = transform_points(ego_from_sensor, points.astype(np.float64))
    mapped = count_points_in_boxes_xyz(
        points[:, 0], points[:, 1], points[:, 2], centres, dims, yaw,
        boxes_from_points=ego_from_sensor,
    )  # fmt: skip
    np.testing.assert_array_equal(mapped, _direct_count(in_ego, centres, dims, yaw))
