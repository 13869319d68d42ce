"""Boxes of many frames as arrays, read from an Arrow table with every column checked.

Both predictions and ground truth arrive as tables (Parquet) whose columns follow the boxes
component of docs/format.md. A wrong table fails here, where it enters, with one message
naming the file, the column, the first bad row's frame and what was expected.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pyarrow as pa

from gsf_data.store import arrow
from gsf_eval.errors import EvaluationError
from gsf_eval.frame_index import FrameIndex

KEY_COLUMNS = ("log_id", "frame_id")
GEOMETRY_COLUMNS = ("x", "y", "z", "length", "width", "height", "yaw")
# what the bird's-eye view needs; z only matters for camera projections
BEV_COLUMNS = ("x", "y", "length", "width", "yaw")
SIZE_COLUMNS = ("length", "width", "height")

ColumnKind = Literal["string", "integer", "number", "bool"]
"""What `checked_table` accepts in a column; "number" is integer or floating point."""


@dataclass(frozen=True, eq=False)
class BoxArrays:
    """N boxes of many frames, in the rows' order.

    frame: (N,) int64 position in the FrameIndex they were read against; category: (N,)
    object str. x, y: (N,) float64 metres, box centre in the ego frame; length (along the
    heading), width: (N,) float64 metres; yaw: (N,) float64 radians about +z from +x; z: (N,)
    float64 metres, or None where it was not read (bird's-eye-view scoring needs no height);
    height: (N,) float64 metres, or None where it was not read (3D IoU and the benchmark
    protocols' size errors need it).
    """

    frame: np.ndarray
    category: np.ndarray
    x: np.ndarray
    y: np.ndarray
    length: np.ndarray
    width: np.ndarray
    yaw: np.ndarray
    z: np.ndarray | None = None
    height: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frame)

    def take(self, rows: np.ndarray) -> BoxArrays:
        """The boxes at `rows` (an (K,) index or (N,) bool mask)."""
        return BoxArrays(
            **{name: getattr(self, name)[rows] for name in _FIELDS},
            z=None if self.z is None else self.z[rows],
            height=None if self.height is None else self.height[rows],
        )

    def centres(self) -> np.ndarray:
        """(N, 3) float64 box centres in metres, ego frame."""
        if self.z is None:
            raise ValueError("BoxArrays.centres: z was not read; load the boxes with their z")
        return np.stack([self.x, self.y, self.z], axis=1)


_FIELDS = ("frame", "category", *BEV_COLUMNS)


def checked_table(table: pa.Table, where: str, required: Mapping[str, ColumnKind]) -> pa.Table:
    """`table` with dictionary-encoded columns decoded, once every `required` column is right.

    required: {column: "string" | "integer" | "number" | "bool"}; "number" accepts integer and
    floating-point types. Null values are refused for every required column.
    """
    # pandas categoricals arrive as dictionary columns; their values are what counts
    for i, field in enumerate(table.schema):
        if pa.types.is_dictionary(field.type):
            table = table.set_column(i, field.name, table.column(i).cast(field.type.value_type))
    missing = [name for name in required if name not in table.column_names]
    if missing:
        raise EvaluationError(
            f"{where}: missing columns {missing}; expected {list(required)} "
            f"(found {table.column_names})"
        )
    for name, kind in required.items():
        column = table.column(name)
        if pa.types.is_null(column.type) and column.null_count == 0:
            # an empty table written from untyped empty columns (e.g. an empty DataFrame)
            column = column.cast(_DEFAULT_TYPE[kind])
            table = table.set_column(table.column_names.index(name), name, column)
        if not _is_kind(column.type, kind):
            raise EvaluationError(
                f"{where}: column {name!r} has type {column.type}; expected {_KIND_TEXT[kind]}"
            )
        if column.null_count:
            row = int(np.flatnonzero(arrow.is_null(column))[0])
            raise EvaluationError(
                f"{where}: column {name!r} has {column.null_count} nulls (first at row {row}); "
                "expected a value in every row"
            )
    return table


def float_column(table: pa.Table, name: str) -> np.ndarray:
    """(N,) float64 copy-free where the column already is float64."""
    return arrow.to_floats(table.column(name))


def boxes_from_table(table: pa.Table, frames: np.ndarray, where: str) -> BoxArrays:
    """The box columns of a checked table, with their frame positions `frames` ((N,) int64).

    Every geometry column the table has is checked; NaN or inf, or a negative size, raises,
    naming the row's frame. The table needs at least BEV_COLUMNS and category.
    """
    arrays = {
        name: float_column(table, name) for name in GEOMETRY_COLUMNS if name in table.column_names
    }
    for name, values in arrays.items():
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise EvaluationError(
                f"{where}: column {name!r} is {values[row]} at row {row} "
                f"(frame {row_key(table, row)}); expected finite "
                f"{'radians' if name == 'yaw' else 'metres'} in every box"
            )
    for name in SIZE_COLUMNS:
        negative = arrays[name] < 0 if name in arrays else np.zeros(0, dtype=bool)
        if negative.any():
            row = int(np.flatnonzero(negative)[0])
            raise EvaluationError(
                f"{where}: column {name!r} is {arrays[name][row]} at row {row} "
                f"(frame {row_key(table, row)}); expected sizes >= 0 metres"
            )
    category = arrow.to_objects(table.column("category"))
    return BoxArrays(
        frame=np.asarray(frames, dtype=np.int64),
        category=category,
        **{name: arrays[name] for name in BEV_COLUMNS},
        z=arrays.get("z"),
        height=arrays.get("height"),
    )


def locate_frames(
    table: pa.Table, index: FrameIndex, where: str, against: str, *, strict: bool
) -> np.ndarray:
    """(N,) int64 position in `index` of every row's (log_id, frame_id).

    strict: raise on the first row whose frame `index` lacks (naming it and `against`);
    otherwise such rows get -1.
    """
    frame_id = arrow.to_numpy(table.column("frame_id")).astype(np.int64, copy=False)
    positions = index.locate(table.column("log_id"), frame_id)
    if strict:
        unknown = positions < 0
        if unknown.any():
            row = int(np.flatnonzero(unknown)[0])
            frames = {
                row_key(table, int(r)) for r in np.flatnonzero(unknown)[:1000]
            }  # a sample suffices to say how many distinct frames are wrong
            raise EvaluationError(
                f"{where}: {int(unknown.sum())} rows (at least {len(frames)} frames) name frames "
                f"absent from the ground truth, first row {row}: frame {row_key(table, row)}; "
                f"expected only frames of {against}"
            )
    return positions


def row_key(table: pa.Table, row: int) -> tuple[str, int]:
    """The (log_id, frame_id) of one row, for messages."""
    return (
        str(table.column("log_id")[row].as_py()),
        int(table.column("frame_id")[row].as_py()),
    )


def _is_kind(kind: pa.DataType, wanted: ColumnKind) -> bool:
    # pyarrow has no type information: its predicates come back as Any
    if wanted == "string":
        return bool(pa.types.is_string(kind) or pa.types.is_large_string(kind))
    if wanted == "integer":
        return bool(pa.types.is_integer(kind))
    if wanted == "number":
        return bool(pa.types.is_integer(kind) or pa.types.is_floating(kind))
    if wanted == "bool":
        return bool(pa.types.is_boolean(kind))
    raise ValueError(f"unknown column kind {wanted!r}")


_DEFAULT_TYPE: dict[ColumnKind, pa.DataType] = {
    "string": pa.string(),
    "integer": pa.int64(),
    "number": pa.float64(),
    "bool": pa.bool_(),
}

_KIND_TEXT: dict[ColumnKind, str] = {
    "string": "a string column",
    "integer": "an integer column",
    "number": "a numeric (floating-point or integer) column",
    "bool": "a boolean column",
}
