"""`validate`: check a dataset on disk against its manifest and the format, thoroughly.

Unlike `Dataset.open`, which trusts file sizes, this re-hashes every file, reads every schema
and every key column, and follows the parent chain, collecting every problem found as one
message naming the file and what was expected.
"""

from __future__ import annotations

import itertools
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.progress import progress_bar
from gsf_data.store import arrow as arrays
from gsf_data.store import calibration as calib
from gsf_data.store import component as comp
from gsf_data.store.conform import check_schema
from gsf_data.store.keys import (
    FrameKeys,
    check_aligned,
    check_grouped,
    check_unique,
    frame_positions,
)
from gsf_data.store.manifest import MANIFEST_FILE, Manifest, file_sha256
from gsf_data.store.manifest_checks import parent_changed, resolved_problem
from gsf_data.store.parquet_read import open_parquet, read_table
from gsf_data.store.schema import CALIBRATION, FRAME_KEY, component_schema


@dataclass(frozen=True)
class ValidationReport:
    """Outcome of `validate`: errors (empty when valid) and what was checked."""

    path: Path
    errors: tuple[str, ...]
    num_frames: int
    num_files: int
    num_bytes: int

    @property
    def ok(self) -> bool:
        return not self.errors

    def raise_for_errors(self) -> None:
        """Raise DatasetError with the first error (and how many more) unless valid."""
        if self.errors:
            more = f" (and {len(self.errors) - 1} more problems)" if len(self.errors) > 1 else ""
            raise DatasetError(self.errors[0] + more)


@dataclass(frozen=True)
class _Level:
    """One dataset of the parent chain, as far as it could be read."""

    root: Path
    manifest: Manifest


def validate(path: Path | str, *, progress: bool = False) -> ValidationReport:
    """Check the dataset at `path` (and its parents); never raises for a bad dataset.

    progress: show a tqdm bar (on stderr) over the files being hashed.
    """
    root = Path(path).absolute()
    errors: list[str] = []
    chain = _load_chain(root, errors)
    if not chain:
        return ValidationReport(root, tuple(errors), 0, 0, 0)
    readable: set[Path] = set()
    num_files = num_bytes = 0
    for level in chain:
        files, size = _check_files(level, errors, readable, progress)
        num_files += files
        num_bytes += size
    _check_chain_shards(chain, errors)
    frames = _check_frames(chain, errors, readable)
    for i, level in enumerate(chain):
        _check_alignment(level, chain[i:], errors, readable)
    if frames is not None:
        _check_calibration(chain, frames, errors, readable)
    _check_sensors(chain, errors)
    misplaced = resolved_problem(
        [(level.root, level.manifest.components) for level in chain], chain[0].manifest
    )
    if misplaced:
        errors.append(misplaced)
    return ValidationReport(root, tuple(errors), chain[0].manifest.num_frames, num_files, num_bytes)


def _load_chain(root: Path, errors: list[str]) -> list[_Level]:
    chain: list[_Level] = []
    current = root
    while True:
        if any(level.root == current for level in chain):
            errors.append(f"{chain[-1].root / MANIFEST_FILE}: parent chain loops at {current}")
            return chain
        try:
            manifest = Manifest.load(current)
        except DatasetError as e:
            errors.append(str(e))
            return chain
        chain.append(_Level(current, manifest))
        if manifest.parent is None:
            if comp.FRAMES not in manifest.components:
                errors.append(
                    f"{current / MANIFEST_FILE}: no 'frames' component and no parent; expected one"
                )
            return chain
        parent = Path(os.path.normpath(current / manifest.parent))
        if not parent.is_dir():
            errors.append(
                f"{current / MANIFEST_FILE}: parent {manifest.parent!r} ({parent}) does not "
                "exist; expected the parent dataset there"
            )
            return chain
        changed = parent_changed(current, manifest, parent)
        if changed:
            errors.append(changed)
        current = parent


