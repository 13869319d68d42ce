"""Parquet page checksums, verified here with ISA-L's CRC-32 rather than by pyarrow.

Every page gsf writes carries Parquet's standard CRC-32 (the gzip polynomial) of its bytes as
written, in its page header (`parquet_file` asks pyarrow for it, so any Parquet reader can
verify it). pyarrow verifies it with a software CRC-32 at about 2 GB/s, which made a hot
read of a LiDAR shard 10-15 % slower (benchmarks/bench_integrity.py); ISA-L computes the
same CRC at about 10 GB/s. So the store opens files with pyarrow's verification off and
verifies the column chunks it is about to decode here, from a memory map of the file (no
copy) that pyarrow then reads too, before pyarrow decodes them.

A page is a header (a Thrift compact-protocol `PageHeader` struct) followed by
`compressed_page_size` bytes; the header's optional field 4 is the CRC of those bytes as a
signed 32-bit integer. Pages without it (files written before gsf wrote checksums) are not
verified. Only the header's first fields are needed, but the struct is walked to its end
to find where the page's bytes start, so this module reads the whole compact protocol.
"""

from __future__ import annotations

from collections.abc import Iterable

import pyarrow as pa
import pyarrow.parquet as pq
from isal.isal_zlib import crc32

# Thrift compact protocol field types
_TRUE, _FALSE, _BYTE, _I16, _I32, _I64, _DOUBLE, _BINARY = 1, 2, 3, 4, 5, 6, 7, 8
_LIST, _SET, _MAP, _STRUCT = 9, 10, 11, 12
# PageHeader's fields: 3 compressed_page_size, 4 crc (a signed i32; _NO_CRC: none recorded),
# 5 data_page_header and 8 data_page_header_v2, whose field 1 is the page's num_values
_COMPRESSED_SIZE, _CRC = 3, 4
_NO_CRC = -(1 << 40)
_DATA_PAGE_HEADERS = (5, 8)
# a header deeper than this is damage, not a page header (Parquet's nest 3 deep)
_MAX_DEPTH = 16


class PageChecksumError(Exception):
    """A page whose bytes do not match its CRC, or a chunk whose page headers do not parse."""


def _varint(data: memoryview, pos: int) -> tuple[int, int]:
    """(value, position after it) of the unsigned varint at `pos`."""
    value, shift = 0, 0
    while True:
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise PageChecksumError("a page header holds an integer longer than 64 bits")


def _page_header(data: memoryview, pos: int) -> tuple[int, int, int, int]:
    """(where the page's bytes start, compressed_page_size, crc or _NO_CRC, num_values of
    a data page or 0) of the page header at `pos`: the header struct walked to its end with
    an explicit stack (one call a page; a function call per value cost more than the CRC).

    The stack holds the open containers: [0, last field id] for a struct, [1, values left,
    type] for a list or set, [2, keys and values left, key type, value type] for a map.
    Raises IndexError past the end of `data`: every value takes at least a byte, so a walk
    ends within len(data) values.
    """
    size, crc, values = -1, _NO_CRC, 0
    stack: list[list[int]] = [[0, 0]]
    while stack:
        if pos > len(data):
            # a container's bools (and bytes, doubles, binaries) move on without reading: a
            # damaged count of them would otherwise walk far past the data before failing
            raise IndexError(pos)
        top = stack[-1]
        field = 0
        if top[0] == 0:
            header = data[pos]
            pos += 1
            if header == 0:  # the struct's stop byte
                stack.pop()
                continue
            kind = header & 0x0F
            if header >> 4:
                field = top[1] + (header >> 4)
            else:
                n, pos = _varint(data, pos)
                field = (n >> 1) ^ -(n & 1)
            top[1] = field
            if kind in (_TRUE, _FALSE):
                continue  # a field's bool is its type
        elif top[1] == 0:
            stack.pop()
            continue
        else:
            kind = top[2] if top[0] == 1 or top[1] % 2 == 0 else top[3]
            top[1] -= 1
            if kind in (_TRUE, _FALSE):
                pos += 1  # a container's bools are bytes
                continue
        if kind in (_I16, _I32, _I64):
            n, pos = _varint(data, pos)
            if kind == _I32 and len(stack) <= 2:
                value = (n >> 1) ^ -(n & 1)
                if len(stack) == 1 and field == _COMPRESSED_SIZE:
                    size = value
                elif len(stack) == 1 and field == _CRC:
                    crc = value
                elif len(stack) == 2 and field == 1 and stack[0][1] in _DATA_PAGE_HEADERS:
                    values = value
        elif kind == _BYTE:
            pos += 1
        elif kind == _DOUBLE:
            pos += 8
        elif kind == _BINARY:
            n, pos = _varint(data, pos)
            pos += n
        elif kind in (_LIST, _SET):
            header = data[pos]
            pos += 1
            n = header >> 4
            if n == 15:
                n, pos = _varint(data, pos)
            stack.append([1, n, header & 0x0F])
        elif kind == _MAP:
            n, pos = _varint(data, pos)
            if n:
                types = data[pos]
                pos += 1
                stack.append([2, 2 * n, types >> 4, types & 0x0F])
        elif kind == _STRUCT:
            stack.append([0, 0])
        else:
            raise PageChecksumError(f"a page header holds a value of unknown type {kind}")
        if len(stack) > _MAX_DEPTH:
            raise PageChecksumError("a page header nests deeper than Parquet's do")
    return pos, size, crc, values


