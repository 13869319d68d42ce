"""manifest.json: round trip and one clear error for each way it can be wrong."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from gsf_data.errors import DatasetError
from gsf_data.store.manifest import FileRecord, Manifest, ShardEntry, file_sha256


def sample_manifest() -> Manifest:
    return Manifest(
        parent="../parent",
        sensors={"lidar": {"lidar_top": {"beams": 64}}, "camera": {}},
        splits={"train": 3},
        num_frames=3,
        shards=(ShardEntry("part-00000", 3, ("log-a",)),),
        components={"frames": (FileRecord("frames/part-00000.parquet", 3, 10, "ab" * 32),)},
        provenance={"command": "test", "seed": 1},
    )


def test_round_trip(tmp_path: Path) -> None:
    manifest = sample_manifest()
    manifest.save(tmp_path)
    assert Manifest.load(tmp_path) == manifest
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[]", "expected a JSON object"),
        ('{"format": "other", "version": 1}', "format is 'other'"),
        ('{"format": "gsf-dataset", "version": 99}', "version 99 is not supported"),
        ('{"format": "gsf-dataset", "version": 1, "splits": {}}', "missing field 'shards'"),
    ],
)
def test_invalid_manifest_names_the_file(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "manifest.json").write_text(text)
    with pytest.raises(DatasetError, match=message) as info:
        Manifest.load(tmp_path)
    assert str(tmp_path / "manifest.json") in str(info.value)


def test_bad_field_type(tmp_path: Path) -> None:
    data = sample_manifest().to_json()
    data["num_frames"] = -1
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="'num_frames' must be a non-negative integer"):
        Manifest.load(tmp_path)
    data["num_frames"] = "abc"  # JSON's names, as the person who edited the file sees them
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="'num_frames' must be an integer, got a string \"abc\""):
        Manifest.load(tmp_path)
    data["num_frames"] = None
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"'num_frames' must be an integer, got null$"):
        Manifest.load(tmp_path)


def test_missing_manifest(tmp_path: Path) -> None:
    (tmp_path / "_staging").mkdir()
    with pytest.raises(DatasetError, match=r"no manifest.*not finalized"):
        Manifest.load(tmp_path)


def test_file_sha256_streams(tmp_path: Path) -> None:
    path = tmp_path / "blob"
    data = bytes(range(256)) * 1000
    path.write_bytes(data)
    assert file_sha256(path, chunk_bytes=1000) == hashlib.sha256(data).hexdigest()