def _check_files(
    level: _Level, errors: list[str], readable: set[Path], progress: bool
) -> tuple[int, int]:
    """Hash, size, Parquet schema and row count of every listed file."""
    manifest, source = level.manifest, level.root / MANIFEST_FILE
    count = total = 0
    # gsf's bar: silenced by --quiet, and plain lines rather than redraws in a log
    bar = progress_bar(
        total=len(manifest.files()),
        desc=f"validate {level.root.name}",
        unit="file",
        enabled=progress,
    )
    for name, files in manifest.components.items():
        if comp.is_sharded(name):
            expected = [comp.shard_file(name, s) for s in manifest.shard_names]
            if [f.path for f in files] != expected:
                errors.append(
                    f"{source}: component {name!r} lists files {[f.path for f in files]}; "
                    f"expected one per shard: {expected}"
                )
        elif len(files) != 1:
            errors.append(f"{source}: component {name!r} lists {len(files)} files; expected 1")
        for f in files:
            path = level.root / f.path
            count += 1
            bar.update()
            if not path.is_file():
                errors.append(f"{path}: missing; expected the {name!r} file listed in {source}")
                continue
            size = path.stat().st_size
            total += size
            if size != f.bytes:
                errors.append(f"{path}: {size} bytes; expected {f.bytes} as listed in {source}")
            digest = file_sha256(path)
            if digest != f.sha256:
                errors.append(
                    f"{path}: sha256 {digest}; expected {f.sha256} as listed in {source} "
                    "(the file is corrupt or was replaced)"
                )
            try:
                # DatasetError naming the file for a footer pyarrow cannot read
                with open_parquet(path, component=name) as parquet:
                    schema, rows = parquet.schema_arrow, parquet.metadata.num_rows
                check_schema(schema, component_schema(name), str(path))
            except DatasetError as e:
                errors.append(str(e))
                continue
            if rows != f.rows:
                errors.append(f"{path}: {rows} rows; expected {f.rows} as listed in {source}")
            readable.add(path)
    bar.close()
    return count, total


def _check_chain_shards(chain: list[_Level], errors: list[str]) -> None:
    for child, parent in itertools.pairwise(chain):
        if child.manifest.shard_names != parent.manifest.shard_names:
            errors.append(
                f"{child.root / MANIFEST_FILE}: shards {list(child.manifest.shard_names)} differ "
                f"from the parent's {list(parent.manifest.shard_names)} ({parent.root})"
            )


def _owner(chain: list[_Level], component: str) -> _Level | None:
    return next((level for level in chain if component in level.manifest.components), None)


def _read_keys(
    path: Path,
    readable: set[Path],
    errors: list[str],
    columns: tuple[str, ...] | None = FRAME_KEY,
    component: str | None = None,
) -> pa.Table:
    """Columns of a file that opened (all for None), page checksums verified (and, for a
    `component`, columns a later format revision added filled in); a file that cannot be read
    is reported once and raises _Unreadable for the checks needing it."""
    try:
        chosen = None if columns is None else list(columns)
        return read_table(_readable(path, readable), chosen, component=component)
    except DatasetError as e:
        errors.append(str(e))
        readable.discard(path)
        raise _Unreadable from None


class _Unreadable(Exception):
    """A file already reported as unreadable: checks needing it are skipped."""


def _check_frames(
    chain: list[_Level], errors: list[str], readable: set[Path]
) -> list[FrameKeys] | None:
    """Each level's frame accounting; returns the frames keys of each shard of chain[0]."""
    result: list[FrameKeys] | None = None
    for level in reversed(chain):
        owner = _owner(chain[chain.index(level) :], comp.FRAMES)
        if owner is None:
            return None
        manifest, source = level.manifest, level.root / MANIFEST_FILE
        shard_keys: list[FrameKeys] = []
        splits: Counter[str] = Counter()
        log_splits: dict[str, set[str]] = {}
        for i in range(len(owner.manifest.shards)):
            path = owner.root / owner.manifest.components[comp.FRAMES][i].path
            try:
                table = _read_keys(path, readable, errors, (*FRAME_KEY, "split"))
            except _Unreadable:
                return None
            keys = FrameKeys.of(table)
            shard_keys.append(keys)
            split_column = [str(s) for s in table.column("split").to_pylist()]
            splits.update(split_column)
            for log, split in zip(keys.log_id.tolist(), split_column, strict=True):
                log_splits.setdefault(str(log), set()).add(split)
            if i < len(manifest.shards):
                entry = manifest.shards[i]
                if entry.rows != len(keys):
                    errors.append(
                        f"{path}: {len(keys)} frames; expected {entry.rows} as {source} lists "
                        f"for shard {entry.name!r}"
                    )
                if entry.log_ids != keys.log_ids():
                    errors.append(
                        f"{path}: logs {list(keys.log_ids())}; expected {list(entry.log_ids)} as "
                        f"{source} lists for shard {entry.name!r}"
                    )
        if owner is level and shard_keys:
            try:
                check_unique(
                    FrameKeys(
                        log_id=np.concatenate([k.log_id for k in shard_keys]),
                        frame_id=np.concatenate([k.frame_id for k in shard_keys]),
                    ),
                    f"{level.root}/frames",
                )
            except DatasetError as e:
                errors.append(str(e))
        if dict(splits) != manifest.splits:
            errors.append(f"{source}: splits {manifest.splits}; the frames hold {dict(splits)}")
        for log, held in sorted(log_splits.items()):
            if len(held) > 1:
                # a log's frames are near-copies of each other: split across train and test,
                # the model would be scored on what it trained on
                errors.append(
                    f"{owner.root}/frames: log {log!r} is in splits {sorted(held)}; expected "
                    "each log's frames in one split"
                )
        total = sum(splits.values())
        if manifest.num_frames != total or sum(manifest.splits.values()) != manifest.num_frames:
            errors.append(
                f"{source}: num_frames {manifest.num_frames}; expected {total} (the frames held, "
                "and the sum of splits)"
            )
        result = shard_keys
    return result


