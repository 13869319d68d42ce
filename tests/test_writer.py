"""Writing: exact round trips, shard layout, bad tables, interruption and resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_factory import (
    CAMERA,
    LIDAR,
    SENSORS,
    Log,
    all_frames,
    assert_frames_equal,
    log_components,
    write_dataset,
)

from gsf_data.errors import DatasetError
from gsf_data.store import shard
from gsf_data.store.dataset import Dataset
from gsf_data.store.finalize import finalize
from gsf_data.store.shard import committed_shard, shard_name, write_shard
from gsf_data.store.validate import validate


def test_round_trip(dataset_path: Path, logs: list[Log]) -> None:
    ds = Dataset.open(dataset_path)
    source = all_frames(logs)
    assert len(ds) == len(source) == 10
    assert ds.splits == {"train": 5, "val": 5}
    assert ds.lidar_sensors == (LIDAR,) and ds.camera_sensors == (CAMERA,)
    for i, frame in enumerate(source):
        assert_frames_equal(ds.frame(i), frame)
    assert sorted(ds.calibration("log-b")) == [CAMERA, LIDAR]
    assert validate(dataset_path).ok


def test_shards_read_directly_with_pandas(dataset_path: Path, logs: list[Log]) -> None:
    source = all_frames(logs)
    frames = pd.read_parquet(dataset_path / "frames")  # the directory, as pandas sees it
    assert frames["frame_id"].tolist() == [f.frame_id for f in source]
    assert frames["split"].tolist() == [f.split for f in source]
    pose = np.asarray(frames["world_from_ego"].iloc[7]).reshape(4, 4)
    np.testing.assert_array_equal(pose, source[7].world_from_ego)

    lidar = pd.read_parquet(dataset_path / "lidar" / LIDAR / "part-00001.parquet")
    np.testing.assert_array_equal(np.asarray(lidar["x"].iloc[2]), source[7].lidar[LIDAR].x)
    boxes = pq.read_table(dataset_path / "boxes").to_pandas()
    assert len(boxes) == sum(len(f.boxes) for f in source)
    calibration = pd.read_parquet(dataset_path / "calibration.parquet")
    assert len(calibration) == 4


def test_row_groups_hold_four_frames(dataset_path: Path) -> None:
    lidar = pq.ParquetFile(dataset_path / "lidar" / LIDAR / "part-00000.parquet")
    assert [lidar.metadata.row_group(g).num_rows for g in range(lidar.num_row_groups)] == [4, 1]
    assert lidar.metadata.row_group(0).column(3).compression == "ZSTD"
    boxes = pq.ParquetFile(dataset_path / "boxes" / "part-00000.parquet")
    for g in range(boxes.num_row_groups):
        frame_ids = boxes.read_row_group(g, columns=["frame_id"]).column(0).to_numpy()
        assert len(set(frame_ids // 4)) == 1  # no row group straddles a 4-frame group


def test_boxes_are_stored_in_frame_order(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    boxes = tables["boxes"]
    tables["boxes"] = boxes.take(pa.array(np.arange(boxes.num_rows)[::-1]))
    write_shard(tmp_path, "part-00000", tables)
    stored = pq.read_table(tmp_path / "boxes" / "part-00000.parquet")
    assert np.all(np.diff(stored.column("frame_id").to_numpy()) >= 0)


def test_missing_column_is_named(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    tables["frames"] = tables["frames"].drop_columns(["split"])
    with pytest.raises(DatasetError, match=r"component 'frames'.*missing column 'split'"):
        write_shard(tmp_path, "part-00000", tables)
    assert not (tmp_path / "frames").exists()


def test_mistyped_column_is_named(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    lidar = tables[f"lidar/{LIDAR}"]
    bad = pa.array([["a"]] * lidar.num_rows, pa.list_(pa.string()))
    tables[f"lidar/{LIDAR}"] = lidar.set_column(lidar.schema.get_field_index("x"), "x", bad)
    with pytest.raises(DatasetError, match=r"'lidar/lidar_top'.*column 'x' has type"):
        write_shard(tmp_path, "part-00000", tables)


def test_misaligned_component_is_rejected(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    camera = tables[f"camera/{CAMERA}"]
    tables[f"camera/{CAMERA}"] = camera.take(pa.array([1, 0, 2, 3, 4]))
    with pytest.raises(DatasetError, match=r"camera/front.*row 0 is frame \('log-a', 1\)"):
        write_shard(tmp_path, "part-00000", tables)


def test_boxes_of_unknown_frame_are_rejected(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    boxes = tables["boxes"]
    ids = pa.array(np.full(boxes.num_rows, 99, dtype=np.int64))
    tables["boxes"] = boxes.set_column(boxes.schema.get_field_index("frame_id"), "frame_id", ids)
    with pytest.raises(DatasetError, match=r"frame \('log-a', 99\), which is not in"):
        write_shard(tmp_path, "part-00000", tables)


def test_finalize_requires_committed_shards(tmp_path: Path, logs: list[Log]) -> None:
    write_shard(tmp_path, "part-00000", log_components(logs[0]))
    with pytest.raises(DatasetError, match=r"part-00001.*not committed"):
        finalize(tmp_path, ["part-00000", "part-00001"], sensors=SENSORS, provenance={})


def test_committed_shard_notices_changed_files(tmp_path: Path, logs: list[Log]) -> None:
    record = write_shard(tmp_path, "part-00000", log_components(logs[0]))
    assert committed_shard(tmp_path, "part-00000") == record
    assert committed_shard(tmp_path, "part-00001") is None
    (tmp_path / record.files["boxes"].path).write_bytes(b"truncated")
    assert committed_shard(tmp_path, "part-00000") is None


def test_finalize_requires_the_same_components(tmp_path: Path, logs: list[Log]) -> None:
    write_shard(tmp_path, "part-00000", log_components(logs[0]))
    tables = log_components(logs[1])
    del tables["boxes"]
    write_shard(tmp_path, "part-00001", tables)
    with pytest.raises(DatasetError, match="expected every shard to hold the same components"):
        finalize(tmp_path, ["part-00000", "part-00001"], sensors=SENSORS, provenance={})


def test_manifest_records_provenance_and_removes_staging(dataset_path: Path) -> None:
    manifest = Dataset.open(dataset_path).manifest
    assert manifest.provenance["command"] == "test"
    assert {"gsf_version", "created_at"} <= set(manifest.provenance)
    assert manifest.sensors["lidar"][LIDAR] == {"beams": 32}
    assert [s.log_ids for s in manifest.shards] == [("log-a",), ("log-b",)]
    assert not (dataset_path / "_staging").exists()


class _Interrupt(RuntimeError):
    pass


def _fail_after(monkeypatch: pytest.MonkeyPatch, row_groups: int) -> None:
    """Make the n+1-th Parquet row-group write raise, as a crash in the middle of a file."""
    real = pq.ParquetWriter.write_table
    calls = {"n": 0}

    def write_table(self: pq.ParquetWriter, *args: object, **kwargs: object) -> None:
        calls["n"] += 1
        if calls["n"] > row_groups:
            raise _Interrupt("simulated crash")
        real(self, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", write_table)


def _no_temporaries(root: Path) -> None:
    assert not [p for p in root.rglob(".*") if p.is_file()]


def test_interrupted_rewrite_keeps_previous_dataset(
    dataset_path: Path, logs: list[Log], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Shard 0 takes 8 row-group writes (frames 1, lidar 2, camera 2, boxes 2, calibration 1):
    # crash in the middle of shard 1.
    with monkeypatch.context() as patch:
        _fail_after(patch, 12)
        with pytest.raises(_Interrupt):
            write_dataset(dataset_path, logs)
    _no_temporaries(dataset_path)
    ds = Dataset.open(dataset_path)
    for i, frame in enumerate(all_frames(logs)):
        assert_frames_equal(ds.frame(i), frame)
    assert validate(dataset_path).ok
    assert committed_shard(dataset_path, "part-00000") is not None
    assert committed_shard(dataset_path, "part-00001") is None

    written: list[str] = []
    real = shard.write_shard

    def counting(root: Path, name: str, components: dict) -> shard.ShardRecord:
        written.append(name)
        return real(root, name, components)

    monkeypatch.setattr("dataset_factory.write_shard", counting)
    write_dataset(dataset_path, logs, resume=True)
    assert written == ["part-00001"]  # the committed shard was skipped
    assert validate(dataset_path).ok
    assert not (dataset_path / "_staging").exists()


def test_interrupted_first_write_resumes(
    tmp_path: Path, logs: list[Log], monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "new"
    with monkeypatch.context() as patch:
        _fail_after(patch, 2)  # inside shard 0's lidar file (after the frames file's one group)
        with pytest.raises(_Interrupt):
            write_dataset(root, logs)
    _no_temporaries(root)
    assert not (root / "lidar" / LIDAR / "part-00000.parquet").exists()
    for path in root.rglob("*.parquet"):
        pq.read_table(path)  # whatever is under a final name is complete
    with pytest.raises(DatasetError, match="not finalized"):
        Dataset.open(root)
    first = root / "frames" / "part-00000.parquet"
    write_dataset(root, logs, resume=True)
    assert first.exists() and validate(root).ok


def test_failed_rename_leaves_no_file(
    tmp_path: Path, logs: list[Log], monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing_fsync(path: Path) -> None:
        raise OSError("disk full")

    monkeypatch.setattr("gsf_data.store.atomic.fsync_file", failing_fsync)
    with pytest.raises(OSError, match="disk full"):
        write_shard(tmp_path, shard_name(0), log_components(logs[0]))
    assert not list(tmp_path.rglob("*.parquet")) and not list(tmp_path.rglob(".*.tmp"))
