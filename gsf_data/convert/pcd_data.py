"""Decoding a PCD file's DATA section into per-field numpy arrays, in one of three encodings:

- ascii: one point per line, the values whitespace separated in FIELDS order;
- binary: packed little-endian records, fields interleaved, read as one structured dtype;
- binary_compressed: uint32 compressed size, uint32 uncompressed size, then an LZF stream
  whose decompressed form is column-major (every value of field 1, then of field 2, ...).
  PCL leaves the "_" padding fields out of those columns (`lzf.lzf_decompress` decodes it).

Each decoder returns field key (lower-case name) -> (N,) array, (N, COUNT) where COUNT > 1,
in native byte order. A cut or corrupt section raises CorruptInputError at the byte where
it goes wrong.
"""

from __future__ import annotations

import numpy as np

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.lzf import LZF_ERRORS, lzf_decompress
from gsf_data.convert.pcd_header import PcdField, PcdHeader, excerpt


def decode_data(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """The field arrays of the PCD file `raw` (its whole bytes), by the header's DATA kind."""
    decode = {"ascii": _read_ascii, "binary": _read_binary}.get(header.data, _read_compressed)
    return decode(header, raw)


def _read_binary(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA binary section: one structured view, then contiguous copies."""
    dtype = header.record_dtype()
    size = header.points * dtype.itemsize
    found = len(raw) - header.data_offset
    if found < size:
        raise CorruptInputError(
            header.path,
            header.data_offset,
            f"expected {header.points} points of {dtype.itemsize} bytes ({size} bytes) after "
            f"the header, found {found} bytes",
        )
    records = np.frombuffer(raw, dtype=dtype, count=header.points, offset=header.data_offset)
    fields = {}
    for f in header.fields:
        if not f.padding:
            # a copy in native byte order: contiguous, and it does not keep the file's bytes
            fields[f.key] = np.array(records[f.key], dtype=f.dtype.newbyteorder("="))
    return fields


def _read_compressed(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA binary_compressed section (LZF, column-major)."""
    start, n = header.data_offset, header.points
    available = len(raw) - start
    if available < 8:
        raise CorruptInputError(
            header.path,
            start,
            "expected the uint32 compressed and uncompressed sizes of binary_compressed data "
            f"after the header (8 bytes), found {available} bytes",
        )
    compressed, uncompressed = (int(v) for v in np.frombuffer(raw, "<u4", 2, start))
    packed = n * sum(f.nbytes for f in header.fields if not f.padding)
    # PCL leaves padding out of the columns; a writer that kept it is read all the same
    columns = [f for f in header.fields if not f.padding]
    if uncompressed == n * header.record_size and uncompressed != packed:
        columns = list(header.fields)
    elif uncompressed != packed:
        raise ConversionError(
            f"{header.path}: binary_compressed data says it decompresses to {uncompressed} "
            f"bytes but the header's {n} points of fields {' '.join(header.names)} take "
            f"{packed} bytes; expected them equal"
        )
    if n == 0:
        return _read_binary(header, raw[:start])  # no LZF stream to read: the empty arrays
    if available - 8 < compressed:
        raise CorruptInputError(
            header.path,
            start + 8,
            f"expected {compressed} bytes of LZF data, found {available - 8} bytes",
        )
    source = np.frombuffer(raw, np.uint8, compressed, start + 8)
    out = np.empty(uncompressed, np.uint8)
    written, at = lzf_decompress(source, out)
    if written != uncompressed:
        reason = LZF_ERRORS.get(written, f"LZF data decompresses to {written} bytes")
        raise CorruptInputError(
            header.path, start + 8 + at, f"{reason}; expected {uncompressed} bytes of column data"
        )
    fields, offset = {}, 0
    for f in columns:
        if not f.padding:
            values = np.frombuffer(out, f.dtype, n * f.count, offset)
            shape = (n, f.count) if f.count > 1 else (n,)
            fields[f.key] = values.reshape(shape).astype(f.dtype.newbyteorder("="))
        offset += n * f.nbytes
    return fields


def _read_ascii(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA ascii section: one point per line, values in FIELDS order."""
    n, width = header.points, sum(f.count for f in header.fields)
    rows = [line.split() for line in raw[header.data_offset :].splitlines()]
    rows = [r for r in rows if r][:n]  # PCL skips blank lines and reads no more than POINTS
    if len(rows) < n:
        raise CorruptInputError(
            header.path,
            len(raw),
            f"expected {n} points (lines) of ascii data after the header, found {len(rows)}",
        )
    bad = next((i for i, r in enumerate(rows) if len(r) != width), None)
    if bad is not None:
        raise CorruptInputError(
            header.path,
            _line_offset(header, raw, bad),
            f"ascii point {bad}: {len(rows[bad])} values; expected {width} "
            f"({' '.join(f.name for f in header.fields)} with COUNT)",
        )
    table = np.array(rows, dtype=np.bytes_).reshape(n, width)
    fields, column = {}, 0
    for f in header.fields:
        if not f.padding:
            cells = table[:, column : column + f.count]
            values = _parse_column(header, raw, f, cells, column)
            fields[f.key] = values.reshape(n) if f.count == 1 else values
        column += f.count
    return fields


def _cast(cells: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Ascii cells (bytes) as `dtype`; ValueError or OverflowError when one does not fit."""
    if dtype.kind == "f":
        return cells.astype(dtype)
    wide = cells.astype(np.uint64 if dtype.kind == "u" else np.int64)  # exact for 64-bit ints
    info = np.iinfo(dtype)
    if wide.size and (wide.min() < info.min or wide.max() > info.max):
        raise OverflowError(f"values outside {info.min}..{info.max}")
    return wide.astype(dtype)


def _parse_column(
    header: PcdHeader, raw: bytes, field: PcdField, cells: np.ndarray, column: int
) -> np.ndarray:
    """(N, count) values of one field from its ascii cells (bytes), in the field's dtype."""
    dtype = field.dtype.newbyteorder("=")
    try:
        return _cast(cells, dtype)
    except (ValueError, OverflowError):
        pass
    for (i, k), cell in np.ndenumerate(cells):  # one cell at a time, to say which is wrong
        try:
            _cast(np.array([cell]), dtype)
        except (ValueError, OverflowError):
            raise CorruptInputError(
                header.path,
                _line_offset(header, raw, i),
                f"ascii point {i}: value {column + k + 1} of the line ({field.name}) is "
                f"{excerpt(cell.decode('latin-1'))}; expected a {field.type}{field.size} value",
            ) from None
    raise AssertionError(f"{header.path}: a column of {field.name} failed but no cell did")


def _line_offset(header: PcdHeader, raw: bytes, point: int) -> int:
    """Byte offset in the file of the line of ascii point `point` (blank lines skipped)."""
    offset, seen = header.data_offset, -1
    for line in raw[header.data_offset :].splitlines(keepends=True):
        if line.strip():
            seen += 1
            if seen == point:
                return offset
        offset += len(line)
    return offset
