"""Faults the store must catch: nothing lost, nothing silently wrong (issue #16).

Damaged files (a flipped byte in a page or in a footer) are a DatasetError naming the file at
the first read, in the reader, every command and training; files written before checksums
still read. The writer's point check is in test_faults_points.py, strict JSON and the
manifest's counts in test_faults_manifest.py.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from dataset_factory import (
    CAMERA,
    LIDAR,
    Log,
    all_frames,
    assert_frames_equal,
    make_logs,
    write_dataset,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsf_data.cli import main
from gsf_data.errors import DatasetError
from gsf_data.store import parquet_file
from gsf_data.store.dataset import Dataset
from gsf_data.store.info import summarize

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
