"""Arrow arrays built straight from numpy buffers and Python values, and read back into numpy:
the one way gsf makes and unpacks them.

`pyarrow.array` imports pandas on its first call (to ask whether its argument is a pandas
object), ~0.2 s in every process that builds a table; a conversion worker otherwise never
needs pandas. These builders wrap numpy memory with `Array.from_buffers` instead: numeric
arrays share the numpy buffer (no copy), strings and validity bitmaps are packed once.
`empty` hands out numpy arrays in Arrow's memory pool, which recycles its blocks, so buffers
filled once per frame do not page-fault afresh each time.

The readers (`to_numpy`, `to_floats`, `to_booleans`, `list_lengths`, `is_null`) view the
buffers for the same reason: pyarrow's own `to_numpy` imports pandas on its first call, which
would be most of the start-up of a command such as `gsf-data info`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

# numpy dtype of each fixed-width Arrow type the schemas use
_NUMPY: dict[pa.DataType, np.dtype] = {
    pa.int8(): np.dtype(np.int8),
    pa.int16(): np.dtype(np.int16),
    pa.int32(): np.dtype(np.int32),
    pa.int64(): np.dtype(np.int64),
    pa.uint8(): np.dtype(np.uint8),
    pa.uint16(): np.dtype(np.uint16),
    pa.uint32(): np.dtype(np.uint32),
    pa.uint64(): np.dtype(np.uint64),
    pa.float32(): np.dtype(np.float32),
    pa.float64(): np.dtype(np.float64),
}


def numpy_dtype(kind: pa.DataType) -> np.dtype:
    """The numpy dtype holding values of the fixed-width Arrow type `kind`."""
    try:
        return _NUMPY[kind]
    except KeyError:
        raise TypeError(f"no numpy dtype for Arrow type {kind}") from None


def empty(shape: int | tuple[int, ...], dtype: np.dtype | type) -> np.ndarray:
    """An uninitialised, writable, C-contiguous array whose memory is Arrow's (pooled)."""
    dtype = np.dtype(dtype)
    dims = (shape,) if isinstance(shape, int) else tuple(shape)
    count = int(np.prod(dims, dtype=np.int64))
    buffer = pa.allocate_buffer(max(count * dtype.itemsize, 1))
    return np.frombuffer(buffer, dtype=np.uint8)[: count * dtype.itemsize].view(dtype).reshape(dims)


def validity(valid: np.ndarray | None) -> pa.Buffer | None:
    """Arrow's validity bitmap of (N,) bool `valid` (True = present); None when all are."""
    if valid is None or bool(np.all(valid)):
        return None
    return pa.py_buffer(np.packbits(np.asarray(valid, dtype=bool), bitorder="little"))


def numeric(
    values: np.ndarray | Sequence[float], kind: pa.DataType, valid: np.ndarray | None = None
) -> pa.Array:
    """(N,) numbers as an Arrow array of `kind`; shares `values`' memory when it is already
    a contiguous array of that type. valid: (N,) bool, False where the value is null."""
    array = np.ascontiguousarray(values, dtype=numpy_dtype(kind))
    if array.ndim != 1:
        raise ValueError(f"expected a 1-D array for {kind}, got shape {array.shape}")
    return pa.Array.from_buffers(kind, len(array), [validity(valid), pa.py_buffer(array)])


def optional_numbers(values: Sequence[float | None], kind: pa.DataType) -> pa.Array:
    """(N,) numbers or None (null) as an Arrow array of `kind`."""
    valid = np.array([v is not None for v in values], dtype=bool)
    filled = np.array([0 if v is None else v for v in values], dtype=numpy_dtype(kind))
    return numeric(filled, kind, valid=valid)


def booleans(values: np.ndarray | Sequence[bool]) -> pa.Array:
    """(N,) bools as an Arrow bool array (bit-packed)."""
    array = np.asarray(values, dtype=bool).reshape(-1)
    bits = pa.py_buffer(np.packbits(array, bitorder="little"))
    return pa.Array.from_buffers(pa.bool_(), len(array), [None, bits])


def strings(values: Sequence[str | None] | np.ndarray) -> pa.Array:
    """(N,) Python strings (None = null) as an Arrow string array."""
    encoded = [b"" if v is None else str(v).encode() for v in values]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int32)
    np.cumsum([len(e) for e in encoded], out=offsets[1:])
    valid = np.array([v is not None for v in values], dtype=bool)
    return pa.StringArray.from_buffers(
        len(encoded), pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded)), validity(valid)
    )


def repeated_string(value: str, count: int) -> pa.Array:
    """`value` `count` times, as an Arrow string array."""
    data = value.encode()
    offsets = np.arange(count + 1, dtype=np.int32) * len(data)
    return pa.StringArray.from_buffers(count, pa.py_buffer(offsets), pa.py_buffer(data * count))


def binaries(values: Sequence[bytes]) -> pa.Array:
    """(N,) byte strings as an Arrow binary array (one copy into a joined buffer)."""
    offsets = np.zeros(len(values) + 1, dtype=np.int32)
    np.cumsum([len(v) for v in values], out=offsets[1:])
    return pa.Array.from_buffers(
        pa.binary(), len(values), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(values))]
    )


def list_array(offsets: np.ndarray, values: pa.Array, valid: np.ndarray | None) -> pa.Array:
    """A list array of (R + 1,) int32 `offsets` into `values`; valid: (R,) bool, False where a
    row is null. (`ListArray.from_arrays` with a mask would load pyarrow.compute, ~0.07 s.)"""
    return pa.Array.from_buffers(
        pa.list_(values.type),
        len(offsets) - 1,
        [validity(valid), pa.py_buffer(np.ascontiguousarray(offsets, dtype=np.int32))],
        children=[values],
    )


