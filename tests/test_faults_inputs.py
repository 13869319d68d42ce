"""Bad inputs through `gsf-data convert` as a user meets them: the true cause, not a symptom.

Each case runs the real command line (click's CliRunner on `gsf_data.cli.main`) and expects
exit status 1 and one `error:` line that names the file at fault and the cause (the byte
where a file is cut or damaged, the magic bytes a file has instead, the folder or file a
kind needs), and, where the format allows, the frames before the damage kept in the dataset.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.stream_reader import StreamReader
from real_data import real_file

from gsf_data.cli import main
from gsf_data.convert.export_mcap import export_mcap
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset

FRAMES = 3


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    """A 3-frame synthetic stereo log as an MCAP of small chunks (a frame spans a few)."""
    root = tmp_path_factory.mktemp("faults")
    spec = SynthSpec(logs=1, frames=FRAMES, rig="stereo", image_width=64, image_height=36)
    synthesize(root / "synth", spec, progress=False)
    export_mcap(root / "synth", root / "log.mcap", chunk_size=64 * 1024, progress=False)
    return root / "log.mcap"


def _records(path: Path) -> list[tuple[int, str]]:
    """(byte offset, record type) of every record of an MCAP file."""
    out = []
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        at = 8
        for record in reader.records:
            out.append((at, type(record).__name__))
            at = reader._stream.count
    return out


def _convert(*args: object) -> object:
    return CliRunner().invoke(main, ["convert", *map(str, args)])


def _one_error(result, *needles: str) -> str:
    """The single `error:` line of a failed run, checked to contain every needle."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.output
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def _frames(out: Path) -> int:
    return Dataset.open(out).manifest.num_frames if (out / "manifest.json").exists() else 0


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


# ---- MCAP ------------------------------------------------------------------------------------


def test_zero_byte_file_is_empty_not_unrecognised(tmp_path):
    path = _write(tmp_path / "empty.mcap", b"")
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "file is empty (0 bytes)")
    _one_error(
        _convert(path, "--from", "mcap", "--out", tmp_path / "ds"),
        str(path),
        "file is empty (0 bytes); expected an MCAP file",
    )


def test_png_given_as_mcap_is_not_an_mcap_file(tmp_path):
    png = real_file("kitti/training/image_2/000000.png")
    path = shutil.copy(png, tmp_path / "frame.png")
    _one_error(
        _convert(path, "--from", "mcap", "--out", tmp_path / "ds"),
        str(path),
        "not an MCAP file (magic bytes b'\\x89PNG",
        "a PNG image",
    )


def test_random_bytes_are_not_an_mcap_file(tmp_path):
    path = _write(tmp_path / "noise.mcap", bytes(range(7, 250)) * 4)
    _one_error(_convert(path, "--from", "mcap", "--out", tmp_path / "ds"), "not an MCAP file")
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "not a recognised log")


def test_file_cut_inside_the_magic_bytes(tmp_path):
    path = _write(tmp_path / "cut.mcap", b"\x89MC")
    _one_error(
        _convert(path, "--from", "mcap", "--out", tmp_path / "ds"),
        str(path),
        "truncated inside the magic bytes",
        "at byte 3",
    )


def test_mcap_cut_in_its_header_is_truncated_at_the_header(log, tmp_path):
    path = _write(tmp_path / "cut.mcap", log.read_bytes()[:20])
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "truncated", "at byte 8")


@pytest.mark.parametrize("where", ["first chunk", "record boundary"])
def test_mcap_without_a_complete_chunk_is_truncated_not_without_lidar(log, tmp_path, where):
    records = _records(log)
    first = next(at for at, kind in records if kind == "Chunk")
    cut = first + 100 if where == "first chunk" else first
    path = _write(tmp_path / "cut.mcap", log.read_bytes()[:cut])
    error = _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "truncated")
    assert f"at byte {first}" in error and "PointCloud2" not in error
    assert not (tmp_path / "ds" / "manifest.json").exists()


