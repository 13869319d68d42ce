"""Finishing a dataset: committed shards in, calibration.parquet and manifest.json out.

`finalize` checks the shards against each other (and a derived dataset's against its parent),
merges the staged calibration, writes `manifest.json` last and removes `_staging/`. A crash
before the manifest is in place leaves the previous manifest (or none) untouched.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store import component as comp
from gsf_data.store import strict_json
from gsf_data.store.calibration import merge_staged
from gsf_data.store.dataset import Dataset
from gsf_data.store.keys import (
    FrameKeys,
    check_aligned,
    check_grouped,
    check_unique,
    frame_positions,
)
from gsf_data.store.manifest import (
    MANIFEST_FILE,
    FileRecord,
    Manifest,
    ShardEntry,
    manifest_sha256,
)
from gsf_data.store.manifest_checks import expected_resolved, levels
from gsf_data.store.parquet_file import read_parquet, write_parquet
from gsf_data.store.parquet_read import read_table
from gsf_data.store.shard import ShardRecord, committed_shard
from gsf_data.store.staging import STAGING_DIR, commit_path


def finalize(
    root: Path | str,
    shard_names: Sequence[str],
    *,
    sensors: Mapping[str, Mapping[str, Mapping[str, Any]]],
    provenance: Mapping[str, Any],
    parent: Path | str | None = None,
) -> Manifest:
    """Turn committed shards into a dataset: calibration.parquet, then manifest.json, last.

    shard_names: every shard, in dataset order; each must be committed (DatasetError naming
    the first that is not). sensors: {"lidar": {name: info}, "camera": {name: info}}; for a
    derived dataset it is laid over the parent's, and sensors of written components that it
    omits are added with empty info. provenance: free-form JSON; "gsf_version" and
    "created_at" are filled in when absent. parent: the parent dataset of a derived dataset,
    whose shard names and frame keys this one must match.
    """
    root = Path(root)
    if len(set(shard_names)) != len(shard_names) or not shard_names:
        raise DatasetError(f"{root}: finalize needs distinct shard names, got {list(shard_names)}")
    # checked before anything is written: a NaN here must not leave half a dataset
    full_provenance = _provenance(root, provenance, sensors)
    records = []
    for name in shard_names:
        comp.check_name(name, "shard")
        record = committed_shard(root, name)
        if record is None:
            raise DatasetError(
                f"{commit_path(root, name)}: shard {name!r} is not committed (never written, "
                "interrupted, or its files changed); expected write_shard to have completed"
            )
        records.append(record)

    names = set(records[0].files)
    for record in records[1:]:
        if set(record.files) != names:
            raise DatasetError(
                f"{root}: shard {record.name!r} has components {sorted(record.files)} but "
                f"shard {records[0].name!r} has {sorted(names)}; expected every shard to hold "
                "the same components"
            )

    parent_ds = None if parent is None else Dataset.open(parent)
    if parent_ds is None:
        if comp.FRAMES not in names:
            raise DatasetError(
                f"{root}: no 'frames' component and no parent; expected every shard of a "
                "dataset without a parent to hold frames"
            )
    elif parent_ds.shard_names != tuple(shard_names):
        raise DatasetError(
            f"{root}: shards {list(shard_names)} differ from those of the parent "
            f"{parent_ds.root} {list(parent_ds.shard_names)}; expected a derived dataset to "
            "have the parent's shards"
        )

    if comp.FRAMES in names:
        shards, splits = _frames_summary(root, records)
    else:
        assert parent_ds is not None
        shards, splits = parent_ds.manifest.shards, dict(parent_ds.manifest.splits)
    if parent_ds is not None:
        _check_against_parent(root, records, parent_ds)

    components: dict[str, tuple[FileRecord, ...]] = {}
    # a resumed run's older staged files may predate a column: fill it in by component
    staged = [
        read_table(root / r.calibration.path, component=comp.CALIBRATION)
        for r in records
        if r.calibration
    ]
    if staged:
        table = merge_staged(staged, f"{root / STAGING_DIR / 'calibration'}")
        components[comp.CALIBRATION] = (write_parquet(root, comp.CALIBRATION_FILE, table, None),)
    for name in _component_order(names):
        components[name] = tuple(r.files[name] for r in records)

    parent_path = (
        None if parent_ds is None else Path(os.path.relpath(parent_ds.root, root.absolute()))
    )
    manifest = Manifest(
        resolved=expected_resolved(levels(root, components, parent_ds)),
        parent=None if parent_path is None else parent_path.as_posix(),
        parent_sha256=None if parent_ds is None else manifest_sha256(parent_ds.root),
        sensors=_merged_sensors(root, sensors, names, parent_ds),
        splits=splits,
        num_frames=sum(splits.values()),
        shards=shards,
        components=components,
        provenance=full_provenance,
    )
    manifest.save(root)
    shutil.rmtree(root / STAGING_DIR, ignore_errors=True)
    return manifest


def _frames_summary(
    root: Path, records: Sequence[ShardRecord]
) -> tuple[tuple[ShardEntry, ...], dict[str, int]]:
    """(The manifest's shard entries, frames per split sorted by split) of the frames shards;
    DatasetError where a frame is in two shards."""
    shards = []
    splits: dict[str, int] = {}
    all_keys = []
    for record in records:
        path = root / record.files[comp.FRAMES].path
        table = read_parquet(path, ["log_id", "frame_id", "split"])
        keys = FrameKeys.of(table)
        all_keys.append(keys)
        shards.append(ShardEntry(name=record.name, rows=table.num_rows, log_ids=keys.log_ids()))
        for split, count in zip(
            *np.unique(arrays.to_objects(table.column("split")), return_counts=True),
            strict=True,
        ):
            splits[str(split)] = splits.get(str(split), 0) + int(count)
    merged = FrameKeys(
        log_id=np.concatenate([k.log_id for k in all_keys]),
        frame_id=np.concatenate([k.frame_id for k in all_keys]),
    )
    check_unique(merged, f"{root}: frames of shards {[r.name for r in records]}")
    return tuple(shards), dict(sorted(splits.items()))


def _check_against_parent(root: Path, records: Sequence[ShardRecord], parent: Dataset) -> None:
    for i, record in enumerate(records):
        reference = parent.shard_frame_keys(i)
        against = f"the parent's frames shard {record.name!r} ({parent.root})"
        for name, f in record.files.items():
            path = root / f.path
            keys = FrameKeys.of(read_parquet(path, ["log_id", "frame_id"]))
            if comp.is_per_frame(name):
                check_aligned(reference, keys, str(path), against)
            else:
                check_grouped(frame_positions(reference, keys, str(path), against), keys, str(path))


def _component_order(names: set[str]) -> list[str]:
    fixed = [n for n in (comp.FRAMES, *comp.PER_OBJECT) if n in names]
    return fixed + sorted(n for n in names if comp.sensor_kind(n) is not None)


def _merged_sensors(
    root: Path,
    sensors: Mapping[str, Mapping[str, Mapping[str, Any]]],
    names: set[str],
    parent: Dataset | None,
) -> dict[str, dict[str, dict[str, Any]]]:
    unknown = set(sensors) - set(comp.SENSOR_KINDS)
    if unknown:
        raise DatasetError(f"{root}: sensors has kinds {sorted(unknown)}; expected lidar, camera")
    merged: dict[str, dict[str, dict[str, Any]]] = {
        kind: dict(parent.manifest.sensors.get(kind, {})) if parent is not None else {}
        for kind in comp.SENSOR_KINDS
    }
    for kind, entries in sensors.items():
        for name, info in entries.items():
            comp.check_name(name, f"{kind} sensor")
            merged[kind][name] = dict(info)
    available = set(names) | (set(parent.components) if parent is not None else set())
    for kind in comp.SENSOR_KINDS:
        for name in merged[kind]:
            if f"{kind}/{name}" not in available:
                raise DatasetError(
                    f"{root}: sensor {kind}/{name} is declared but no shard (nor the parent) "
                    f"holds component '{kind}/{name}'"
                )
    for name in names:
        written_kind = comp.sensor_kind(name)
        if written_kind is not None:
            merged[written_kind].setdefault(comp.sensor_name(name), {})
    return {kind: dict(sorted(entries.items())) for kind, entries in merged.items()}


def _provenance(
    root: Path,
    provenance: Mapping[str, Any],
    sensors: Mapping[str, Mapping[str, Mapping[str, Any]]],
) -> dict[str, Any]:
    """`provenance` with `gsf_version` and `created_at` filled in; DatasetError unless it is
    JSON, GsfError naming the manifest and the key path of a NaN or inf in it or in the
    sensors' info (the manifest is strict JSON)."""
    result = dict(provenance)
    if "gsf_version" not in result:
        try:
            result["gsf_version"] = importlib.metadata.version("gsf")
        except importlib.metadata.PackageNotFoundError:
            result["gsf_version"] = "unknown"
    result.setdefault(
        "created_at", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    )
    try:
        plain = {kind: {n: dict(i) for n, i in e.items()} for kind, e in sensors.items()}
        strict_json.dumps({"sensors": plain, "provenance": result}, str(root / MANIFEST_FILE))
    except TypeError as e:
        raise DatasetError(f"provenance must be JSON-serialisable ({e})") from None
    return result