def list_of(values: np.ndarray, value_type: pa.DataType, null: bool = False) -> pa.Array:
    """A one-row list array holding every value of (N,) `values`, sharing its memory where
    it can (or, with `null`, a null row)."""
    return list_array(
        np.array([0, len(values)], dtype=np.int32),
        numeric(values, value_type),
        np.array([not null]),
    )


def optional_lists(rows: Sequence[np.ndarray | None], value_type: pa.DataType) -> pa.Array:
    """A list<value_type> array of one list per row, null where the row is None."""
    present = [
        np.asarray(r, dtype=numpy_dtype(value_type)).reshape(-1) for r in rows if r is not None
    ]
    offsets = np.zeros(len(rows) + 1, dtype=np.int32)
    np.cumsum([0 if r is None else np.size(r) for r in rows], out=offsets[1:])
    flat = np.concatenate(present) if present else np.zeros(0, numpy_dtype(value_type))
    valid = np.array([r is not None for r in rows], dtype=bool)
    return list_array(offsets, numeric(flat, value_type), valid)


def fixed_size_lists(rows: Sequence[np.ndarray | None], kind: pa.FixedSizeListType) -> pa.Array:
    """A fixed_size_list array of `kind` (e.g. flattened matrices), null where a row is None."""
    size, value_type = kind.list_size, kind.value_type
    dtype = numpy_dtype(value_type)
    flat = np.zeros((len(rows), size), dtype=dtype)
    for i, row in enumerate(rows):
        if row is not None:
            flat[i] = np.asarray(row, dtype=dtype).reshape(-1)
    valid = np.array([r is not None for r in rows], dtype=bool)
    return pa.Array.from_buffers(
        kind, len(rows), [validity(valid)], children=[numeric(flat.reshape(-1), value_type)]
    )


def _chunks(column: pa.Array | pa.ChunkedArray) -> list[pa.Array]:
    return list(column.chunks) if isinstance(column, pa.ChunkedArray) else [column]


def _values(chunk: pa.Array) -> np.ndarray:
    """(len(chunk),) read-only view of a fixed-width chunk's values (whatever its nulls hold):
    Arrow memory is shared, e.g. by the dataset's cache of decoded row groups."""
    dtype = numpy_dtype(chunk.type)
    data = chunk.buffers()[1]
    if data is None:
        return np.zeros(0, dtype)
    view = np.frombuffer(data, dtype=dtype)[chunk.offset : chunk.offset + len(chunk)]
    view.flags.writeable = False
    return view


def to_numpy(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) values of a fixed-width column without nulls: a read-only view where it is one
    chunk, else a copy."""
    parts = []
    for chunk in _chunks(column):
        if chunk.null_count:
            raise ValueError(f"to_numpy: a {chunk.type} column with nulls")
        parts.append(_values(chunk))
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=numpy_dtype(column.type))


def to_objects(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) object array of a column's Python values (str for strings, None for nulls)."""
    values = column.to_pylist()
    array = np.empty(len(values), dtype=object)
    array[:] = values
    return array


def bitmap(buffer: pa.Buffer | None, offset: int, length: int, absent: bool) -> np.ndarray:
    """(length,) bool of an Arrow bitmap (LSB first) from bit `offset`; `absent` where the
    buffer is None (a validity bitmap is omitted when nothing is null). Only the bytes
    holding those bits are unpacked (a slice of a large array keeps the whole bitmap)."""
    if buffer is None:
        return np.full(length, absent)
    first, last = offset // 8, (offset + length + 7) // 8
    packed = np.frombuffer(buffer, dtype=np.uint8)[first:last]
    start = offset - 8 * first
    return np.unpackbits(packed, bitorder="little")[start : start + length].astype(bool)


def _nulls(chunk: pa.Array) -> np.ndarray:
    """(len(chunk),) bool, True where a row of the chunk is null."""
    return ~bitmap(chunk.buffers()[0], chunk.offset, len(chunk), True)


def to_floats(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) float64 of a numeric column, NaN for nulls (pyarrow's `to_numpy` convention, which
    imports pandas); a read-only view for one float64 chunk without nulls."""
    parts = []
    for chunk in _chunks(column):
        values = _values(chunk)
        if chunk.null_count:
            values = values.astype(np.float64)
            values[_nulls(chunk)] = np.nan
        parts.append(values)
    if len(parts) == 1:
        return parts[0].astype(np.float64, copy=False)
    return np.concatenate([np.zeros(0), *parts])


def to_booleans(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) bool of a boolean column, False for nulls."""
    parts = [np.zeros(0, dtype=bool)]
    for chunk in _chunks(column):
        valid, data = chunk.buffers()
        values = bitmap(data, chunk.offset, len(chunk), False)
        parts.append(values & bitmap(valid, chunk.offset, len(chunk), True))
    return np.concatenate(parts)


def list_lengths(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) int64 element counts of a list column's rows (0 for nulls)."""
    parts = [np.zeros(0, dtype=np.int64)]
    for chunk in _chunks(column):
        if not len(chunk):
            continue
        offsets = np.frombuffer(chunk.buffers()[1], dtype=np.int32)
        ends = offsets[chunk.offset : chunk.offset + len(chunk) + 1].astype(np.int64)
        lengths = np.diff(ends)
        if chunk.null_count:
            lengths[_nulls(chunk)] = 0
        parts.append(lengths)
    return np.concatenate(parts)


def is_null(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(N,) bool, True where a row is null."""
    return np.concatenate([np.zeros(0, dtype=bool), *map(_nulls, _chunks(column))])


def empty_table(schema: pa.Schema) -> pa.Table:
    """A table of `schema` with no rows (`Schema.empty_table` imports pandas)."""
    return pa.Table.from_batches([], schema=schema)