def test_mcap_cut_mid_chunk_keeps_the_frames_before_it(log, tmp_path):
    chunks = [at for at, kind in _records(log) if kind == "Chunk"]
    cut_chunk = chunks[len(chunks) * 2 // 3]
    path = _write(tmp_path / "cut.mcap", log.read_bytes()[: cut_chunk + 50])
    error = _one_error(
        _convert(path, "--out", tmp_path / "ds"), str(path), "file is truncated", "kept the"
    )
    assert f"at byte {cut_chunk}" in error
    assert 0 < _frames(tmp_path / "ds") < FRAMES


def test_mcap_cut_mid_summary_keeps_every_frame(log, tmp_path):
    records = _records(log)
    summary = next(at for at, kind in records if kind == "Statistics")
    path = _write(tmp_path / "cut.mcap", log.read_bytes()[: summary + 5])
    error = _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "file is truncated")
    assert f"at byte {summary}" in error and f"kept the {FRAMES} frames" in error
    assert _frames(tmp_path / "ds") == FRAMES


def test_mcap_cut_at_many_offsets_is_always_one_error_with_its_byte(log, tmp_path):
    data = log.read_bytes()
    for i, cut in enumerate(range(9, len(data), len(data) // 7)):
        path = _write(tmp_path / f"cut{i}.mcap", data[:cut])
        _one_error(_convert(path, "--out", tmp_path / f"ds{i}"), str(path), "at byte")


def test_mcap_chunk_with_a_damaged_opcode_is_reported_not_skipped(log, tmp_path):
    chunks = [at for at, kind in _records(log) if kind == "Chunk"]
    data = bytearray(log.read_bytes())
    damaged = chunks[len(chunks) // 2]
    data[damaged] = 0x07  # a chunk now reads as a message index record: its messages would vanish
    path = _write(tmp_path / "flipped.mcap", bytes(data))
    error = _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "corrupt record")
    assert f"at byte {damaged}" in error
    assert _frames(tmp_path / "ds") < FRAMES


def test_mcap_summary_crc_mismatch_is_reported_after_every_frame(log, tmp_path):
    records = _records(log)
    data = bytearray(log.read_bytes())
    statistics = next(at for at, kind in records if kind == "Statistics")
    data[statistics + 20] ^= 0x01
    path = _write(tmp_path / "summary.mcap", bytes(data))
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "CRC mismatch", "at byte")
    assert _frames(tmp_path / "ds") == FRAMES


def test_folder_given_as_mcap_file(tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    _one_error(
        _convert(folder, "--from", "mcap", "--out", tmp_path / "ds"),
        str(folder),
        "is a folder; expected an MCAP file",
    )


# ---- ROS 1 bags ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bag() -> Path:
    return real_file("ros1/sick_rms_lms_pointcloud2.bag")


def test_zero_byte_bag(tmp_path):
    path = _write(tmp_path / "empty.bag", b"")
    _one_error(
        _convert(path, "--from", "ros1", "--out", tmp_path / "ds"),
        str(path),
        "file is empty (0 bytes); expected a ROS 1 bag",
    )


def test_bag_of_only_its_magic_is_truncated_at_its_header(bag, tmp_path):
    path = _write(tmp_path / "cut.bag", bag.read_bytes()[:13])
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "truncated", "at byte 13")


def test_bag_cut_before_its_first_chunk_ends_is_truncated_not_without_lidar(bag, tmp_path):
    path = _write(tmp_path / "cut.bag", bag.read_bytes()[:5000])
    error = _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "truncated")
    assert "at byte" in error and "PointCloud2" not in error


