"""The cheap checks `Dataset.open` makes of a manifest before trusting it: no file is read.

`check_manifest_files`: every listed file exists with its recorded size. `parent_changed`: a
derived dataset's parent is still the one it was made from. `resolved_problem`: the manifest's
`resolved` files are those its components and parents hold (plain tools read that list, so a
hand-edited path must not point them elsewhere). `check_manifest_counts`:
the manifest's frame counts agree with each other, so a hand-edited `num_frames` (or shard
rows) cannot make a reader index frames that are not there. The Parquet files' own row counts
are compared with the records when each file is first opened (`parquet_read.check_footer_rows`),
and `validate` compares everything with the files' contents.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

from gsf_data.errors import DatasetError
from gsf_data.store import component as comp
from gsf_data.store.manifest import MANIFEST_FILE, FileRecord, Manifest, manifest_sha256


def check_manifest_files(root: Path, manifest: Manifest) -> None:
    """Every listed file exists with its recorded size, one per shard where sharded."""
    source = root / MANIFEST_FILE
    for name, files in manifest.components.items():
        if comp.is_sharded(name):
            expected = [comp.shard_file(name, s) for s in manifest.shard_names]
            if [f.path for f in files] != expected:
                raise DatasetError(
                    f"{source}: component {name!r} lists files {[f.path for f in files]}; "
                    f"expected one per shard: {expected}"
                )
        for f in files:
            path = root / f.path
            try:
                size = path.stat().st_size
            except OSError:
                raise DatasetError(
                    f"{path}: missing; expected the {name!r} file listed in {source}"
                ) from None
            if size != f.bytes:
                raise DatasetError(
                    f"{path}: {size} bytes; expected {f.bytes} as listed in {source} (the file "
                    "was replaced after the manifest was written, e.g. by an unfinished rewrite)"
                )


def check_manifest_counts(root: Path, manifest: Manifest) -> None:
    """`num_frames`, the sum of `splits`, the sum of the shards' rows and each per-frame file's
    rows agree; DatasetError naming the manifest and both numbers otherwise."""
    source = root / MANIFEST_FILE
    in_shards = sum(s.rows for s in manifest.shards)
    if manifest.num_frames != in_shards:
        raise DatasetError(
            f"{source}: num_frames is {manifest.num_frames} but its shards hold {in_shards} "
            "frames (the sum of shards[].rows); expected the two to agree (the manifest was "
            "edited or damaged; gsf-data validate compares both with the files)"
        )
    in_splits = sum(manifest.splits.values())
    if in_splits != manifest.num_frames:
        raise DatasetError(
            f"{source}: splits {manifest.splits} sum to {in_splits} frames but num_frames is "
            f"{manifest.num_frames}; expected the two to agree"
        )
    for name, files in manifest.components.items():
        if not comp.is_per_frame(name):
            continue
        for shard, f in zip(manifest.shards, files, strict=False):
            if f.rows != shard.rows:
                raise DatasetError(
                    f"{source}: components.{name} lists {f.rows} rows for {f.path} but shard "
                    f"{shard.name!r} holds {shard.rows} frames; expected one row per frame"
                )


def parent_changed(root: Path, manifest: Manifest, parent_root: Path) -> str | None:
    """The problem, naming both, where the parent's manifest is not the one this dataset
    was derived from (its recorded sha256), else None; manifests written before gsf recorded
    it are not checked."""
    if manifest.parent_sha256 is None:
        return None
    actual = manifest_sha256(parent_root)
    if actual == manifest.parent_sha256:
        return None
    return (
        f"{root / MANIFEST_FILE}: the parent {parent_root} has changed since this dataset was "
        f"derived from it (its manifest's sha256 is {actual[:12]}..., recorded "
        f"{manifest.parent_sha256[:12]}...); expected the parent it was made from (make this "
        "dataset again from the new parent)"
    )


Level = tuple[Path, Mapping[str, Sequence[FileRecord]]]


class _Chained(Protocol):
    """What `levels` needs of a parent (a `Dataset`: manifest_checks cannot import it)."""

    @property
    def root(self) -> Path: ...

    @property
    def manifest(self) -> Manifest: ...

    @property
    def parent(self) -> _Chained | None: ...


def levels(
    root: Path, components: Mapping[str, Sequence[FileRecord]], parent: _Chained | None
) -> list[Level]:
    """(root, components) of a dataset and then of each of its parents, nearest first."""
    found: list[Level] = [(root, components)]
    while parent is not None:
        found.append((parent.root, parent.manifest.components))
        parent = parent.parent
    return found


def expected_resolved(levels: Sequence[Level]) -> dict[str, tuple[str, ...]]:
    """Every component's files relative to the first level's root (POSIX): the nearest
    level's that holds it; calibration's at every level, nearest first. levels: (root,
    components) of a dataset and then of each of its parents, nearest first."""
    here = levels[0][0].absolute()
    resolved: dict[str, tuple[str, ...]] = {}
    for root, components in levels:
        for name, files in components.items():
            paths = tuple(
                Path(os.path.relpath(root.absolute() / f.path, here)).as_posix() for f in files
            )
            if name == comp.CALIBRATION:
                resolved[name] = resolved.get(name, ()) + paths
            elif name not in resolved:
                resolved[name] = paths
    return resolved


def resolved_problem(levels: Sequence[Level], manifest: Manifest) -> str | None:
    """The first component whose `resolved` files in the first level's manifest differ from
    `expected_resolved`, as a message naming both lists; None where they agree (or the
    manifest predates the list)."""
    if not manifest.resolved:
        return None
    expected = expected_resolved(levels)
    for name in sorted(set(expected) | set(manifest.resolved)):
        got, want = manifest.resolved.get(name, ()), expected.get(name, ())
        if tuple(got) != tuple(want):
            return (
                f"{levels[0][0] / MANIFEST_FILE}: resolved.{name} lists {list(got)[:3]}; "
                f"expected the files its components and parents hold: {list(want)[:3]}"
            )
    return None
