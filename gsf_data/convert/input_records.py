"""convert's staged record of each input, keyed by the input's identity, never by its position.

`_staging/convert/input-IIIII.json` holds {"identity": ..., "result": ...}: the identity of
the input being converted as shard prefix IIIII (`jobs.input_identity`: path, size, mtime,
content fingerprint; with its kind, topic map and labels file), written before any of its
shards, and once the input is done its `InputResult`. A rerun reuses an input's shards only
under the same identity: the result when every shard it lists is committed, else the shards
committed so far (conversion is deterministic, so the next ones follow on). Under another
identity (the file at that path was replaced, or another input took that place) everything
staged under the prefix is removed first, so no shard of the old input survives.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gsf_data.jobs.writing_job import uncommitted_shards
from gsf_data.store.atomic import write_json
from gsf_data.store.staging import STAGING_DIR

RECORDS_DIR = "convert"  # under _staging/


@dataclass
class InputResult:
    """What a job did with one input (its record's "result"; the manifest's provenance lists
    them under "results", so a rerun of a finished conversion reports what the first did)."""

    index: int
    path: str
    log_id: str
    shards: list[str] = field(default_factory=list)
    frames: int = 0
    error: str | None = None
    misses: dict[str, int] = field(default_factory=dict)
    skipped: list[list[str]] = field(default_factory=list)
    invalid_points: int = 0
    identity_poses: bool = False
    sensors: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    missing_files: list[str] = field(default_factory=list)
    labels_without_frame: int = 0
    notes: list[str] = field(default_factory=list)  # what a source checked, one line each

    @staticmethod
    def from_json(data: Any) -> InputResult | None:
        """The result a record or a manifest holds; None for one this version cannot read."""
        try:
            return InputResult(**data)
        except TypeError:
            return None


def record_path(root: Path, index: int) -> Path:
    """The record of the input converted as shard prefix `index`."""
    return Path(root) / STAGING_DIR / RECORDS_DIR / f"input-{index:05d}.json"


def _read(root: Path, index: int) -> dict[str, Any] | None:
    try:
        data = json.loads(record_path(root, index).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def prepare_input(root: Path, index: int, identity: dict[str, Any]) -> bool:
    """Make the staging of prefix `index` that of the input `identity`; True when what was
    staged there was another input's (or nothing), and has been removed."""
    record = _read(root, index)
    if record is not None and record.get("identity") == identity:
        return False
    remove_input_shards(root, index)
    write_json(record_path(root, index), {"identity": identity, "result": None})
    return True


def remove_input_shards(root: Path, index: int) -> None:
    """Remove every file of the shards of prefix `index`: component files, staged calibration
    and commit records (a commit record first, so a crash midway leaves no committed shard
    with missing files)."""
    prefix = f"part-{index:05d}-"
    commits = Path(root) / STAGING_DIR / "commits"
    for path in sorted(commits.glob(f"{prefix}*")) if commits.is_dir() else []:
        path.unlink(missing_ok=True)
    for path in Path(root).rglob(f"{prefix}*"):
        if path.is_file():
            path.unlink(missing_ok=True)


def write_result(root: Path, identity: dict[str, Any], result: InputResult) -> None:
    """Record that the input `identity` is done, with `result`."""
    write_json(record_path(root, result.index), {"identity": identity, "result": asdict(result)})


def load_result(root: Path, index: int, identity: dict[str, Any]) -> InputResult | None:
    """The result of input `identity` at prefix `index` if it is done and all its shards are
    committed; else None."""
    record = _read(root, index)
    if record is None or record.get("identity") != identity or record.get("result") is None:
        return None
    result = InputResult.from_json(record["result"])
    if result is None or uncommitted_shards(root, result.shards):
        return None
    return result