def test_bag_cut_mid_way_keeps_the_frames_before_it(bag, tmp_path):
    path = _write(tmp_path / "cut.bag", bag.read_bytes()[: bag.stat().st_size // 2])
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "file is truncated", "at byte")
    assert 0 < _frames(tmp_path / "ds") < 89


def test_bag_whose_index_is_cut_keeps_every_frame(bag, tmp_path):
    path = _write(tmp_path / "cut.bag", bag.read_bytes()[:-100])
    _one_error(_convert(path, "--out", tmp_path / "ds"), str(path), "truncated", "at byte")
    assert _frames(tmp_path / "ds") == 89


def test_bag_whose_index_position_is_damaged_is_read_front_to_back(bag, tmp_path):
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = struct.pack("<Q", len(data) + 12345)  # past the end
    path = _write(tmp_path / "index.bag", bytes(data))
    _one_error(
        _convert(path, "--out", tmp_path / "ds"),
        str(path),
        "corrupt bag header (it places the index at byte",
        "at byte 13",
    )
    assert _frames(tmp_path / "ds") == 89  # every message was before the damage


def test_mcap_given_as_ros1_bag(log, tmp_path):
    _one_error(
        _convert(log, "--from", "ros1", "--out", tmp_path / "ds"),
        str(log),
        "not a ROS 1 bag",
        "an MCAP file",
    )


def test_folder_given_as_ros1_bag(tmp_path):
    folder = tmp_path / "bags"
    folder.mkdir()
    _one_error(
        _convert(folder, "--from", "ros1", "--out", tmp_path / "ds"), str(folder), "metadata.yaml"
    )


# ---- ROS 2 bag folders -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def ros2_bags(log, tmp_path_factory) -> dict[str, Path]:
    """The log as ROS 2 bag folders of sqlite3 and mcap storage."""
    from rosbags.rosbag2 import StoragePlugin
    from test_convert_ros2_bags import _write_bag

    root = tmp_path_factory.mktemp("ros2")
    return {
        "sqlite3": _write_bag(log, root / "sqlite3", StoragePlugin.SQLITE3),
        "mcap": _write_bag(log, root / "mcap", StoragePlugin.MCAP),
    }


def _bag_copy(ros2_bags, storage: str, tmp_path: Path) -> tuple[Path, Path]:
    """A copy of a bag folder and its storage file."""
    folder = shutil.copytree(ros2_bags[storage], tmp_path / f"bag_{storage}")
    (storage_file,) = [p for p in folder.iterdir() if p.name != "metadata.yaml"]
    return folder, storage_file


def test_an_output_inside_around_or_at_an_input_is_refused(log, ros2_bags, tmp_path):
    """An output inside an input folder would become part of that input (whose identity then
    changes with every run), and one holding an input would be written over it."""
    folder, _ = _bag_copy(ros2_bags, "mcap", tmp_path)
    before = sorted(p.name for p in folder.iterdir())
    _one_error(_convert(folder, "--out", folder / "out"), "inside the input")
    assert sorted(p.name for p in folder.iterdir()) == before
    holder = tmp_path / "holder"
    holder.mkdir()
    inside = shutil.copy(log, holder / "log.mcap")
    _one_error(_convert(inside, "--out", holder), f"holds the input {inside}")
    _one_error(_convert(log, "--out", log), "is the input")
    assert sorted(p.name for p in holder.iterdir()) == ["log.mcap"]


def test_file_given_as_ros2_bag_folder(ros2_bags, tmp_path):
    _, db3 = _bag_copy(ros2_bags, "sqlite3", tmp_path)
    error = _one_error(_convert(db3, "--from", "ros2", "--out", tmp_path / "ds"), str(db3))
    assert "ROS 2 bag folder holding metadata.yaml" in error and str(db3.parent) in error


def test_folder_without_metadata_given_as_ros2_bag(tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    _one_error(
        _convert(folder, "--from", "ros2", "--out", tmp_path / "ds"),
        str(folder),
        "folder has no metadata.yaml",
    )


@pytest.mark.parametrize(
    ("metadata", "cause"),
    [
        (os.urandom(64) + b"\xff", "not a ROS 2 bag's metadata"),
        (b"rosbag2_bagfile_information: [1, 2\n", "not valid YAML"),
        (b"something_else: 1\n", "no rosbag2_bagfile_information"),
    ],
)
def test_damaged_metadata_names_metadata_yaml(ros2_bags, tmp_path, metadata, cause):
    folder, _ = _bag_copy(ros2_bags, "sqlite3", tmp_path)
    (folder / "metadata.yaml").write_bytes(metadata)
    _one_error(_convert(folder, "--out", tmp_path / "ds"), str(folder / "metadata.yaml"), cause)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_absent_and_empty_storage_files_are_named(ros2_bags, tmp_path, storage):
    folder, storage_file = _bag_copy(ros2_bags, storage, tmp_path)
    storage_file.write_bytes(b"")
    _one_error(_convert(folder, "--out", tmp_path / "ds"), str(storage_file), "file is empty")
    storage_file.unlink()
    _one_error(_convert(folder, "--out", tmp_path / "ds"), str(storage_file), "absent")


def test_truncated_db3_is_truncated_at_its_byte(ros2_bags, tmp_path):
    folder, db3 = _bag_copy(ros2_bags, "sqlite3", tmp_path)
    size = db3.stat().st_size // 2
    db3.write_bytes(db3.read_bytes()[:size])
    _one_error(
        _convert(folder, "--out", tmp_path / "ds"),
        str(db3),
        "file is truncated (its SQLite header says",
        f"at byte {size}",
    )


def test_truncated_mcap_storage_keeps_the_frames_before_the_cut(ros2_bags, tmp_path):
    folder, storage = _bag_copy(ros2_bags, "mcap", tmp_path)
    storage.write_bytes(storage.read_bytes()[: storage.stat().st_size * 2 // 3])
    _one_error(_convert(folder, "--out", tmp_path / "ds"), str(storage), "truncated", "at byte")
    assert 0 < _frames(tmp_path / "ds") < FRAMES


# ---- KITTI and devkit folders ----------------------------------------------------------------


@pytest.fixture()
def kitti(tmp_path) -> Path:
    root = shutil.copytree(real_file("kitti"), tmp_path / "kitti")
    for path in root.rglob("*"):
        path.chmod(0o755 if path.is_dir() else 0o644)  # the samples are read-only
    return root


def test_file_given_as_kitti_root(log, tmp_path):
    _one_error(
        _convert(log, "--from", "kitti", "--out", tmp_path / "ds"),
        str(log),
        "is a file",
        "KITTI",
    )


def test_empty_kitti_scan(kitti, tmp_path):
    scan = kitti / "training" / "velodyne" / "000000.bin"
    scan.write_bytes(b"")
    _one_error(_convert(kitti, "--out", tmp_path / "ds"), str(scan), "scan is empty", "at byte 0")


def test_cut_kitti_scan_names_the_cut_record(kitti, tmp_path):
    scan = kitti / "training" / "velodyne" / "000000.bin"
    scan.write_bytes(scan.read_bytes()[:1000])
    _one_error(
        _convert(kitti, "--out", tmp_path / "ds"), str(scan), "file is truncated", "at byte 992"
    )


def test_cut_kitti_image(kitti, tmp_path):
    image = kitti / "training" / "image_2" / "000000.png"
    image.write_bytes(image.read_bytes()[:5000])
    _one_error(_convert(kitti, "--out", tmp_path / "ds"), str(image), "cannot decode")


def test_kitti_label_that_is_not_numbers(kitti, tmp_path):
    label = kitti / "training" / "label_2" / "000000.txt"
    label.write_text(
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 x 3.2 -0.65 1.7 46.7 -1.59\n"
    )
    _one_error(_convert(kitti, "--out", tmp_path / "ds"), str(label), "line 1", "at byte 0")


def test_file_given_as_devkit_tables(log, tmp_path):
    _one_error(_convert(log, "--from", "nuscenes", "--out", tmp_path / "ds"), str(log), "is a file")


def test_devkit_table_that_is_not_json(tmp_path):
    tables = shutil.copytree(real_file("lyft"), tmp_path / "lyft")
    (table_dir,) = {p.parent for p in tables.rglob("sample_data.json")}
    (table_dir / "sample_data.json").chmod(0o644)
    (table_dir / "sample_data.json").write_text('[{"token": ')
    _one_error(
        _convert(tables, "--out", tmp_path / "ds"),
        str(table_dir / "sample_data.json"),
        "cannot read devkit table",
    )


def test_devkit_row_without_a_field_names_the_table(tmp_path):
    tables = shutil.copytree(real_file("lyft"), tmp_path / "lyft")
    (table_dir,) = {p.parent for p in tables.rglob("sample_data.json")}
    sample = table_dir / "sample.json"
    rows = json.loads(sample.read_text())
    del rows[0]["scene_token"]
    sample.chmod(0o644)
    sample.write_text(json.dumps(rows))
    _one_error(_convert(tables, "--out", tmp_path / "ds"), str(sample), "'scene_token'")
