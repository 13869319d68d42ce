"""Writing one shard batch by batch, with Parquet encoding on background threads."""

from __future__ import annotations

import collections
import contextlib
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.store import component as comp
from gsf_data.store.calibration import check_unique as check_calibration_unique
from gsf_data.store.conform import conform_component, conform_table
from gsf_data.store.keys import FrameKeys, check_aligned, check_unique
from gsf_data.store.parquet_file import ParquetFile
from gsf_data.store.schema import component_schema
from gsf_data.store.shard import (
    FRAMES_PER_ROW_GROUP,
    FRAMES_PER_SMALL_ROW_GROUP,
    ShardRecord,
    commit_shard,
    grouped_objects,
    start_shard,
)


class ShardStream:
    """One shard written batch by batch, so memory is bounded by a row group, not a shard.

    The result is the shard `write_shard` makes of the same rows, byte for byte: `append` takes
    the components of the next FRAMES_PER_ROW_GROUP frames (fewer only for the shard's last
    batch), each sensor's table becoming one row group at once and the small rows (frames,
    per-object components) waiting for their FRAMES_PER_SMALL_ROW_GROUP frames; `commit`
    finishes the files, renames them into place, stages the calibration and writes the commit
    record last; `abort` removes the temporary files instead. Parquet encoding, compression
    and hashing run on background threads, one per file (they release the GIL), while the
    caller produces the next batch; at most `max_pending` batches wait for them. One thread
    per file keeps each file's row groups in order and lets the small files' writes run beside
    the LiDAR file's, the longest.
    """

    def __init__(
        self, root: Path | str, shard_name: str, *, background: bool = True, max_pending: int = 2
    ) -> None:
        comp.check_name(shard_name, "shard")
        self.root, self.name = Path(root), shard_name
        self._files: dict[str, ParquetFile] = {}
        self._per_frame: tuple[str, ...] | None = None
        self._reference = comp.FRAMES
        self._keys: list[FrameKeys] = []
        self._frames = 0
        self._short = False
        self._small: dict[str, list[pa.Table]] = {}
        self._background = background
        self._lanes: dict[str, ThreadPoolExecutor] = {}
        self._hasher = ThreadPoolExecutor(1, "gsf-shard-hash") if background else None
        self._pending: collections.deque[list[Future[None]]] = collections.deque()
        self._max_pending = max(1, max_pending)
        self._done = False
        start_shard(self.root, shard_name)

    def _where(self, name: str) -> str:
        return f"component {name!r} of shard {self.name!r}"

    def append(self, components: Mapping[str, pa.Table]) -> None:
        """Add the rows of the next frames (see the class docstring; not "calibration")."""
        if self._done:
            raise RuntimeError(f"shard {self.name!r}: append after commit or abort")
        tables: dict[str, pa.Table] = {}
        for name, table in components.items():
            comp.check_component(name)
            if name == comp.CALIBRATION:
                raise ValueError(f"shard {self.name!r}: pass calibration to commit")
            tables[name] = conform_component(name, table, self._where(name))
        per_frame = tuple(sorted(n for n in tables if comp.is_per_frame(n)))
        if not per_frame:
            raise DatasetError(f"shard {self.name!r}: a batch without per-frame components")
        if self._per_frame is None:
            self._per_frame = per_frame
        elif per_frame != self._per_frame:
            raise DatasetError(
                f"shard {self.name!r}: a batch has per-frame components {list(per_frame)}; "
                f"expected {list(self._per_frame)} as in the first"
            )
        reference = comp.FRAMES if comp.FRAMES in tables else per_frame[0]
        self._reference = reference
        keys = FrameKeys.of(tables[reference])
        if self._short or len(keys) > FRAMES_PER_ROW_GROUP:
            raise ValueError(
                f"shard {self.name!r}: a batch of {len(keys)} frames after "
                f"{self._frames}; expected {FRAMES_PER_ROW_GROUP} frames a batch, fewer only in "
                "the last"
            )
        self._short = len(keys) < FRAMES_PER_ROW_GROUP
        # uniqueness is checked once over the whole shard, in commit
        for name in per_frame:
            if name != reference:
                check_aligned(
                    keys, FrameKeys.of(tables[name]), self._where(name), self._where(reference)
                )
        for name in [n for n in tables if comp.has_small_rows(n)]:
            table = tables[name]
            if comp.is_per_object(name):
                table, _ = grouped_objects(table, keys, self._where(name), self._where(reference))
            self._small.setdefault(name, []).append(table)
        for name in tables:
            if name not in self._files:
                self._files[name] = ParquetFile(
                    self.root, comp.shard_file(name, self.name), tables[name].schema, self._hasher
                )
        self._keys.append(keys)
        self._frames += len(keys)
        self._pending.append([])
        for name in per_frame:
            if not comp.has_small_rows(name):
                self._submit(name, tables[name])
        if self._frames % FRAMES_PER_SMALL_ROW_GROUP == 0:
            self._flush_small()
        while len(self._pending) > self._max_pending:
            for future in self._pending.popleft():
                future.result()

    def _flush_small(self) -> None:
        for name, parts in self._small.items():
            if parts:
                # one chunk, as a slice of write_shard's table is, so the bytes are the same
                self._submit(name, pa.concat_tables(parts).combine_chunks())
        self._small = {name: [] for name in self._small}

    def _lane(self, name: str) -> ThreadPoolExecutor:
        if name not in self._lanes:
            self._lanes[name] = ThreadPoolExecutor(1, f"gsf-shard-writer-{len(self._lanes)}")
        return self._lanes[name]

    def _submit(self, name: str, table: pa.Table) -> None:
        write = self._files[name].write
        if not self._background:
            write(table)
            return
        if not self._pending:
            self._pending.append([])
        self._pending[-1].append(self._lane(name).submit(write, table))

    def _drain(self) -> None:
        while self._pending:
            for future in self._pending.popleft():
                future.result()

    def commit(self, calibration: pa.Table | None = None) -> ShardRecord:
        """Finish and publish the shard (see the class docstring); `calibration` holds the rows
        of this shard's logs."""
        if self._done or not self._keys:
            raise RuntimeError(f"shard {self.name!r}: commit without rows, or twice")
        try:
            self._flush_small()
            keys = FrameKeys(
                log_id=np.concatenate([k.log_id for k in self._keys]),
                frame_id=np.concatenate([k.frame_id for k in self._keys]),
            )
            check_unique(keys, self._where(self._reference))
            staged_table = None
            if calibration is not None:
                staged_table = conform_table(
                    calibration,
                    component_schema(comp.CALIBRATION),
                    self._where(comp.CALIBRATION),
                )
                check_calibration_unique(staged_table, self._where(comp.CALIBRATION))
            self._drain()
            closing = {name: f.close for name, f in self._files.items()}
            if self._background:
                futures = {name: self._lane(name).submit(close) for name, close in closing.items()}
                files = {name: future.result() for name, future in futures.items()}
            else:
                files = {name: close() for name, close in closing.items()}
        except BaseException:
            self.abort()
            raise
        for f in self._files.values():
            f.publish()
        self._finish()
        return commit_shard(
            self.root,
            self.name,
            rows=len(keys),
            log_ids=keys.log_ids(),
            files=files,
            calibration=staged_table,
        )

    def abort(self) -> None:
        """Drop everything written so far (no-op after commit)."""
        if self._done:
            return
        with contextlib.suppress(BaseException):
            self._drain()
        for f in self._files.values():
            f.discard()
        self._finish()

    def _finish(self) -> None:
        self._done = True
        self._pending.clear()
        for lane in self._lanes.values():
            lane.shutdown(wait=True)
        self._lanes = {}
        if self._hasher is not None:
            self._hasher.shutdown(wait=True)
