"""The writer's one check of LiDAR points: every point list of a row has one value per point,
and no stored point is NaN or inf.

Every "lidar/<sensor>" table a shard is written from passes `conform_component`, whoever built
it (convert, synth, simulate-lidar, a Python user's own table), so this is where the format's
promise is kept: a point whose x, y, z or intensity is NaN, inf or null is dropped from all
point lists of its row together (x, y, z, intensity, ring, azimuth_idx, time_offset_ns) and
counted in the row's `num_invalid_dropped`. Tables without such points (the usual case, as the
sources drop and count them first) are returned as they are, after one vectorized pass over
the values. The readers use `check_point_lists` on every row group they decode, so a damaged
file that still decodes cannot give a scan whose lists disagree.

Everything works on the Arrow buffers with numpy: pyarrow.compute costs a conversion process
~0.07 s to import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays

# per-point columns that every point has; a point is invalid when one of them is not finite
POINT_COLUMNS = ("x", "y", "z", "intensity")
# per-point columns that are null for a whole row when the sensor does not give them
OPTIONAL_POINT_COLUMNS = ("ring", "azimuth_idx", "time_offset_ns")
_INT32_MAX = np.iinfo(np.int32).max


@dataclass(frozen=True)
class _ListChunk:
    """One chunk of a list column as numpy views on its buffers.

    offsets: (r + 1,) int32 into `values`; valid: (r,) bool, False where the row is null;
    values: (V,) the child's values; value_valid: (V,) bool, False where a value is null,
    or None when none is; has_null_rows: whether any row is null.
    """

    offsets: np.ndarray
    valid: np.ndarray
    values: np.ndarray
    value_valid: np.ndarray | None
    has_null_rows: bool

    @staticmethod
    def of(chunk: pa.Array) -> _ListChunk:
        """The views of one chunk of a list<number> column. A shard's table holds a chunk per
        scan (its lists wrap each scan's arrays), so this runs once per scan and column and
        asks pyarrow for the buffers once."""
        rows = len(chunk)
        # a list<number>'s buffers: its validity and offsets, then its child's validity, data
        validity, raw, value_validity, data = chunk.buffers()
        child = chunk.values
        dtype = arrays.numpy_dtype(child.type)
        offsets = (
            np.frombuffer(raw, dtype=np.int32)[chunk.offset : chunk.offset + rows + 1]
            if raw is not None and rows
            else np.zeros(rows + 1, dtype=np.int32)
        )
        count, first = len(child), child.offset
        values = (
            np.frombuffer(data, dtype=dtype)[first : first + count]
            if data is not None
            else np.zeros(0, dtype=dtype)
        )
        value_valid = (
            arrays.bitmap(value_validity, first, count, True) if child.null_count else None
        )
        has_null_rows = bool(chunk.null_count)
        valid = arrays.bitmap(validity if has_null_rows else None, chunk.offset, rows, True)
        return _ListChunk(offsets, valid, values, value_valid, has_null_rows)

    def lengths(self) -> np.ndarray:
        """(r,) int64 values in each row, -1 for a null row."""
        ends = self.offsets.astype(np.int64)
        lengths = ends[1:] - ends[:-1]
        return np.where(self.valid, lengths, -1) if self.has_null_rows else lengths

    def span(self) -> slice:
        """The values its rows cover, in order (null rows of a nullable column aside)."""
        return slice(int(self.offsets[0]), int(self.offsets[-1]))

    def all_valid(self) -> bool:
        """Whether every covered value is finite and not null (one pass, no mask)."""
        values = self.values[self.span()]
        if self.value_valid is not None and not self.value_valid[self.span()].all():
            return False
        if values.dtype.kind != "f":
            return True
        # a sum of squares is finite only when every term is (NaN and inf propagate): one
        # pass without a mask, BLAS's dot about twice as fast as numpy's sum; one that
        # overflows to inf (values beyond ~1e19) is checked value by value
        with np.errstate(over="ignore", invalid="ignore"):
            if np.isfinite(np.dot(values, values)):
                return True
        return bool(np.isfinite(values).all())

    def invalid_values(self) -> np.ndarray:
        """(covered values,) bool: True where a covered value is null or not finite."""
        values = self.values[self.span()]
        bad = ~np.isfinite(values) if values.dtype.kind == "f" else np.zeros(len(values), bool)
        if self.value_valid is not None:
            bad |= ~self.value_valid[self.span()]
        return bad


def _chunks(table: pa.Table, name: str) -> list[_ListChunk]:
    return [_ListChunk.of(chunk) for chunk in table.column(name).chunks]


def _lengths(chunks: list[_ListChunk]) -> np.ndarray:
    parts = [c.lengths() for c in chunks]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def check_point_lists(table: pa.Table, where: str) -> dict[str, list[_ListChunk]]:
    """Raise DatasetError unless every row's point lists have one value per point.

    table: a "lidar/<sensor>" table (its schema's columns); where: names the table (file,
    component, row group) in the error. Returns the columns' chunks for reuse.
    """
    columns = {name: _chunks(table, name) for name in (*POINT_COLUMNS, *OPTIONAL_POINT_COLUMNS)}
    points = _lengths(columns["x"])
    for name, chunks in columns.items():
        lengths = _lengths(chunks)
        if name in POINT_COLUMNS and np.any(lengths < 0):
            row = int(np.flatnonzero(lengths < 0)[0])
            raise DatasetError(f"{where}: row {row}: column {name!r} is null; expected a list")
        wrong = (lengths >= 0) & (lengths != points)
        if np.any(wrong):
            row = int(np.flatnonzero(wrong)[0])
            raise DatasetError(
                f"{where}: row {row}: column {name!r} holds {int(lengths[row])} values but 'x' "
                f"holds {int(points[row])}; expected one value per point in each of "
                f"{', '.join((*POINT_COLUMNS, *OPTIONAL_POINT_COLUMNS))}"
            )
        if name in OPTIONAL_POINT_COLUMNS and any(c.value_valid is not None for c in chunks):
            raise DatasetError(
                f"{where}: column {name!r} holds null values inside a list; expected a value "
                "for every point, or a null list for a scan without them"
            )
    return columns


def drop_invalid_points(table: pa.Table, where: str) -> pa.Table:
    """`table` (a "lidar/<sensor>" table) without its NaN/inf/null points, counted per row.

    A point is invalid when its x, y, z or intensity is NaN, inf or null; it is removed from
    all six point lists of its row and added to the row's `num_invalid_dropped`. Returns the
    same table object when no point is invalid. Raises DatasetError (naming `where` and the
    row) when a row's lists differ in length.
    """
    columns = check_point_lists(table, where)
    if all(c.all_valid() for n in POINT_COLUMNS for c in columns[n]):
        return table
    points = _lengths(columns["x"])
    bad = np.zeros(int(points.sum()), dtype=bool)
    flat = {}
    for name in POINT_COLUMNS:
        flat[name] = np.concatenate([c.values[c.span()] for c in columns[name]])
        bad |= np.concatenate([c.invalid_values() for c in columns[name]])
    keep = ~bad
    ends = np.concatenate([[0], np.cumsum(points)])
    before = np.concatenate([[0], np.cumsum(bad)])
    dropped = before[ends[1:]] - before[ends[:-1]]
    offsets = ends - before[ends]
    counts = arrays.to_numpy(table.column("num_invalid_dropped")).astype(np.int64) + dropped
    if counts.size and int(counts.max()) > _INT32_MAX:
        raise DatasetError(f"{where}: more than {_INT32_MAX} invalid points in one scan")
    out = {}
    for name in POINT_COLUMNS:
        values = arrays.numeric(flat[name][keep], table.schema.field(name).type.value_type)
        out[name] = arrays.list_array(offsets, values, None)
    for name in OPTIONAL_POINT_COLUMNS:
        out[name] = _beam_column(table, name, columns[name], points, keep)
    out["num_invalid_dropped"] = arrays.numeric(counts, pa.int32())
    return pa.Table.from_arrays(
        [out.get(f.name, table.column(f.name)) for f in table.schema], schema=table.schema
    )


def _beam_column(
    table: pa.Table, name: str, chunks: list[_ListChunk], points: np.ndarray, keep: np.ndarray
) -> pa.Array:
    """An optional per-point column (ring, azimuth_idx, time_offset_ns) with the kept points
    only; null rows stay null (empty)."""
    kind = table.schema.field(name).type.value_type
    valid = np.concatenate([c.valid for c in chunks]) if chunks else np.zeros(0, bool)
    # the row's values where it has them, placeholders where it is null: aligned with `keep`
    parts = []
    row = 0
    for c in chunks:
        for i in range(len(c.valid)):
            if c.valid[i]:
                parts.append(c.values[int(c.offsets[i]) : int(c.offsets[i + 1])])
            else:
                parts.append(np.zeros(int(points[row]), dtype=c.values.dtype))
            row += 1
    aligned = np.concatenate(parts) if parts else np.zeros(0, arrays.numpy_dtype(kind))
    owner = np.repeat(np.arange(len(points)), points)
    kept = keep & valid[owner]
    lengths = np.bincount(owner[kept], minlength=len(points))
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return arrays.list_array(offsets, arrays.numeric(aligned[kept], kind), valid)