def verify_chunk(data: memoryview, base: int, num_values: int) -> None:
    """Raise PageChecksumError unless every page of the column chunk `data` (unsigned bytes,
    format "B", whose first byte is byte `base` of its file, for messages) that carries a CRC
    matches it, the chunk is whole pages, and its data pages hold `num_values` values (the
    footer's count: page headers lie outside the CRCs, and a damaged count in one would
    decode to a few values short)."""
    pos, stop, page, total = 0, len(data), 0, 0
    while pos < stop:
        try:
            body, size, recorded, values = _page_header(data, pos)
        except IndexError:
            raise PageChecksumError(
                f"page {page} at byte {base + pos}: its header runs past the end of its column "
                "chunk"
            ) from None
        if size < 0 or body + size > stop:
            raise PageChecksumError(
                f"page {page} at byte {base + pos}: its header gives {size} bytes, beyond its "
                "column chunk"
            )
        if recorded != _NO_CRC:
            actual = crc32(data[body : body + size])
            if actual != recorded & 0xFFFFFFFF:
                raise PageChecksumError(
                    f"page {page} at byte {base + pos}: CRC-32 {actual:08x}, but its header "
                    f"records {recorded & 0xFFFFFFFF:08x}"
                )
        pos, page, total = body + size, page + 1, total + values
    if total != num_values:
        raise PageChecksumError(
            f"its page headers count {total} values, but the footer records {num_values}"
        )


def chunk_ranges(
    metadata: pq.FileMetaData, groups: Iterable[int], columns: list[str] | None
) -> list[tuple[str, int, int, int]]:
    """(leaf path, start byte, length, values) of the column chunks of row groups `groups`
    holding `columns` (top-level names; None: all)."""
    ranges = []
    for g in groups:
        group = metadata.row_group(g)
        for i in range(group.num_columns):
            chunk = group.column(i)
            leaf = chunk.path_in_schema
            if columns is not None and leaf.split(".")[0] not in columns:
                continue
            start = chunk.dictionary_page_offset or chunk.data_page_offset
            ranges.append((leaf, int(start), int(chunk.total_compressed_size), chunk.num_values))
    return ranges


def verify_pages(
    source: pa.NativeFile,
    metadata: pq.FileMetaData,
    groups: Iterable[int],
    columns: list[str] | None,
) -> None:
    """Raise PageChecksumError (naming the column and page) unless every page of the column
    chunks a read of `columns` (None: all) in row groups `groups` will decode matches its CRC
    and each chunk's pages hold the values its footer records (`verify_chunk`).

    source: the open file pyarrow reads, memory-mapped (`pa.memory_map`), so that the bytes
    are read in place, and the pages this touches are the ones pyarrow then decodes.
    """
    size = source.size()
    for leaf, start, length, values in chunk_ranges(metadata, groups, columns):
        if start < 0 or start + length > size:
            raise PageChecksumError(
                f"column {leaf!r}: its chunk (bytes {start} to {start + length}) lies beyond "
                f"the file's {size} bytes"
            )
        source.seek(start)
        chunk = source.read_buffer(length)  # a view of the map, not a copy
        try:
            verify_chunk(memoryview(chunk).cast("B"), start, values)  # pyarrow's are "b"
        except PageChecksumError as e:
            raise PageChecksumError(f"column {leaf!r}, {e}") from None
