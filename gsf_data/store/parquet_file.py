"""One Parquet file of the dataset, written row group by row group and hashed as it grows.

Every file a dataset holds goes through `ParquetFile` (or `write_parquet`, its one-shot form):
zstd compression, the dictionary and statistics columns chosen by role, a CRC-32 checksum in
every page header (verified by every read, `parquet_read`), a temporary name renamed into
place, and a sha256 of the file read back from the page cache while it is written, plus one
of its footer, which has no checksum of its own.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import os
from concurrent.futures import Executor, Future
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gsf_data.store import atomic, parquet_read
from gsf_data.store.atomic import temporary_sibling
from gsf_data.store.manifest import FileRecord

COMPRESSION = "zstd"
# One page per column chunk of a LiDAR row group (4 sweeps of ~100k points are ~1.7 MB a
# column) rather than Parquet's default 1 MiB: fewer page headers and level runs to write, and
# readers decode whole row groups anyway.
DATA_PAGE_BYTES = 8 * 2**20
# A streamed file is flushed to disk whenever this much of it is unsynced, so its final fsync
# waits for at most this much; each sync has a fixed cost (a journal commit, a round trip on a
# network file system), hence not after every row group.
SYNC_BYTES = 32 * 2**20


def write_parquet(
    root: Path, relative: str, table: pa.Table, groups: np.ndarray | None
) -> FileRecord:
    """Write `table` as zstd Parquet at `root/relative`, atomically; return its record.

    groups: (R,) non-decreasing row-group id of each row (a new row group starts where it
    changes), or None for a single row group.
    """
    out = ParquetFile(root, relative, table.schema)
    try:
        for start, stop in _group_bounds(table.num_rows, groups):
            out.write(table.slice(start, stop - start))
        record = out.close()
    except BaseException:
        out.discard()
        raise
    out.publish()
    return record


def read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    """A whole Parquet file (or some columns), its page checksums verified; DatasetError
    naming the file when it is damaged (`parquet_read.read_table`)."""
    return parquet_read.read_table(path, columns)


class _ReadBackHash:
    """sha256 of a file being written natively, read back from the page cache as it grows.

    Parquet writes go to a native Arrow file, so the writer thread never needs the GIL while
    it encodes and compresses (a Python sink took the GIL for every page, and each handover
    from a busy main thread can wait a switch interval: the writer spent most of its time
    queueing for the GIL). What reached the file is hashed after each row group (on the
    shard's hashing thread when streaming), in 8 MiB reads that release the GIL, so the file
    is never re-read once closed.
    """

    BLOCK = 8 * 2**20

    def __init__(self, path: Path) -> None:
        self._file = open(path, "rb", buffering=0)  # noqa: SIM115 (closed in close)
        self._digest = hashlib.sha256()
        self._buffer = bytearray(self.BLOCK)
        self.size = 0

    def update(self, upto: int | None = None) -> None:
        """Hash the bytes written since the last call: up to byte `upto` of the file (bytes a
        finished write put there), or to its current end when None (the file is closed)."""
        view = memoryview(self._buffer)
        while upto is None or self.size < upto:
            want = len(view) if upto is None else min(len(view), upto - self.size)
            n = self._file.readinto(view[:want])
            if not n:
                return
            self._digest.update(view[:n])
            self.size += n

    def sync(self) -> None:
        """Flush the file's data written so far to disk (through the read descriptor: a sync
        acts on the file, whichever descriptor names it; macOS has fsync only)."""
        getattr(os, "fdatasync", os.fsync)(self._file.fileno())

    def hexdigest(self) -> str:
        return self._digest.hexdigest()

    def close(self) -> None:
        self._file.close()


class ParquetFile:
    """One Parquet file written row group by row group under a temporary name.

    `close` finishes it (fsynced) and returns its record; `publish` then renames it to its
    final name, atomically as `atomic_path` does; `discard` removes it instead. Columns are
    zstd compressed; floating point columns are not dictionary-encoded, and values inside lists
    (per-point columns) are neither dictionary-encoded nor given statistics
    (`dictionary_columns`, `statistics_columns`). Every column is PLAIN or dictionary encoded,
    which every Parquet reader (Spark's vectorized one included) reads.
    """

    def __init__(
        self, root: Path, relative: str, schema: pa.Schema, hasher: Executor | None = None
    ) -> None:
        self.relative = relative
        self.path = Path(root) / relative
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temporary_sibling(self.path)
        self._raw = pa.OSFile(str(self.tmp), "wb")
        self._hash = _ReadBackHash(self.tmp)
        self._writer: pq.ParquetWriter | None = pq.ParquetWriter(
            self._raw,
            schema,
            compression=COMPRESSION,
            use_dictionary=dictionary_columns(schema),
            write_statistics=statistics_columns(schema),
            data_page_size=DATA_PAGE_BYTES,
            # a CRC-32 per page, for damage caught at the first read instead of served as
            # points: pyarrow's software CRC runs at ~3.7 GB/s of compressed bytes, 6-10 % of
            # a LiDAR shard's write (benchmarks/bench_integrity.py)
            write_page_checksum=True,
        )
        self.rows = 0
        self._hasher = hasher
        self._hashing: list[Future[None]] = []
        self._synced = 0

    def write(self, table: pa.Table) -> None:
        """Append `table` as one row group (nothing for an empty table). With a `hasher`, the
        new bytes are hashed there, beside the next row group's encoding, and sent to disk."""
        assert self._writer is not None
        if table.num_rows:
            self._writer.write_table(table, row_group_size=table.num_rows)
            self.rows += table.num_rows
            # a finished row group is in the file (an OSFile does not buffer)
            upto = self._raw.tell()
            if self._hasher is None:
                self._hash.update(upto)
            else:
                self._hashing = [f for f in self._hashing if not f.done()]
                self._hashing.append(self._hasher.submit(self._settle, upto))

    def _settle(self, upto: int) -> None:
        """Hash the file up to byte `upto`, and flush it to disk once SYNC_BYTES are unsynced,
        so that `close` waits for little: left to the final fsync, a shard's ~250 MB all went
        to disk then, in series with the end of the job (the kernel starts write-back of dirty
        pages late on a machine with memory to spare)."""
        self._hash.update(upto)
        if self._hash.size - self._synced >= SYNC_BYTES:
            self._hash.sync()
            self._synced = self._hash.size

    def close(self) -> FileRecord:
        assert self._writer is not None
        self._writer.close()
        self._writer = None
        self._raw.close()
        for future in self._hashing:
            future.result()
        self._hash.update()
        self._hash.close()
        atomic.fsync_file(self.tmp)
        return FileRecord(
            path=self.relative,
            rows=self.rows,
            bytes=self._hash.size,
            sha256=self._hash.hexdigest(),
            # the file's last few KiB, just written: still in the page cache
            footer_sha256=parquet_read.footer_sha256(self.tmp),
        )

    def publish(self) -> None:
        os.replace(self.tmp, self.path)
        atomic.fsync_directory(self.path.parent)

    def discard(self) -> None:
        with contextlib.suppress(Exception):
            if self._writer is not None:
                self._writer.close()
        self._writer = None
        with contextlib.suppress(Exception):
            self._raw.close()
        for future in self._hashing:
            with contextlib.suppress(Exception):
                future.result()
        with contextlib.suppress(Exception):
            self._hash.close()
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()


def dictionary_columns(schema: pa.Schema) -> list[str]:
    """Parquet paths of the leaf columns to dictionary-encode: the per-row integer, string and
    binary ones.

    Floating point columns (point coordinates and other measured floats) hardly ever repeat, so
    a dictionary only costs the writer a hash table per page before it falls back to plain
    encoding (4x the write time of a LiDAR component, and larger files). Values inside lists
    (per-point ring and azimuth_idx) are hundreds of thousands a row group: a dictionary
    attempt there costs ~15 % of a LiDAR write and saves nothing once zstd has seen them.
    """
    return [path for path, kind, in_list in _leaves(schema) if not in_list and not _is_float(kind)]


def statistics_columns(schema: pa.Schema) -> list[str]:
    """Parquet paths of the leaf columns given min/max statistics: all but values in lists.

    Per-row columns (keys, timestamps, box fields) keep theirs for predicate push-down; the
    min and max of a row group's LiDAR points filter nothing and cost ~10 % of its write.
    """
    return [path for path, _, in_list in _leaves(schema) if not in_list]


def _is_float(kind: pa.DataType) -> bool:
    return bool(pa.types.is_floating(kind))


def _leaves(schema: pa.Schema) -> list[tuple[str, pa.DataType, bool]]:
    """(Parquet path, Arrow type, whether inside a variable-length list) of every leaf."""
    leaves: list[tuple[str, pa.DataType, bool]] = []

    def walk(path: str, kind: pa.DataType, in_list: bool) -> None:
        if pa.types.is_struct(kind):
            for i in range(kind.num_fields):
                walk(f"{path}.{kind.field(i).name}", kind.field(i).type, in_list)
        elif pa.types.is_map(kind):
            walk(f"{path}.key_value.key", kind.key_type, in_list)
            walk(f"{path}.key_value.value", kind.item_type, in_list)
        elif isinstance(kind, pa.ListType | pa.LargeListType):
            walk(f"{path}.list.element", kind.value_type, True)
        elif isinstance(kind, pa.FixedSizeListType):
            # a pose or matrix: a few values of one row, not a row's worth of points
            walk(f"{path}.list.element", kind.value_type, in_list)
        else:
            leaves.append((path, kind, in_list))

    for f in schema:
        walk(f.name, f.type, False)
    return leaves


def _group_bounds(num_rows: int, groups: np.ndarray | None) -> list[tuple[int, int]]:
    if num_rows == 0:
        return []
    if groups is None:
        return [(0, num_rows)]
    starts = np.flatnonzero(np.diff(groups) != 0) + 1
    edges = [0, *starts.tolist(), num_rows]
    return list(itertools.pairwise(edges))
