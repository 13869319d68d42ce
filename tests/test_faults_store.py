"""Faults the store must catch: nothing lost, nothing silently wrong (issue #16).

Damaged files (a flipped byte in a page or in a footer) are a DatasetError naming the file at
the first read; files written before checksums still read; NaN/inf LiDAR points are dropped
and counted by the writer whoever built the table; JSON is strict both ways; counts come from
the shards, and a manifest that disagrees with them is an error naming both numbers.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from dataset_factory import (
    CAMERA,
    LIDAR,
    SENSORS,
    Log,
    all_frames,
    assert_frames_equal,
    assert_scans_equal,
    log_components,
    make_logs,
    write_dataset,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsf_data.cli import main
from gsf_data.errors import DatasetError, GsfError
from gsf_data.store import parquet_file, strict_json
from gsf_data.store.atomic import write_json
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
from gsf_data.store.tables import calibration_table, lidar_scans_from_table

LIDAR_COMPONENT = f"lidar/{LIDAR}"
# the largest column of each component: its chunk is nearly all page data
BIGGEST_COLUMN = {
    LIDAR_COMPONENT: "x",
    f"camera/{CAMERA}": "image",
    "frames": "world_from_ego",
    "boxes": "x",
    "calibration": "beam_elevations",
}


def _file(root: Path, component: str, shard: int = 0) -> Path:
    if component == "calibration":
        return root / "calibration.parquet"
    return root / component / f"part-{shard:05d}.parquet"


def _flip(path: Path, offset: int, mask: int = 0x10) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= mask
    path.write_bytes(bytes(data))


def _page_byte(path: Path, column: str, row_group: int = 0) -> int:
    """An offset inside the page data of `column`'s chunk in `row_group` (its last bytes: the
    page header is at the chunk's start)."""
    metadata = pq.ParquetFile(path).metadata
    group = metadata.row_group(row_group)
    for i in range(group.num_columns):
        chunk = group.column(i)
        if chunk.path_in_schema.split(".")[0] == column:
            start = chunk.dictionary_page_offset or chunk.data_page_offset
            return int(start + chunk.total_compressed_size - 2)
    raise AssertionError(f"no column {column} in {path}")


def _footer_byte(path: Path) -> int:
    """An offset in the middle of the file's footer (the Thrift file metadata)."""
    data = path.read_bytes()
    length = int.from_bytes(data[-8:-4], "little")
    return len(data) - 8 - length // 2


def _read_everything(root: Path) -> None:
    ds = Dataset.open(root)
    for _ in ds.iter_frames():
        pass


# ---------------------------------------------------------------- 1. integrity on every read


@pytest.mark.parametrize("component", sorted(BIGGEST_COLUMN))
def test_flipped_page_byte_is_an_error_at_the_first_read(
    dataset_path: Path, component: str
) -> None:
    path = _file(dataset_path, component)
    _flip(path, _page_byte(path, BIGGEST_COLUMN[component]))
    ds = Dataset.open(dataset_path)  # same size: opening trusts sizes
    with pytest.raises(DatasetError, match=rf"^{path}: cannot read Parquet \(component "):
        ds.frame(0)
    with pytest.raises(DatasetError, match=f"^{path}: "):
        _read_everything(dataset_path)
    with pytest.raises(DatasetError, match=f"^{path}: "):
        Dataset.open(dataset_path).read_component(component)
    if component == LIDAR_COMPONENT:  # info reads the points (not boxes' x, nor images)
        with pytest.raises(DatasetError, match=f"^{path}: "):
            summarize(dataset_path)


def test_lidar_page_error_names_component_and_row_group(dataset_path: Path) -> None:
    path = _file(dataset_path, LIDAR_COMPONENT)
    _flip(path, _page_byte(path, "z", row_group=1))
    ds = Dataset.open(dataset_path)
    assert ds.frame(0).lidar[LIDAR].x.size  # row group 0 is intact
    with pytest.raises(DatasetError) as caught:
        ds.frame(4)  # row group 1 holds frame 4
    message = str(caught.value)
    assert message.startswith(f"{path}: cannot read Parquet (component '{LIDAR_COMPONENT}', ")
    assert "row group 1 of 2, column 'z.list.element', page 0 at byte " in message, message
    assert re.search(r"CRC-32 [0-9a-f]{8}, but its header records [0-9a-f]{8}\)", message)


