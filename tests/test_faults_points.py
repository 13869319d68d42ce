"""The writer's one boundary check of LiDAR points (issue #16): NaN/inf points are dropped and
counted whoever built the table, point lists of different lengths are named, clean and empty
scans pass unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from dataset_factory import (
    LIDAR,
    SENSORS,
    Log,
    assert_scans_equal,
    log_components,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from test_faults_store import LIDAR_COMPONENT, _file

from gsf_data.errors import DatasetError
from gsf_data.store.dataset import Dataset
from gsf_data.store.finalize import finalize
from gsf_data.store.frame import Frame
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.info import summarize
from gsf_data.store.lidar_points import drop_invalid_points
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.schema import LIDAR as LIDAR_SCHEMA
from gsf_data.store.shard import write_shard
from gsf_data.store.shard_stream import ShardStream
from gsf_data.store.tables import lidar_scans_from_table


def _scan(n: int, rng: np.random.Generator, ring: bool = True) -> LidarScan:
    return LidarScan(
        x=rng.normal(size=n),
        y=rng.normal(size=n),
        z=rng.normal(size=n),
        intensity=rng.random(n),
        ring=rng.integers(0, 32, n) if ring else None,
        azimuth_idx=rng.integers(0, 512, n),
        timestamp_ns=1,
        num_invalid_dropped=2,
    )


def _with_scans(log: Log, scans: list[LidarScan]) -> Log:
    frames = [
        Frame(
            log_id=f.log_id,
            frame_id=f.frame_id,
            timestamp_ns=f.timestamp_ns,
            split=f.split,
            world_from_ego=f.world_from_ego,
            lidar={LIDAR: scan},
            camera=f.camera,
            boxes=f.boxes,
        )
        for f, scan in zip(log.frames, scans, strict=True)
    ]
    return Log(log.log_id, frames, log.calibration)


def _finite_part(scan: LidarScan) -> tuple[LidarScan, int]:
    keep = np.isfinite(scan.xyz).all(axis=1) & np.isfinite(scan.intensity)
    dropped = int((~keep).sum())
    kept = LidarScan(
        x=scan.x[keep],
        y=scan.y[keep],
        z=scan.z[keep],
        intensity=scan.intensity[keep],
        ring=None if scan.ring is None else scan.ring[keep],
        azimuth_idx=None if scan.azimuth_idx is None else scan.azimuth_idx[keep],
        timestamp_ns=scan.timestamp_ns,
        num_invalid_dropped=scan.num_invalid_dropped + dropped,
    )
    return kept, dropped


def test_writer_drops_and_counts_nan_and_inf_points(tmp_path: Path, logs: list[Log]) -> None:
    """Scans built directly (not via LidarScan.from_points) with NaN/inf reach the writer: it
    drops the points from every point list together and counts them; info reports them."""
    rng = np.random.default_rng(7)
    scans = [_scan(50, rng, ring=i != 2) for i in range(5)]
    scans[0].x[[3, 9]] = np.nan
    scans[1].y[0] = np.inf
    scans[1].intensity[49] = -np.inf
    scans[2].z[:] = np.nan  # every point of a scan without rings
    scans[4] = _scan(0, rng)  # an empty scan, beside them
    log = _with_scans(logs[0], scans)
    write_shard(tmp_path, "part-00000", log_components(log))
    finalize(tmp_path, ["part-00000"], sensors=SENSORS, provenance={})
    ds = Dataset.open(tmp_path)
    expected_total = 0
    for i, scan in enumerate(scans):
        kept, _ = _finite_part(scan)
        expected_total += kept.num_invalid_dropped
        read = ds.frame(i).lidar[LIDAR]
        assert_scans_equal(read, kept)
        assert np.isfinite(read.xyz).all()
    assert [ds.frame(i).lidar[LIDAR].num_invalid_dropped for i in range(4)] == [4, 4, 52, 2]
    assert summarize(tmp_path)["lidar"][LIDAR]["invalid_dropped"] == expected_total


def test_stream_drops_the_same_points_as_write_shard(tmp_path: Path, logs: list[Log]) -> None:
    rng = np.random.default_rng(8)
    scans = [_scan(30, rng) for _ in range(5)]
    scans[1].x[5] = np.nan
    scans[4].intensity[:3] = np.inf
    all_tables = frame_tables(_with_scans(logs[0], scans).frames)
    tables = {name: all_tables[name] for name in ("frames", LIDAR_COMPONENT)}
    write_shard(tmp_path / "whole", "part-00000", tables)
    stream = ShardStream(tmp_path / "stream", "part-00000")
    for start in range(0, 5, 4):
        stream.append({name: t.slice(start, 4) for name, t in tables.items()})
    stream.commit()
    name = f"{LIDAR_COMPONENT}/part-00000.parquet"
    assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "stream" / name).read_bytes()


def test_a_users_own_table_is_checked(tmp_path: Path, logs: list[Log]) -> None:
    """A table made with pyarrow directly, in several chunks, with a null ring row."""
    table = pa.table(
        {
            "log_id": ["log-a"] * 3,
            "frame_id": [0, 1, 2],
            "timestamp_ns": [1, 2, 3],
            "x": [[1.0, float("nan"), 3.0], [], [4.0, 5.0]],
            "y": [[1.0, 2.0, 3.0], [], [float("inf"), 5.0]],
            "z": [[1.0, 2.0, 3.0], [], [4.0, 5.0]],
            "intensity": [[0.1, 0.2, 0.3], [], [0.4, 0.5]],
            "ring": [[0, 1, 2], [], None],
            "azimuth_idx": [[7, 8, 9], [], [10, 11]],
            "num_invalid_dropped": [0, 1, 0],
            "time_offset_ns": [[100, 200, 300], [], [400, 500]],
        }
    )
    chunked = pa.concat_tables([table.slice(0, 1), table.slice(1, 2)])
    cleaned = drop_invalid_points(
        chunked.cast(LIDAR_SCHEMA.remove_metadata()).cast(LIDAR_SCHEMA), "test"
    )
    scans = lidar_scans_from_table(cleaned)
    assert scans[0].x.tolist() == [1.0, 3.0] and scans[0].ring.tolist() == [0, 2]
    assert scans[0].azimuth_idx.tolist() == [7, 9]
    assert len(scans[1]) == 0 and scans[1].num_invalid_dropped == 1
    assert scans[2].x.tolist() == [5.0] and scans[2].ring is None
    assert scans[2].azimuth_idx.tolist() == [11]
    assert scans[0].time_offset_ns.tolist() == [100, 300]
    assert scans[2].time_offset_ns.tolist() == [500]
    assert [s.num_invalid_dropped for s in scans] == [1, 1, 1]

    frames = log_components(logs[0])["frames"].slice(0, 3)
    write_shard(tmp_path, "part-00000", {"frames": frames, LIDAR_COMPONENT: chunked})
    stored = pq.read_table(_file(tmp_path, LIDAR_COMPONENT))
    assert stored.column("x").to_pylist() == [[1.0, 3.0], [], [5.0]]


def test_clean_and_empty_scans_pass_unchanged(logs: list[Log]) -> None:
    rng = np.random.default_rng(9)
    scans = [_scan(0, rng), _scan(0, rng, ring=False), _scan(5, rng), _scan(0, rng)]
    table = frame_tables(_with_scans(logs[0], [*scans, _scan(1, rng)]).frames)[LIDAR_COMPONENT]
    assert drop_invalid_points(table, "test") is table
    # finite values so large that the quick check's sum of squares overflows: still kept
    huge = _scan(5, rng)
    huge.x[:] = 3e38
    table = frame_tables(_with_scans(logs[0], [*scans, huge]).frames)[LIDAR_COMPONENT]
    assert drop_invalid_points(table, "test") is table


def test_point_lists_of_different_lengths_are_named(tmp_path: Path, logs: list[Log]) -> None:
    tables = log_components(logs[0])
    lidar = tables[LIDAR_COMPONENT]
    y = lidar.column("y").to_pylist()
    y[3] = y[3][:-1]
    tables[LIDAR_COMPONENT] = lidar.set_column(
        lidar.schema.get_field_index("y"), "y", pa.array(y, pa.list_(pa.float32()))
    )
    where = f"component '{LIDAR_COMPONENT}' of shard 'part-00000'"
    with pytest.raises(DatasetError, match=f"{where}: row 3: column 'y' holds"):
        write_shard(tmp_path, "part-00000", tables)


@settings(max_examples=80, deadline=None)
@given(
    lengths=st.lists(st.integers(0, 6), min_size=1, max_size=6),
    bad=st.lists(st.tuples(st.integers(0, 40), st.sampled_from(["x", "y", "z", "intensity"]))),
    split=st.integers(0, 6),
)
def test_dropping_keeps_exactly_the_finite_points(
    lengths: list[int], bad: list[tuple[int, str]], split: int
) -> None:
    rng = np.random.default_rng(sum(lengths))
    scans = [_scan(n, rng, ring=i % 2 == 0) for i, n in enumerate(lengths)]
    total = sum(lengths)
    for point, column in bad:
        if total:
            p = point % total
            row = int(np.searchsorted(np.cumsum(lengths), p, side="right"))
            getattr(scans[row], column)[p - sum(lengths[:row])] = np.nan
    frames = [Frame("log", i, i, "train", np.eye(4), {LIDAR: s}, {}) for i, s in enumerate(scans)]
    table = frame_tables(frames)[LIDAR_COMPONENT]
    cut = min(split, table.num_rows)
    table = pa.concat_tables([table.slice(0, cut), table.slice(cut)])  # two chunks
    for read, scan in zip(
        lidar_scans_from_table(drop_invalid_points(table, "test")), scans, strict=True
    ):
        assert_scans_equal(read, _finite_part(scan)[0])


# ---------------------------------------------------------------- 3. strict JSON
