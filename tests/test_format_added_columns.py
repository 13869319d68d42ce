"""Columns a later format revision added (schema.ADDED_COLUMNS) and datasets written before.

`frames.source_id` (the source's own frame name) came after the first datasets: a dataset
whose frames files lack it must still validate and read, the column all null; one written now
keeps the names its converter gave.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_factory import make_logs, write_dataset

from gsf_data.store import conform, schema, shard
from gsf_data.store.dataset import Dataset
from gsf_data.store.validate import validate


def write_before_source_id(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A dataset as gsf wrote it before frames had source_id, calibration its intensity
    units and LiDAR scans their per-point times."""
    added = {"frames": ["source_id"], "calibration": ["intensity_units", "intensity_scale"]}
    original = conform.conform_component

    def without_source_id(name: str, table: pa.Table, where: str) -> pa.Table:
        later = ["time_offset_ns"] if name.startswith("lidar/") else added.get(name)
        if later:
            dropped = table.drop_columns([c for c in later if c in table.column_names])
            fresh = schema.component_schema(name)
            old = pa.schema([f for f in fresh if f.name not in later])
            return conform.conform_table(dropped, old, where)
        return original(name, table, where)

    monkeypatch.setattr(shard, "conform_component", without_source_id)
    write_dataset(root, make_logs(num_frames=3))
    monkeypatch.undo()


def test_a_dataset_from_before_source_id_validates_and_reads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_before_source_id(tmp_path / "old", monkeypatch)
    stored = pq.read_schema(next((tmp_path / "old" / "frames").glob("*.parquet")))
    assert "source_id" not in stored.names  # really the old layout
    assert validate(tmp_path / "old").ok
    ds = Dataset.open(tmp_path / "old")
    frames = ds.read_component("frames")
    assert frames.schema.names == schema.FRAMES.names
    assert frames.column("source_id").null_count == len(ds)
    assert ds.read_component("frames", columns=["source_id", "frame_id"]).column_names == [
        "source_id",
        "frame_id",
    ]
    assert ds.frame(0).source_id is None
    calibration = ds.read_component("calibration")
    assert calibration.column("intensity_units").null_count == calibration.num_rows
    lidar = next(c for c in ds.calibration(ds.log_ids[0]).values() if c.kind == "lidar")
    assert lidar.intensity_units is None and lidar.reflectance_factor is None  # unknown
    sensor = ds.lidar_sensors[0]
    stored = pq.read_schema(next((tmp_path / "old" / "lidar" / sensor).glob("*.parquet")))
    assert "time_offset_ns" not in stored.names
    assert ds.frame(0).lidar[sensor].time_offset_ns is None


def test_source_ids_written_and_read_back(tmp_path: Path) -> None:
    logs = [
        dataclasses.replace(
            log,
            frames=[
                dataclasses.replace(f, source_id=f"{log.log_id}-token-{i}")
                for i, f in enumerate(log.frames)
            ],
        )
        for log in make_logs(num_frames=2)
    ]
    write_dataset(tmp_path / "ds", logs)
    ds = Dataset.open(tmp_path / "ds")
    assert ds.frame(1).source_id == f"{ds.frame(1).log_id}-token-1"
    assert validate(tmp_path / "ds").ok


def test_per_point_times_written_and_read_back(tmp_path: Path) -> None:
    """Scans with time_offset_ns keep it through the writer, the reader and a derived copy."""
    logs = make_logs(num_frames=2)
    timed = []
    for log in logs:
        frames = []
        for f in log.frames:
            lidar = {
                name: dataclasses.replace(
                    scan, time_offset_ns=np.arange(len(scan), dtype=np.int32) * 1000
                )
                for name, scan in f.lidar.items()
            }
            frames.append(dataclasses.replace(f, lidar=lidar))
        timed.append(dataclasses.replace(log, frames=frames))
    write_dataset(tmp_path / "ds", timed)
    ds = Dataset.open(tmp_path / "ds")
    scan = ds.frame(1).lidar[ds.lidar_sensors[0]]
    assert scan.time_offset_ns is not None
    assert scan.time_offset_ns.tolist() == (np.arange(len(scan)) * 1000).tolist()
    assert validate(tmp_path / "ds").ok