@pytest.mark.parametrize("component", [LIDAR_COMPONENT, "frames", "boxes", "calibration"])
def test_flipped_footer_byte_is_an_error(dataset_path: Path, component: str) -> None:
    path = _file(dataset_path, component)
    _flip(path, _footer_byte(path))
    with pytest.raises(DatasetError, match=f"^{path}: "):
        Dataset.open(dataset_path).frame(0)
    if component != "calibration":  # info does not read calibration
        with pytest.raises(DatasetError, match=f"^{path}: "):
            summarize(dataset_path)


def test_truncated_footer_is_an_error(dataset_path: Path) -> None:
    path = _file(dataset_path, "boxes")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 20] + b"\0" * 20)  # same size, no footer
    with pytest.raises(DatasetError, match=rf"^{path}: cannot read Parquet \(component 'boxes'"):
        Dataset.open(dataset_path).frame(0)


# the commands that read a dataset's LiDAR points, as a user types them (OUT: where one writes)
READING_COMMANDS = {
    "info": ["info", "{src}"],
    "lidar-stats": ["lidar-stats", "{src}"],
    "simulate-lidar": ["simulate-lidar", "{src}", "--out", "{out}", "--beams", "4", "--quiet"],
    "visibility": ["visibility", "{src}", "--out", "{out}", "--quiet"],
    "export-mcap": ["export-mcap", "{src}", "--log", "{log}", "--out", "{out}", "--quiet"],
}


def _one_damage_error(output: str, path: Path) -> None:
    assert output.startswith(f"error: {path}: cannot read Parquet"), output
    assert "Traceback" not in output and len(output.splitlines()) == 1, output


@pytest.mark.parametrize("command", sorted(READING_COMMANDS))
def test_damaged_shard_is_one_error_line_in_commands(
    dataset_path: Path, tmp_path: Path, command: str
) -> None:
    path = _file(dataset_path, LIDAR_COMPONENT, 1)
    _flip(path, _page_byte(path, "x"))
    out = tmp_path / "out"
    log = Dataset.open(dataset_path).manifest.shards[1].log_ids[0]
    args = [a.format(src=dataset_path, out=out, log=log) for a in READING_COMMANDS[command]]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    _one_damage_error(result.output, path)
    assert not (out / "manifest.json").exists() and not out.is_file()  # nothing published


@pytest.mark.parametrize("loader_workers", [0, 1])
def test_damaged_shard_is_one_error_line_in_training(tmp_path: Path, loader_workers: int) -> None:
    """The data loader reads through the verified reader, in its worker processes too: the
    error is the reader's one line, not the worker's traceback."""
    pytest.importorskip("torch", reason="training needs the model extra (torch)")
    from gsf_data.sim.synth_job import SynthSpec, synthesize
    from gsf_model.cli import main as model_main

    data = tmp_path / "synth"
    synthesize(data, SynthSpec(logs=3, frames=2, rig="none", seed=0), progress=False)
    path = _file(data, LIDAR_COMPONENT, 0)  # the train log's
    _flip(path, _page_byte(path, "x"))
    run = tmp_path / "run"
    args = ["train", "--config", "hd_lidar_tiny", "--data", str(data), "--out", str(run)]
    args += ["--max-steps", "1", "--batch-size", "1", "--loader-workers", str(loader_workers)]
    result = CliRunner().invoke(model_main, args)
    assert result.exit_code == 1
    _one_damage_error(result.stderr, path)


@pytest.fixture(scope="module")
def flip_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Log], bytes]:
    root = tmp_path_factory.mktemp("flips") / "dataset"
    logs = make_logs(seed=3, num_frames=5)
    write_dataset(root, logs)
    return root, logs, _file(root, LIDAR_COMPONENT).read_bytes()