def _check_alignment(
    level: _Level, chain: list[_Level], errors: list[str], readable: set[Path]
) -> None:
    """Every own sharded component of `level` (= chain[0]) against the frames it resolves to.

    A level's own frames are checked against its parent's, if it has a parent.
    """
    for name, files in level.manifest.components.items():
        if not comp.is_sharded(name):
            continue
        frames_owner = _owner(chain[1:] if name == comp.FRAMES else chain, comp.FRAMES)
        if frames_owner is None:
            continue
        reference_files = frames_owner.manifest.components[comp.FRAMES]
        for f, ref in zip(files, reference_files, strict=False):
            path, reference = level.root / f.path, frames_owner.root / ref.path
            against = f"frames shard {reference}"
            try:
                keys = FrameKeys.of(_read_keys(path, readable, errors))
                reference_keys = FrameKeys.of(_read_keys(reference, readable, errors))
            except _Unreadable:
                continue
            try:
                if comp.is_per_frame(name):
                    check_aligned(reference_keys, keys, str(path), against)
                else:
                    positions = frame_positions(reference_keys, keys, str(path), against)
                    check_grouped(positions, keys, str(path))
            except DatasetError as e:
                errors.append(str(e))


def _check_calibration(
    chain: list[_Level], frames: list[FrameKeys], errors: list[str], readable: set[Path]
) -> None:
    """One row per (log, sensor), covering every sensor component for every log."""
    merged = arrays.empty_table(CALIBRATION)
    for level in reversed(chain):
        files = level.manifest.components.get(comp.CALIBRATION)
        if not files:
            continue
        path = level.root / files[0].path
        try:
            table = _read_keys(path, readable, errors, None, component=comp.CALIBRATION)
        except _Unreadable:
            return
        try:
            calib.check_unique(table, str(path))
        except DatasetError as e:
            errors.append(str(e))
        merged = calib.override(merged, table)
    kinds = {
        (log, sensor): kind
        for log, sensor, kind in zip(
            merged.column("log_id").to_pylist(),
            merged.column("sensor").to_pylist(),
            merged.column("kind").to_pylist(),
            strict=True,
        )
    }
    logs = dict.fromkeys(log for keys in frames for log in keys.log_ids())
    components = {name for level in chain for name in level.manifest.components}
    missing = []
    for name in sorted(components):
        kind = comp.sensor_kind(name)
        if kind is None:
            continue
        sensor = comp.sensor_name(name)
        for log in logs:
            got = kinds.get((log, sensor))
            if got is None:
                missing.append((log, sensor))
            elif got != kind:
                errors.append(
                    f"calibration of ({log!r}, {sensor!r}): kind {got!r}; expected {kind!r} as "
                    f"for component {name!r}"
                )
    if missing:
        where = [str(level.root / comp.CALIBRATION_FILE) for level in chain]
        errors.append(
            f"{' / '.join(where)}: no calibration for (log_id, sensor) {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}; expected a row for every sensor of every log"
        )


def _readable(path: Path, readable: set[Path]) -> Path:
    if path not in readable:
        raise _Unreadable
    return path


def _check_sensors(chain: list[_Level], errors: list[str]) -> None:
    """The manifest's sensors and the sensor components agree."""
    level = chain[0]
    source = level.root / MANIFEST_FILE
    components = {name for lvl in chain for name in lvl.manifest.components}
    declared = {
        f"{kind}/{name}" for kind, entries in level.manifest.sensors.items() for name in entries
    }
    held = {name for name in components if comp.sensor_kind(name) is not None}
    for name in sorted(held - declared):
        errors.append(f"{source}: component {name!r} has no entry under 'sensors'")
    for name in sorted(declared - held):
        errors.append(f"{source}: sensor {name!r} is declared but no component {name!r} exists")
