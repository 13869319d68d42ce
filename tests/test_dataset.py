"""Reading: random access, selection of components, caching, and clear errors."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from dataset_factory import CAMERA, LIDAR, Log, all_frames, assert_frames_equal

from gsf_data.errors import DatasetError
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import file_sha256
from gsf_data.store.parquet_read import footer_sha256


def test_components_asked_for_only(dataset_path: Path, logs: list[Log]) -> None:
    ds = Dataset.open(dataset_path)
    frame = ds.frame(3, components=["boxes"])
    assert frame.lidar == {} and frame.camera == {} and frame.boxes is not None
    assert_frames_equal(frame, all_frames(logs)[3], components=["boxes"])
    assert sorted(frame.calibration) == [CAMERA, LIDAR]
    assert ds.frame(-1).frame_id == 4 and ds.frame(-1).log_id == "log-b"
    with pytest.raises(IndexError):
        ds.frame(10)
    with pytest.raises(DatasetError, match=r"no component 'lidar/other'.*available"):
        ds.frame(0, components=["lidar/other"])


def test_iter_frames_by_split(dataset_path: Path, logs: list[Log]) -> None:
    ds = Dataset.open(dataset_path)
    val = list(ds.iter_frames(split="val"))
    assert [(f.log_id, f.frame_id) for f in val] == [("log-b", i) for i in range(5)]
    for read, source in zip(val, logs[1].frames, strict=True):
        assert_frames_equal(read, source)
    np.testing.assert_array_equal(ds.frame_indices("train"), np.arange(5))
    with pytest.raises(DatasetError, match="no split 'test'"):
        list(ds.iter_frames(split="test"))


def test_sequential_iteration_reads_each_row_group_once(
    dataset_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reads: list[str] = []
    real = pq.ParquetFile.read_row_group

    def counting(self: pq.ParquetFile, i: int, *args: object, **kwargs: object) -> object:
        reads.append(self.schema_arrow.names[3])  # tells the components apart
        return real(self, i, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "read_row_group", counting)
    ds = Dataset.open(dataset_path)
    frames = list(ds.iter_frames(components=[f"lidar/{LIDAR}", "boxes"]))
    assert len(frames) == 10
    # 2 shards x 2 row groups (5 frames, 4 per group) of a sensor; one of the small frames rows
    assert reads.count("split") == 2  # frames
    assert reads.count("x") == 4  # lidar
    assert reads.count("category") == sum(
        pq.ParquetFile(dataset_path / "boxes" / f"part-0000{s}.parquet").num_row_groups
        for s in (0, 1)
    )
    ds.frame(2, components=[f"lidar/{LIDAR}"])
    assert reads.count("x") == 5  # random access rereads just one row group
    assert reads.count("split") == 2  # the frames rows it needs are still decoded


def test_read_component_and_calibration(dataset_path: Path, logs: list[Log]) -> None:
    ds = Dataset.open(dataset_path)
    boxes = ds.read_component("boxes")
    assert boxes.num_rows == sum(len(f.boxes) for f in all_frames(logs))
    assert ds.read_component("frames", columns=["frame_id"]).column_names == ["frame_id"]
    assert ds.read_component("calibration").num_rows == 4
    cal = ds.calibration("log-a")[CAMERA]
    np.testing.assert_array_equal(cal.K, logs[0].calibration[1].K)
    with pytest.raises(DatasetError, match="no calibration for log 'nope'"):
        ds.calibration("nope")


def test_pickles_without_caches(dataset_path: Path, logs: list[Log]) -> None:
    ds = Dataset.open(dataset_path)
    ds.frame(0)
    clone = pickle.loads(pickle.dumps(ds))
    assert_frames_equal(clone.frame(6), all_frames(logs)[6])


def test_open_errors(tmp_path: Path, dataset_path: Path) -> None:
    with pytest.raises(DatasetError, match="absent: does not exist; expected a gsf dataset"):
        Dataset.open(tmp_path / "absent")
    (tmp_path / "a_file").write_text("")
    with pytest.raises(DatasetError, match="a_file: not a directory; expected a gsf dataset"):
        Dataset.open(tmp_path / "a_file")
    with pytest.raises(DatasetError, match="no manifest"):
        Dataset.open(tmp_path)
    manifest = json.loads((dataset_path / "manifest.json").read_text())
    manifest["version"] = 2
    (dataset_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="version 2 is not supported"):
        Dataset.open(dataset_path)


def test_missing_and_resized_files_are_named(dataset_path: Path) -> None:
    camera = dataset_path / "camera" / CAMERA / "part-00001.parquet"
    data = camera.read_bytes()
    camera.unlink()
    with pytest.raises(DatasetError, match=f"{camera}: missing"):
        Dataset.open(dataset_path)
    camera.write_bytes(data[:-10])
    with pytest.raises(DatasetError, match=f"{camera}: {len(data) - 10} bytes; expected"):
        Dataset.open(dataset_path)


def _swap_in(dataset_path: Path, component: str, shard: int, source: Path) -> Path:
    """Replace a shard file and patch the manifest so only key checks can catch it."""
    target = dataset_path / component / f"part-0000{shard}.parquet"
    shutil.copyfile(source, target)
    manifest = json.loads((dataset_path / "manifest.json").read_text())
    entry = manifest["components"][component][shard]
    entry["bytes"], entry["sha256"] = target.stat().st_size, file_sha256(target)
    entry["footer_sha256"] = footer_sha256(target)
    (dataset_path / "manifest.json").write_text(json.dumps(manifest))
    return target


def test_misaligned_shard_is_named_on_read(dataset_path: Path) -> None:
    lidar = dataset_path / "lidar" / LIDAR
    target = _swap_in(dataset_path, f"lidar/{LIDAR}", 0, lidar / "part-00001.parquet")
    ds = Dataset.open(dataset_path)
    with pytest.raises(DatasetError, match=rf"{target}: row 0 is frame \('log-b', 0\)"):
        ds.frame(0)
    assert ds.frame(0, components=["boxes"]).log_id == "log-a"  # other components still read


def test_corrupt_parquet_is_named(dataset_path: Path) -> None:
    boxes = dataset_path / "boxes" / "part-00000.parquet"
    size = boxes.stat().st_size
    boxes.write_bytes(b"\0" * size)
    ds = Dataset.open(dataset_path)  # same size: only reading can tell
    with pytest.raises(DatasetError, match=f"{boxes}: cannot read Parquet"):
        ds.frame(0)


def test_bounded_open_files(
    dataset_path: Path, logs: list[Log], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("gsf_data.store.dataset._OPEN_FILES", 2)
    ds = Dataset.open(dataset_path)
    for read, source in zip(ds.iter_frames(), all_frames(logs), strict=True):
        assert_frames_equal(read, source)
    assert len(ds._files) == 2
