"""Calibration tables gathered from shards and from a dataset's parents.

Calibration is one row per (log_id, sensor). Shards that share a log may stage the same rows
(they must agree); a derived dataset's rows replace its parent's for the same (log_id, sensor)
and leave the others in place, so a child writes only the sensors it changes.
"""

from __future__ import annotations

from collections.abc import Sequence

import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store.schema import CALIBRATION


def calibration_keys(table: pa.Table) -> list[tuple[str, str]]:
    """(log_id, sensor) of each row."""
    return list(
        zip(table.column("log_id").to_pylist(), table.column("sensor").to_pylist(), strict=True)
    )


def check_unique(table: pa.Table, where: str) -> None:
    """Raise DatasetError if a (log_id, sensor) has more than one row."""
    seen: set[tuple[str, str]] = set()
    for key in calibration_keys(table):
        if key in seen:
            raise DatasetError(
                f"{where}: calibration of (log_id, sensor) {key} appears more than once; "
                "expected one row per sensor of each log"
            )
        seen.add(key)


def merge_staged(tables: Sequence[pa.Table], where: str) -> pa.Table:
    """Concatenate shards' calibration rows, keeping one row per (log_id, sensor).

    Rows repeated by shards sharing a log must be equal; differing ones raise DatasetError.
    """
    if not tables:
        return arrays.empty_table(CALIBRATION)
    table = pa.concat_tables(tables)
    rows = table.to_pylist()
    first: dict[tuple[str, str], int] = {}
    keep = []
    for i, row in enumerate(rows):
        key = (row["log_id"], row["sensor"])
        if key not in first:
            first[key] = i
            keep.append(i)
        elif rows[first[key]] != row:
            raise DatasetError(
                f"{where}: shards disagree on the calibration of (log_id, sensor) {key}; "
                "expected every shard holding a log to stage the same rows"
            )
    # row slices, not `take`: take would load pyarrow.compute (~0.07 s) for a few rows
    parts = [table.slice(0, 0), *(table.slice(i, 1) for i in keep)]  # the empty one: no rows
    return pa.concat_tables(parts).combine_chunks()


def override(base: pa.Table, child: pa.Table) -> pa.Table:
    """`base` rows not replaced by a (log_id, sensor) of `child`, followed by `child`'s rows."""
    replaced = set(calibration_keys(child))
    kept = [i for i, key in enumerate(calibration_keys(base)) if key not in replaced]
    # row slices, not `filter`, for the reason `merge` gives
    parts = [base.slice(0, 0), *(base.slice(i, 1) for i in kept), child]
    return pa.concat_tables(parts).combine_chunks()
