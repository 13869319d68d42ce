"""Reading a dataset's Parquet files so that damage is an error, never different data.

Every file gsf writes carries a CRC-32 checksum in each page header (`write_page_checksum`
in `parquet_file`), and every read here verifies the pages it is about to decode
(`page_checksums.verify_pages`, ISA-L's CRC-32 rather than pyarrow's slower one): a flipped
bit in a page's data is caught at the first read of the row group holding it. The footer
(the file's metadata: schema, row groups, page offsets) has no checksum of its own in
Parquet, so gsf records its sha256 beside the file's (`FileRecord.footer_sha256`) and
`check_footer_hash` compares it when a file is first opened, before pyarrow parses it; the
footer's row counts are compared with the record's too (`check_footer_rows`). Files written
before checksums (no page CRC, no footer hash) still read: pages without a checksum are not
verified and a record without `footer_sha256` checks only the row counts.

Page headers lie outside the pages' checksums, and a damaged value count in one could still
decode, to a list a few values short: the same walk over the headers therefore compares each
chunk's data pages' value counts with the count its footer records.

A failed checksum, or any error pyarrow raises on a damaged file (an `OSError` for a truncated
page or an unreadable footer; `ArrowInvalid` for data that does not decode) becomes one
`DatasetError` naming the file and, where known, the component and row group.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from gsf_data.errors import DatasetError
from gsf_data.store.manifest import FileRecord
from gsf_data.store.page_checksums import PageChecksumError, verify_pages
from gsf_data.store.schema import ADDED_COLUMNS, component_schema

# what pyarrow raises on a damaged or unreadable file (a footer whose column names are no
# longer UTF-8 fails in pyarrow's Python layer)
READ_ERRORS = (pa.ArrowException, OSError, UnicodeDecodeError)

_MAGIC = b"PAR1"
# the file's tail: a 4-byte little-endian footer length, then the magic
_TAIL_BYTES = 8


class MappedParquetFile(pq.ParquetFile):  # type: ignore[misc]  # pyarrow has no types
    """A ParquetFile read from a memory map of its file (`mapped`), which `verify_pages`
    reads in place before pyarrow decodes the same bytes: the pages are touched once, not
    copied. Closing it closes the map."""

    def __init__(
        self, mapped: pa.MemoryMappedFile, path: Path, metadata: pq.FileMetaData | None = None
    ) -> None:
        # the pages are verified by `verify_pages` (ISA-L's CRC-32, 5x pyarrow's) before each
        # read decodes them
        super().__init__(mapped, metadata=metadata, page_checksum_verification=False)
        self.mapped = mapped
        self.path = path

    def verify(self, groups: Iterable[int], columns: list[str] | None) -> None:
        """`verify_pages` of what a read of `columns` in row groups `groups` decodes.

        A file cut short while mapped (overwritten in place, e.g. by `cp`) would kill the
        process with SIGBUS when the lost pages are touched, not raise: so its size is
        compared with the map's first (a file replaced by rename keeps the mapped one).
        """
        size = os.stat(self.path).st_size
        if size != self.mapped.size():
            raise PageChecksumError(
                f"the file changed while being read: {size} bytes, mapped {self.mapped.size()}"
            )
        verify_pages(self.mapped, self.metadata, groups, columns)

    def close(self, force: bool = False) -> None:
        super().close(force=force)
        self.mapped.close()


def open_parquet(
    path: Path, *, metadata: pq.FileMetaData | None = None, component: str | None = None
) -> MappedParquetFile:
    """`path` opened for reading, memory-mapped, its pages verified by `read_columns` and
    `read_row_group`.

    metadata: the file's footer read before (skips reading it again). component: named in
    the error. Raises DatasetError for a file whose footer cannot be read.
    """
    try:
        mapped = pa.memory_map(str(path))
    except READ_ERRORS as e:
        raise read_error(path, e, component=component) from None
    try:
        return MappedParquetFile(mapped, path, metadata=metadata)
    except READ_ERRORS as e:
        mapped.close()
        raise read_error(path, e, component=component) from None


def read_table(
    path: Path, columns: list[str] | None = None, *, component: str | None = None
) -> pa.Table:
    """A whole Parquet file (or some of its columns), every page's checksum and value count
    verified.

    Uses `pq.ParquetFile` rather than `pq.read_table`, which loads pyarrow.dataset and with it
    pandas (~0.3 s in every convert or synth process). Raises DatasetError naming the file.
    """
    with open_parquet(path, component=component) as parquet:
        return read_columns(parquet, columns, component)


def read_columns(
    parquet: MappedParquetFile, columns: list[str] | None, component: str | None
) -> pa.Table:
    """Some columns (all for None) of every row group of an open file, checked as
    `read_table` does."""
    stored = parquet.schema_arrow.names
    present = None if columns is None else [c for c in columns if c in stored]
    try:
        parquet.verify(range(parquet.num_row_groups), present)
        table = parquet.read(columns=present)
    except (*READ_ERRORS, PageChecksumError) as e:
        raise read_error(parquet.path, e, component=component) from None
    return with_added_columns(table, component, columns)


def read_row_group(
    parquet: MappedParquetFile,
    group: int,
    *,
    component: str | None = None,
) -> pa.Table:
    """Row group `group` of an open file, its pages verified; DatasetError naming the file
    and group."""
    where = (group, parquet.num_row_groups)
    try:
        parquet.verify([group], None)
        table = parquet.read_row_group(group)
    except (*READ_ERRORS, PageChecksumError) as e:
        raise read_error(parquet.path, e, component=component, row_group=where) from None
    return with_added_columns(table, component, None)


def with_added_columns(
    table: pa.Table, component: str | None, columns: list[str] | None
) -> pa.Table:
    """`table` read from a file written before some of schema.ADDED_COLUMNS existed, with
    those (of `columns`, all for None) as all-null columns, in the requested order."""
    if component is None:
        return table
    try:
        fields = component_schema(component)
    except ValueError:  # a file named for messages only, not a component
        return table
    missing = [
        f
        for f in fields
        if f.name in ADDED_COLUMNS
        and f.name not in table.column_names
        and (columns is None or f.name in columns)
    ]
    for f in missing:
        table = table.append_column(f, pa.nulls(table.num_rows, f.type))
    return table.select(columns) if missing and columns is not None else table


def read_error(
    path: Path,
    error: BaseException,
    *,
    component: str | None = None,
    row_group: tuple[int, int] | None = None,
) -> DatasetError:
    """The DatasetError for pyarrow's `error` on reading `path`.

    row_group: (index, number of row groups) of the group being read, where known.
    """
    where = []
    if component is not None:
        where.append(f"component {component!r}")
    if row_group is not None:
        where.append(f"row group {row_group[0]} of {row_group[1]}")
    detail = " ".join(str(error).split())
    return DatasetError(
        f"{path}: cannot read Parquet ({', '.join([*where, detail])}); expected a complete, "
        "undamaged Parquet file as written by gsf (restore the file or rewrite the dataset)"
    )


def footer_sha256(path: Path, component: str | None = None) -> str:
    """Hex sha256 of a Parquet file's footer: its metadata, length and closing magic.

    Reads only the file's end. Raises DatasetError (naming `component`) when the file does
    not end like Parquet.
    """
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - _TAIL_BYTES))
            tail = f.read(_TAIL_BYTES)
            length = int.from_bytes(tail[:4], "little")
            if tail[4:] != _MAGIC or length + _TAIL_BYTES + len(_MAGIC) > size:
                problem = (
                    f"the file does not end with a Parquet footer: footer length {length} in "
                    f"{size} bytes, closing magic {tail[4:]!r}"
                )
                raise read_error(path, DatasetError(problem), component=component)
            f.seek(size - _TAIL_BYTES - length)
            footer = f.read(length)
    except OSError as e:
        raise read_error(path, e, component=component) from None
    return hashlib.sha256(footer + tail).hexdigest()


def check_footer_hash(path: Path, record: FileRecord, source: str, component: str) -> None:
    """Raise DatasetError unless the footer of `path` has the sha256 `record` (listed in
    `source`, a manifest or commit record) gives; nothing to check for a record without one.
    Made before pyarrow parses the footer, so a damaged one is named as such."""
    if record.footer_sha256 is None:
        return
    digest = footer_sha256(path, component)
    if digest != record.footer_sha256:
        raise DatasetError(
            f"{path}: the Parquet footer's sha256 is {digest}; expected "
            f"{record.footer_sha256} as listed in {source} (component {component!r}: the "
            "file is damaged or was replaced)"
        )


def check_footer_rows(
    path: Path, metadata: pq.FileMetaData, record: FileRecord, source: str, component: str
) -> None:
    """Raise DatasetError unless the parsed footer of `path` counts as many rows, in all and
    over its row groups, as `record` (listed in `source`) does."""
    in_groups = sum(metadata.row_group(g).num_rows for g in range(metadata.num_row_groups))
    if metadata.num_rows != record.rows or in_groups != record.rows:
        raise DatasetError(
            f"{path}: the Parquet footer lists {metadata.num_rows} rows ({in_groups} over its "
            f"row groups); expected {record.rows} as listed in {source} (component "
            f"{component!r}: the file is damaged or was replaced)"
        )