@settings(
    max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(where=st.floats(0, 1, exclude_max=True), mask=st.sampled_from([0x01, 0x10, 0x80, 0xFF]))
def test_random_byte_flips_never_give_a_different_frame(
    flip_dataset: tuple[Path, list[Log], bytes], where: float, mask: int
) -> None:
    """Anywhere in a LiDAR shard (pages, page headers, footer), a flipped byte gives the same
    frames or a DatasetError naming the file: never other points."""
    root, logs, original = flip_dataset
    path = _file(root, LIDAR_COMPONENT)
    data = bytearray(original)
    data[int(where * len(data))] ^= mask
    path.write_bytes(bytes(data))
    try:
        ds = Dataset.open(root)
        for i, source in enumerate(logs[0].frames):
            assert_frames_equal(ds.frame(i), source)
    except DatasetError as e:
        assert str(e).startswith(f"{path}: "), e
    finally:
        path.write_bytes(original)


def test_flipped_page_header_bytes_are_caught(
    flip_dataset: tuple[Path, list[Log], bytes],
) -> None:
    """Page headers are outside the pages' checksums: a flipped value count there can still
    decode (to lists a few points short), which the footer's value counts catch."""
    root, logs, original = flip_dataset
    path = _file(root, LIDAR_COMPONENT)
    metadata = pq.ParquetFile(path).metadata
    starts = [
        metadata.row_group(g).column(i).data_page_offset
        for g in range(metadata.num_row_groups)
        for i in range(metadata.num_columns)
    ]
    try:
        for offset in (start + k for start in starts for k in range(32)):
            data = bytearray(original)
            data[offset] ^= 0x10
            path.write_bytes(bytes(data))
            try:
                ds = Dataset.open(root)
                for i, source in enumerate(logs[0].frames):
                    assert_frames_equal(ds.frame(i), source)
                summary = summarize(root)["lidar"][LIDAR]
                assert summary["points_per_scan"] == _points_per_scan(logs), offset
            except DatasetError as e:
                assert str(e).startswith(f"{path}: "), e
    finally:
        path.write_bytes(original)


def _points_per_scan(logs: list[Log]) -> dict[str, float]:
    counts = np.array([len(f.lidar[LIDAR]) for f in all_frames(logs)])
    return {"min": int(counts.min()), "mean": float(counts.mean()), "max": int(counts.max())}


def test_a_file_cut_in_place_while_open_is_an_error_not_a_crash(dataset_path: Path) -> None:
    """Files are read through a memory map: touching pages a file lost since it was mapped
    would kill the process (SIGBUS), so a read first compares the file's size with the map's."""
    ds = Dataset.open(dataset_path)
    ds.frame(0)  # maps the LiDAR shard
    path = _file(dataset_path, LIDAR_COMPONENT)
    with open(path, "r+b") as f:  # what `cp other.parquet path` does first
        f.truncate(path.stat().st_size // 2)
    with pytest.raises(DatasetError, match=rf"^{path}: .*the file changed while being read"):
        ds.frame(len(ds) - 1 if len(ds) < 5 else 4)


def test_files_without_checksums_still_read(
    tmp_path: Path, logs: list[Log], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A dataset written before checksums (no page CRCs, no footer hashes in its manifest)
    reads as before: pyarrow verifies only the pages that carry a checksum."""
    real_writer = pq.ParquetWriter

    def old_writer(*args: object, **kwargs: object) -> pq.ParquetWriter:
        kwargs["write_page_checksum"] = False
        return real_writer(*args, **kwargs)

    monkeypatch.setattr(parquet_file.pq, "ParquetWriter", old_writer)
    monkeypatch.setattr(parquet_file.parquet_read, "footer_sha256", lambda path: None)
    root = tmp_path / "old"
    write_dataset(root, logs)
    monkeypatch.undo()
    assert "footer_sha256" not in (root / "manifest.json").read_text()
    ds = Dataset.open(root)
    for i, frame in enumerate(all_frames(logs)):
        assert_frames_equal(ds.frame(i), frame)
    assert summarize(root)["num_frames"] == 10
    # without checksums a flipped data byte goes unnoticed: what the checksums are for
    path = _file(root, LIDAR_COMPONENT)
    _flip(path, _page_byte(path, "x"))
    ds = Dataset.open(root)
    same = [
        np.array_equal(ds.frame(i).lidar[LIDAR].x, logs[0].frames[i].lidar[LIDAR].x)
        for i in range(4)  # row group 0
    ]
    assert not all(same)


def test_new_files_carry_checksums_and_footer_hashes(dataset_path: Path) -> None:
    manifest = json.loads((dataset_path / "manifest.json").read_text())
    records = [f for files in manifest["components"].values() for f in files]
    assert records and all(len(f["footer_sha256"]) == 64 for f in records)


# ---------------------------------------------------------------- 2. NaN/inf points in the writer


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


def test_write_json_refuses_nan_naming_the_key_path(tmp_path: Path) -> None:
    path = tmp_path / "manifest.json"
    record = {"provenance": {"spec": {"target_elevations_deg": [math.nan, 1.0]}}}
    with pytest.raises(GsfError) as caught:
        write_json(path, record)
    assert str(caught.value) == (
        f"{path}: provenance.spec.target_elevations_deg[0] is NaN; expected a finite number"
    )
    with pytest.raises(GsfError, match=r"\[1\]\.b is -inf"):
        write_json(path, [1, {"a": 2.0, "b": -math.inf}])
    assert not path.exists() and not list(tmp_path.iterdir())  # nothing written, no temp file


def test_finalize_with_nan_provenance_writes_nothing(tmp_path: Path, logs: list[Log]) -> None:
    write_shard(tmp_path, "part-00000", log_components(logs[0]))
    provenance = {"spec": {"target_elevations_deg": [math.nan]}}
    with pytest.raises(GsfError) as caught:
        finalize(tmp_path, ["part-00000"], sensors=SENSORS, provenance=provenance)
    assert str(caught.value) == (
        f"{tmp_path / 'manifest.json'}: provenance.spec.target_elevations_deg[0] is NaN; "
        "expected a finite number"
    )
    sensors = {"lidar": {LIDAR: {"range_m": math.inf}}, "camera": {CAMERA: {}}}
    with pytest.raises(GsfError, match=rf"sensors\.lidar\.{LIDAR}\.range_m is inf"):
        finalize(tmp_path, ["part-00000"], sensors=sensors, provenance={})
    assert not (tmp_path / "manifest.json").exists()
    assert not (tmp_path / "calibration.parquet").exists()


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_hand_edited_manifest_with_nan_is_an_error(dataset_path: Path, token: str) -> None:
    path = dataset_path / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["provenance"]["seed"] = 0.5
    path.write_text(json.dumps(manifest, indent=2).replace("0.5", token))
    name = {"NaN": "NaN", "Infinity": "inf", "-Infinity": "-inf"}[token]
    with pytest.raises(DatasetError, match=f"^{path}: provenance.seed is {name}; expected"):
        Dataset.open(dataset_path)
    result = CliRunner().invoke(main, ["validate", str(dataset_path)])
    assert result.exit_code == 1 and f"{path}: provenance.seed is {name}" in result.output


def test_strict_loads_accepts_ordinary_json() -> None:
    assert strict_json.loads('{"a": [1.5, "NaN"]}', "x.json") == {"a": [1.5, "NaN"]}


# ---------------------------------------------------------------- 4. counts from the shards


def _edit_manifest(root: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest, indent=2))


def test_hand_edited_num_frames_is_an_error_naming_both(dataset_path: Path) -> None:
    _edit_manifest(dataset_path, lambda m: m.update(num_frames=12))
    source = dataset_path / "manifest.json"
    message = f"^{source}: num_frames is 12 but its shards hold 10 frames"
    with pytest.raises(DatasetError, match=message):
        Dataset.open(dataset_path)
    result = CliRunner().invoke(main, ["info", str(dataset_path)])
    assert result.exit_code == 1 and "num_frames is 12 but its shards hold 10" in result.output
    assert any("num_frames 12; expected 10" in e for e in _validate_errors(dataset_path))


def test_consistently_edited_counts_are_caught_by_the_footer(dataset_path: Path) -> None:
    """num_frames, splits, shard rows and file rows all edited to agree: the Parquet footers
    still count the real rows."""

    def edit(m: dict[str, Any]) -> None:
        m["num_frames"], m["splits"]["train"] = 11, 6
        m["shards"][0]["rows"] = 6
        for name, files in m["components"].items():
            if name not in ("boxes", "calibration"):
                files[0]["rows"] = 6

    _edit_manifest(dataset_path, edit)
    frames = _file(dataset_path, "frames")
    with pytest.raises(DatasetError, match=rf"^{frames}: the Parquet footer lists 5 rows .*6"):
        summarize(dataset_path)
    with pytest.raises(DatasetError, match=r"lists 5 rows .* expected 6"):
        Dataset.open(dataset_path).frame(0)


def test_hand_edited_splits_are_an_error_in_info(dataset_path: Path) -> None:
    _edit_manifest(dataset_path, lambda m: m.update(splits={"train": 3, "val": 7}))
    with pytest.raises(DatasetError, match=r"splits \{'train': 3, 'val': 7\}; the frames"):
        summarize(dataset_path)


def test_derived_dataset_counts_come_from_the_parent_shards(
    dataset_path: Path, tmp_path: Path, logs: list[Log]
) -> None:
    child = tmp_path / "child"
    for i, log in enumerate(logs):
        write_shard(
            child,
            f"part-0000{i}",
            {
                "boxes": log_components(log)["boxes"],
                "calibration": calibration_table(log.log_id, log.calibration),
            },
        )
    finalize(child, ["part-00000", "part-00001"], sensors={}, provenance={}, parent=dataset_path)
    assert summarize(child)["num_frames"] == 10
    _edit_manifest(child, lambda m: m.update(num_frames=9))
    with pytest.raises(DatasetError, match="num_frames is 9 but its shards hold 10"):
        summarize(child)


def _validate_errors(root: Path) -> tuple[str, ...]:
    from gsf_data.store.validate import validate

    return validate(root).errors
