"""Reading a dataset: random access by frame, iteration, whole components, parent resolution.

A component missing from a dataset's manifest is read from its parent (recursively), so a
derived dataset holds only what it changed. Frame i is one read of the row group holding it in
each asked-for component; the last row groups decoded per component are kept, so iterating in
order decodes each row group once. Shard alignment is checked against the frames shard the
first time a component's shard is touched.

Every read verifies what the file carries (`parquet_read`): page checksums as pages are
decoded, the footer's hash and row counts when a file is first opened, so a damaged file is a
DatasetError naming it at the first read that touches the damage, never different data.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store import calibration as calib
from gsf_data.store import component as comp
from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.conform import check_schema
from gsf_data.store.frame import Frame
from gsf_data.store.keys import (
    FrameKeys,
    check_aligned,
    check_grouped,
    frame_positions,
    frame_row_ranges,
)
from gsf_data.store.lidar_points import check_point_lists
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.manifest import MANIFEST_FILE, FileRecord, Manifest
from gsf_data.store.manifest_checks import (
    check_manifest_counts,
    check_manifest_files,
    levels,
    parent_changed,
    resolved_problem,
)
from gsf_data.store.parquet_read import (
    MappedParquetFile,
    check_footer_hash,
    check_footer_rows,
    open_parquet,
    read_columns,
    read_row_group,
)
from gsf_data.store.schema import CALIBRATION, FRAME_KEY, component_schema
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.tables import (
    boxes_from_table,
    calibrations_from_table,
    camera_image_from_row,
    lidar_scan_from_row,
    poses,
    visibility_from_table,
)
from gsf_data.store.visibility import Visibility

# Two row groups per component cover a frame range straddling a row-group edge (boxes) while
# keeping memory bounded for large LiDAR row groups.
_ROW_GROUPS_KEPT = 2

# Parquet files kept open at once, per Dataset.
_OPEN_FILES = 32


@dataclass(frozen=True, eq=False)
class _ShardFrames:
    """The frames shard's keys and splits: (F,) arrays."""

    keys: FrameKeys
    split: np.ndarray


