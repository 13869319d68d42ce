"""A shard: the same frames' file of every component, and the commit record that makes it done.

`write_shard` writes a whole shard at once (`ShardStream` batch by batch); both start with
`start_shard` and end with `commit_shard`, which stages the shard's calibration and writes its
commit record last, so a shard is either committed with complete files or must be rewritten.
`committed_shard` reads the record back, which is how a rerun skips finished shards. Nothing
is kept in memory between calls, so shards can be written by any number of processes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store import component as comp
from gsf_data.store import strict_json
from gsf_data.store.atomic import write_json
from gsf_data.store.calibration import check_unique as check_calibration_unique
from gsf_data.store.conform import conform_component
from gsf_data.store.keys import (
    FrameKeys,
    check_aligned,
    check_unique,
    count_distinct,
    frame_positions,
)
from gsf_data.store.manifest import FileRecord
from gsf_data.store.parquet_file import write_parquet
from gsf_data.store.staging import STAGING_DIR, commit_path, staged_calibration_path

# Four frames per row group keeps one frame of a sensor a cheap read while row groups stay
# large enough for columnar compression of the list columns.
FRAMES_PER_ROW_GROUP = 4
# The rows of the frames and per-object components are small (~100 bytes), so their row groups
# span more frames: whole-component reads (a dataset's frame keys on open, evaluation over a
# test set) pay per row group and page, and one frame's rows stay a cheap read.
FRAMES_PER_SMALL_ROW_GROUP = 64
# Per-object rows without frames to align to (a derived shard of boxes or visibility only) are
# grouped by this many rows.
BOX_ROWS_PER_ROW_GROUP = 1024


@dataclass(frozen=True)
class ShardRecord:
    """What a committed shard holds.

    rows: frames in the shard (None for a shard of per-object components only); log_ids: its
    logs in order; files: component -> its final file; calibration: the staged calibration
    rows, if any.
    """

    name: str
    rows: int | None
    log_ids: tuple[str, ...]
    files: dict[str, FileRecord]
    calibration: FileRecord | None

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rows": self.rows,
            "log_ids": list(self.log_ids),
            "files": {name: f.to_json() for name, f in self.files.items()},
            "calibration": None if self.calibration is None else self.calibration.to_json(),
        }

    @staticmethod
    def from_json(data: Any, where: str) -> ShardRecord:
        if not isinstance(data, dict):
            raise DatasetError(f"{where}: expected a JSON object")
        try:
            rows = data["rows"]
            files = {
                name: FileRecord.from_json(f, f"{where}: files.{name}")
                for name, f in data["files"].items()
            }
            calibration = data["calibration"]
            return ShardRecord(
                name=str(data["name"]),
                rows=None if rows is None else int(rows),
                log_ids=tuple(str(x) for x in data["log_ids"]),
                files=files,
                calibration=(
                    None
                    if calibration is None
                    else FileRecord.from_json(calibration, f"{where}: calibration")
                ),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise DatasetError(f"{where}: malformed commit record ({e!r})") from None


def shard_name(index: int) -> str:
    """The conventional name of shard `index`: "part-00000", "part-00001", ..."""
    if index < 0:
        raise ValueError(f"shard index must be >= 0, got {index}")
    return f"part-{index:05d}"


def start_shard(root: Path, shard: str) -> None:
    """Prepare to (re)write shard `shard`: mark the write in progress and retract its commit."""
    # _staging/ marks a write in progress (Manifest.load says so) until finalize removes it.
    (root / STAGING_DIR).mkdir(parents=True, exist_ok=True)
    # A stale record must not vouch for files that are about to be replaced.
    with contextlib.suppress(FileNotFoundError):
        commit_path(root, shard).unlink()


def commit_shard(
    root: Path,
    shard: str,
    *,
    rows: int | None,
    log_ids: tuple[str, ...],
    files: dict[str, FileRecord],
    calibration: pa.Table | None,
) -> ShardRecord:
    """Commit shard `shard` whose component `files` are already in place under final names.

    calibration: the shard's calibration rows, conformed and checked, staged for `finalize`
    (or None). The commit record is written last and atomically: once it exists the shard is
    done, and until then a rerun rewrites it.
    """
    staged = (
        None
        if calibration is None
        else write_parquet(root, staged_calibration_path(shard), calibration, None)
    )
    record = ShardRecord(name=shard, rows=rows, log_ids=log_ids, files=files, calibration=staged)
    write_json(commit_path(root, shard), record.to_json())
    return record


def committed_shard(root: Path | str, shard_name: str) -> ShardRecord | None:
    """The shard's commit record if it is complete and its files are still as recorded.

    Returns None for a shard never written, interrupted, or whose files were since removed or
    changed size: such a shard must be (re)written.
    """
    root = Path(root)
    path = commit_path(root, shard_name)
    try:
        record = ShardRecord.from_json(strict_json.loads(path.read_text(), str(path)), str(path))
    except (OSError, ValueError):
        return None
    recorded = [*record.files.values()]
    if record.calibration is not None:
        recorded.append(record.calibration)
    for f in recorded:
        try:
            if (root / f.path).stat().st_size != f.bytes:
                return None
        except OSError:
            return None
    return record


def write_shard(
    root: Path | str, shard_name: str, components: Mapping[str, pa.Table]
) -> ShardRecord:
    """Write one shard of each given component, then commit it.

    components: {"frames" | "boxes" | "visibility" | "lidar/<s>" | "camera/<s>" |
    "calibration": table}. Tables are cast to the component schemas (DatasetError naming the
    component and column if that fails); LiDAR points with NaN/inf are dropped and counted in
    `num_invalid_dropped` (`conform_component`). Per-frame tables must hold the frames table's
    (log_id, frame_id) in its order (or, without frames, each other's); per-object tables
    (boxes, visibility) may hold any subset of those frames and are stored grouped by frame in
    frame order (sorted stably if need be). "calibration" holds the rows of this shard's logs.
    Each file goes to a temporary name, is fsynced and renamed into `<component>/<shard>.parquet`;
    the commit record is written last.
    """
    root = Path(root)
    comp.check_name(shard_name, "shard")
    if not components:
        raise DatasetError(f"shard {shard_name!r}: no components given")

    def where(name: str) -> str:
        return f"component {name!r} of shard {shard_name!r}"

    tables: dict[str, pa.Table] = {}
    for name, table in components.items():
        comp.check_component(name)
        tables[name] = conform_component(name, table, where(name))

    per_frame = [n for n in tables if comp.is_per_frame(n)]
    reference = comp.FRAMES if comp.FRAMES in tables else min(per_frame, default=None)
    frame_keys: FrameKeys | None = None
    if reference is not None:
        frame_keys = FrameKeys.of(tables[reference])
        check_unique(frame_keys, where(reference))
        for name in per_frame:
            if name != reference:
                check_aligned(frame_keys, FrameKeys.of(tables[name]), where(name), where(reference))

    object_groups: dict[str, np.ndarray] = {}
    for name in [n for n in tables if comp.is_per_object(n)]:
        tables[name], object_groups[name] = grouped_objects(
            tables[name], frame_keys, where(name), where(reference or "")
        )
    calibration = tables.pop(comp.CALIBRATION, None)
    if calibration is not None:
        check_calibration_unique(calibration, where(comp.CALIBRATION))

    start_shard(root, shard_name)

    files: dict[str, FileRecord] = {}
    for name, table in tables.items():
        if comp.is_per_object(name):
            groups = object_groups[name]
        else:
            per_group = (
                FRAMES_PER_SMALL_ROW_GROUP if comp.has_small_rows(name) else FRAMES_PER_ROW_GROUP
            )
            groups = np.arange(table.num_rows) // per_group
        files[name] = write_parquet(root, comp.shard_file(name, shard_name), table, groups)

    if frame_keys is not None:
        log_ids = frame_keys.log_ids()
    else:
        log_ids = tuple(
            dict.fromkeys(log for t in tables.values() for log in FrameKeys.of(t).log_ids())
        )
    return commit_shard(
        root,
        shard_name,
        rows=None if frame_keys is None else len(frame_keys),
        log_ids=log_ids,
        files=files,
        calibration=calibration,
    )


def grouped_objects(
    table: pa.Table, frame_keys: FrameKeys | None, where: str, against: str
) -> tuple[pa.Table, np.ndarray]:
    """Per-object rows sorted stably into frame order, and each row's row-group id.

    frame_keys: the shard's (or batch's) frames the rows must belong to, or None for a shard
    without per-frame components (the rows must then come grouped by frame). Returns the
    (R,) table and (R,) int64 non-decreasing row-group ids for `write_parquet`.
    """
    keys = FrameKeys.of(table)
    if frame_keys is not None:
        positions = frame_positions(frame_keys, keys, where, against)
        if np.any(np.diff(positions) < 0):
            order = np.argsort(positions, kind="stable")
            table = table.take(arrays.numeric(order, pa.int64()))
            positions = positions[order]
        return table, positions // FRAMES_PER_SMALL_ROW_GROUP
    # Without frames the frame order is the parent's, checked in finalize; here the rows must
    # at least come grouped by frame.
    if len(keys) == 0:
        return table, np.zeros(0, dtype=np.int64)
    changes = np.ones(len(keys), dtype=bool)
    changes[1:] = (keys.log_id[1:] != keys.log_id[:-1]) | (keys.frame_id[1:] != keys.frame_id[:-1])
    if int(changes.sum()) != count_distinct(keys):
        raise DatasetError(
            f"{where}: rows of one frame are not contiguous; expected rows grouped by frame"
        )
    return table, np.arange(len(keys)) // BOX_ROWS_PER_ROW_GROUP