class Dataset:
    """A gsf dataset on disk (see docs/format.md); open with `Dataset.open(path)`.

    Global frame index i runs through the shards in manifest order and the rows of each shard
    in order. Not safe to share between threads; pickling drops the caches, so a Dataset can be
    sent to worker processes.
    """

    def __init__(self, root: Path, manifest: Manifest, parent: Dataset | None) -> None:
        self.root = root
        self.manifest = manifest
        self.parent = parent
        self._reset_caches()

    # ---------------------------------------------------------------- opening

    @staticmethod
    def open(path: Path | str) -> Dataset:
        """Open the dataset at `path` and, recursively, its parents.

        Raises DatasetError (naming the file) when the manifest is missing, unreadable or of
        another format/version, its frame counts disagree with each other, a listed file is
        missing or has another size than recorded, or the parent is missing or has other
        shards.
        """
        return Dataset._open(Path(path).absolute(), ())

    @staticmethod
    def _open(root: Path, children: tuple[Path, ...]) -> Dataset:
        manifest = Manifest.load(root)
        check_manifest_files(root, manifest)
        parent = None
        if manifest.parent is not None:
            parent_root = Path(os.path.normpath(root / manifest.parent))
            if parent_root in (root, *children):
                raise DatasetError(f"{root / 'manifest.json'}: parent chain loops at {parent_root}")
            if not (parent_root / MANIFEST_FILE).is_file():
                problem = "holds no manifest.json" if parent_root.is_dir() else "does not exist"
                raise DatasetError(
                    f"{root / 'manifest.json'}: parent {manifest.parent!r} ({parent_root}) "
                    f"{problem}; expected the parent dataset there"
                )
            parent = Dataset._open(parent_root, (*children, root))
            changed = parent_changed(root, manifest, parent_root)
            if changed:
                raise DatasetError(changed)
            if parent.manifest.shard_names != manifest.shard_names:
                raise DatasetError(
                    f"{root / 'manifest.json'}: shards {list(manifest.shard_names)} differ from "
                    f"the parent's {list(parent.manifest.shard_names)} ({parent_root})"
                )
        elif comp.FRAMES not in manifest.components:
            raise DatasetError(
                f"{root / 'manifest.json'}: no 'frames' component and no parent; expected one"
            )
        misplaced = resolved_problem(levels(root, manifest.components, parent), manifest)
        if misplaced:
            raise DatasetError(misplaced)
        check_manifest_counts(root, manifest)
        return Dataset(root, manifest, parent)

    # ---------------------------------------------------------------- what it holds

    def __len__(self) -> int:
        return self.manifest.num_frames

    def __repr__(self) -> str:
        parent = f", parent={self.parent.root}" if self.parent else ""
        return f"Dataset({self.root}, frames={len(self)}{parent})"

    @property
    def splits(self) -> dict[str, int]:
        """{split: number of frames}."""
        return dict(self.manifest.splits)

    @property
    def shard_names(self) -> tuple[str, ...]:
        return self.manifest.shard_names

    @property
    def components(self) -> tuple[str, ...]:
        """Every component readable here, this dataset's own and its parents'."""
        names = set(self.manifest.components)
        if self.parent is not None:
            names |= set(self.parent.components)
        fixed = [n for n in (comp.FRAMES, comp.CALIBRATION, *comp.PER_OBJECT) if n in names]
        return (*fixed, *sorted(n for n in names if comp.sensor_kind(n) is not None))

    @property
    def lidar_sensors(self) -> tuple[str, ...]:
        return tuple(comp.sensor_name(n) for n in self.components if comp.sensor_kind(n) == "lidar")

    @property
    def camera_sensors(self) -> tuple[str, ...]:
        return tuple(
            comp.sensor_name(n) for n in self.components if comp.sensor_kind(n) == "camera"
        )

    @property
    def log_ids(self) -> tuple[str, ...]:
        """Every log, in order of first appearance."""
        return tuple(dict.fromkeys(log for s in self.manifest.shards for log in s.log_ids))

    def owner(self, component: str) -> Dataset:
        """The dataset in the parent chain whose files hold `component`."""
        if component in self.manifest.components:
            return self
        if self.parent is not None:
            return self.parent.owner(component)
        raise DatasetError(
            f"{self.root}: no component {component!r}; available: {list(self.components)}"
        )

    # ---------------------------------------------------------------- frames

    def frame(self, index: int, components: Iterable[str] | None = None) -> Frame:
        """Frame `index` (0 <= index < len, or negative from the end).

        components: names as in the manifest ("lidar/lidar_top", "camera/front", "boxes",
        "visibility"); None reads all. Frames and calibration are always included; only the row
        groups holding this frame are read. Frame.boxes / Frame.visibility are None unless read.
        """
        wanted = self._wanted(components)
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {n} frames")
        index = int(index) % n
        shard = int(np.searchsorted(self._offsets, index, side="right")) - 1
        row = index - int(self._offsets[shard])

        frames = self._rows(comp.FRAMES, shard, row, row + 1)
        log_id = frames.column("log_id")[0].as_py()
        lidar: dict[str, LidarScan] = {}
        camera: dict[str, CameraImage] = {}
        boxes: Boxes | None = None
        visibility: Visibility | None = None
        for name in wanted:
            kind = comp.sensor_kind(name)
            if kind == "lidar":
                lidar[comp.sensor_name(name)] = lidar_scan_from_row(
                    self._rows(name, shard, row, row + 1), 0
                )
            elif kind == "camera":
                camera[comp.sensor_name(name)] = camera_image_from_row(
                    self._rows(name, shard, row, row + 1), 0
                )
            elif comp.is_per_object(name):
                ranges = self._layout(name, shard)
                rows = self._rows(name, shard, int(ranges[row]), int(ranges[row + 1]))
                if name == comp.BOXES:
                    boxes = boxes_from_table(rows)
                else:
                    visibility = visibility_from_table(rows)
        return Frame(
            log_id=log_id,
            frame_id=frames.column("frame_id")[0].as_py(),
            timestamp_ns=frames.column("timestamp_ns")[0].as_py(),
            split=frames.column("split")[0].as_py(),
            world_from_ego=poses(frames.column("world_from_ego"))[0],
            lidar=lidar,
            camera=camera,
            boxes=boxes,
            calibration=dict(self._calibrations().get(log_id, {})),
            visibility=visibility,
            source_id=frames.column("source_id")[0].as_py(),
        )

    def __getitem__(self, index: int) -> Frame:
        return self.frame(index)

    def frame_indices(self, split: str | None = None) -> np.ndarray:
        """(K,) int64 global indices of the frames of `split` (all frames for None), in order."""
        if split is not None and split not in self.manifest.splits:
            raise DatasetError(
                f"{self.root}: no split {split!r}; available: {sorted(self.manifest.splits)}"
            )
        parts = []
        for shard in range(len(self.shard_names)):
            rows = np.arange(self.manifest.shards[shard].rows, dtype=np.int64)
            if split is not None:
                rows = rows[self._shard_frames(shard).split == split]
            parts.append(rows + self._offsets[shard])
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def iter_frames(
        self, components: Iterable[str] | None = None, split: str | None = None
    ) -> Iterator[Frame]:
        """Frames in index order, optionally of one split; see `frame` for `components`."""
        wanted = self._wanted(components)
        for index in self.frame_indices(split):
            yield self.frame(int(index), wanted)

    def stored_rows(self, component: str) -> list[int]:
        """Rows of each shard file of a sharded `component`, as their Parquet footers count
        them (each file opened and its footer checked against its record)."""
        comp.check_component(component)
        self.owner(component)
        return [
            int(self._parquet(component, shard).metadata.num_rows)
            for shard in range(len(self.shard_names))
        ]

    def shard_frame_keys(self, shard: int) -> FrameKeys:
        """(log_id, frame_id) of the frames of shard number `shard`, in row order."""
        return self._shard_frames(shard).keys

    # ---------------------------------------------------------------- whole components

    def calibration(self, log_id: str) -> dict[str, SensorCalibration]:
        """Every sensor's calibration for `log_id`, by sensor name."""
        calibrations = self._calibrations()
        if log_id not in calibrations:
            raise DatasetError(
                f"{self.root}: no calibration for log {log_id!r}; logs with calibration: "
                f"{sorted(calibrations)}"
            )
        return dict(calibrations[log_id])

    def read_component(self, name: str, columns: list[str] | None = None) -> pa.Table:
        """A whole component as one table, shards concatenated in order.

        "calibration" is this dataset's rows over its parent's (per (log_id, sensor)).
        columns: a subset of the component's columns (all for None).
        """
        comp.check_component(name)
        if name == comp.CALIBRATION:
            table = self._calibration_table()
            return table if columns is None else table.select(columns)
        tables = []
        for shard in range(len(self.shard_names)):
            self._layout(name, shard)
            tables.append(self._read(name, shard, columns))
        return pa.concat_tables(tables)

    # ---------------------------------------------------------------- internals

    def _reset_caches(self) -> None:
        self._files: OrderedDict[Path, MappedParquetFile] = OrderedDict()
        self._footers: dict[Path, pq.FileMetaData] = {}
        self._group_offsets: dict[Path, np.ndarray] = {}
        self._decoded: dict[str, OrderedDict[tuple[int, int], pa.Table]] = {}
        self._shards: dict[int, _ShardFrames] = {}
        self._layouts: dict[tuple[str, int], np.ndarray] = {}
        self._calibration_cache: pa.Table | None = None
        self._by_log: dict[str, dict[str, SensorCalibration]] | None = None
        self._offsets = np.concatenate(
            [[0], np.cumsum([s.rows for s in self.manifest.shards], dtype=np.int64)]
        ).astype(np.int64)

    def __getstate__(self) -> dict[str, Any]:
        return {"root": self.root, "manifest": self.manifest, "parent": self.parent}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["root"], state["manifest"], state["parent"])  # type: ignore[misc]

    def _wanted(self, components: Iterable[str] | None) -> tuple[str, ...]:
        available = self.components
        if components is None:
            return tuple(n for n in available if n not in (comp.FRAMES, comp.CALIBRATION))
        wanted = []
        for name in [components] if isinstance(components, str) else components:
            comp.check_component(name)
            if name not in available:
                raise DatasetError(
                    f"{self.root}: no component {name!r}; available: {list(available)}"
                )
            if name not in (comp.FRAMES, comp.CALIBRATION):
                wanted.append(name)
        return tuple(dict.fromkeys(wanted))

    def _record(self, component: str, shard: int) -> tuple[Path, FileRecord, Path]:
        """(The file's path, its record, the manifest listing it) of a component's shard
        (shard 0 for calibration)."""
        owner = self.owner(component)
        record = owner.manifest.components[component][shard]
        return owner.root / record.path, record, owner.root / MANIFEST_FILE

    def _path(self, component: str, shard: int) -> Path:
        return self._record(component, shard)[0]

    def _parquet(self, component: str, shard: int) -> MappedParquetFile:
        """The component's shard file, open; schema and footer checked when first opened.

        Open files are bounded (a large dataset has thousands of shard files, more than a
        process may hold open); footers are kept so reopening a closed one reads no metadata.
        """
        path, record, source = self._record(component, shard)
        pf = self._files.get(path)
        if pf is not None:
            self._files.move_to_end(path)
            return pf
        known = self._footers.get(path)
        if known is None:
            check_footer_hash(path, record, str(source), component)
        pf = open_parquet(path, metadata=known, component=component)
        if known is None:
            check_schema(pf.schema_arrow, component_schema(component), str(path))
            check_footer_rows(path, pf.metadata, record, str(source), component)
            self._footers[path] = pf.metadata
            sizes = [pf.metadata.row_group(g).num_rows for g in range(pf.num_row_groups)]
            self._group_offsets[path] = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._files[path] = pf
        while len(self._files) > _OPEN_FILES:
            _, evicted = self._files.popitem(last=False)
            evicted.close()
        return pf

    def _read(self, component: str, shard: int, columns: list[str] | None) -> pa.Table:
        """Some columns (all for None) of a component's whole shard file, verified."""
        return read_columns(self._parquet(component, shard), columns, component)

    def _shard_frames(self, shard: int) -> _ShardFrames:
        cached = self._shards.get(shard)
        if cached is None:
            path = self._path(comp.FRAMES, shard)
            table = self._read(comp.FRAMES, shard, [*FRAME_KEY, "split"])
            expected = self.manifest.shards[shard].rows
            if table.num_rows != expected:
                raise DatasetError(
                    f"{path}: {table.num_rows} frames; expected {expected} as the manifest "
                    f"lists for shard {self.shard_names[shard]!r}"
                )
            cached = _ShardFrames(
                keys=FrameKeys.of(table),
                split=arrays.to_objects(table.column("split")),
            )
            self._shards[shard] = cached
        return cached

    def _layout(self, component: str, shard: int) -> np.ndarray:
        """(F + 1,) row offsets of each frame of the shard in the component's file.

        Checks the file's keys against the frames shard on first use.
        """
        key = (component, shard)
        layout = self._layouts.get(key)
        if layout is not None:
            return layout
        frames = self._shard_frames(shard)
        num_frames = len(frames.keys)
        if component == comp.FRAMES:
            layout = np.arange(num_frames + 1, dtype=np.int64)
        else:
            path = self._path(component, shard)
            keys = FrameKeys.of(self._read(component, shard, list(FRAME_KEY)))
            against = f"frames shard {self._path(comp.FRAMES, shard)}"
            if comp.is_per_frame(component):
                check_aligned(frames.keys, keys, str(path), against)
                layout = np.arange(num_frames + 1, dtype=np.int64)
            else:
                positions = frame_positions(frames.keys, keys, str(path), against)
                check_grouped(positions, keys, str(path))
                layout = frame_row_ranges(positions, num_frames)
        self._layouts[key] = layout
        return layout

    def _rows(self, component: str, shard: int, start: int, stop: int) -> pa.Table:
        """Rows start:stop of a component's shard file, reading only the row groups needed."""
        self._layout(component, shard)
        path = self._path(component, shard)
        pf = self._parquet(component, shard)
        if stop <= start:
            return arrays.empty_table(component_schema(component))
        offsets = self._group_offsets[path]
        first = int(np.searchsorted(offsets, start, side="right")) - 1
        last = int(np.searchsorted(offsets, stop - 1, side="right")) - 1
        decoded = self._decoded.setdefault(component, OrderedDict())
        parts = []
        for group in range(first, last + 1):
            table = decoded.get((shard, group))
            if table is None:
                table = read_row_group(pf, group, component=component)
                if comp.sensor_kind(component) == "lidar":
                    # rows whose point lists differ in length: the guard for files written
                    # before page checksums and footer hashes, which verify_pages cannot check
                    where = f"{path} (component {component!r}, row group {group})"
                    check_point_lists(table, where)
                decoded[(shard, group)] = table
                while len(decoded) > max(_ROW_GROUPS_KEPT, last - first + 1):
                    decoded.popitem(last=False)
            else:
                decoded.move_to_end((shard, group))
            parts.append(table)
        table = parts[0] if len(parts) == 1 else pa.concat_tables(parts)
        return table.slice(start - int(offsets[first]), stop - start)

    def _calibration_table(self) -> pa.Table:
        if self._calibration_cache is None:
            base = (
                self.parent._calibration_table()
                if self.parent is not None
                else arrays.empty_table(CALIBRATION)
            )
            own = self.manifest.components.get(comp.CALIBRATION)
            if own:
                path = self.root / own[0].path
                table = self._read(comp.CALIBRATION, 0, None)
                calib.check_unique(table, str(path))
                base = calib.override(base, table)
            self._calibration_cache = base
        return self._calibration_cache

    def _calibrations(self) -> dict[str, dict[str, SensorCalibration]]:
        if self._by_log is None:
            self._by_log = calibrations_from_table(self._calibration_table())
        return self._by_log
