"""The dataset manifest: `manifest.json`, the last file a write puts in place.

Its presence is what makes a directory a finished dataset; it lists every file with its rows,
size and sha256 so readers can detect a replaced file cheaply (size) and `validate` thoroughly
(hash). The JSON layout is documented in `docs/format.md`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gsf_data.errors import DatasetError
from gsf_data.store import strict_json
from gsf_data.store.atomic import write_json
from gsf_data.store.component import SENSOR_KINDS, check_component, check_name
from gsf_data.store.schema import FORMAT_NAME, FORMAT_VERSION

MANIFEST_FILE = "manifest.json"

_EXPECTED = f"a JSON object written by gsf with format {FORMAT_NAME!r} and version {FORMAT_VERSION}"


def file_sha256(path: Path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks so shard size does not bound memory."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class FileRecord:
    """One file of a component: `path` relative to the dataset root (POSIX), its row count,
    size in bytes and hex sha256.

    footer_sha256: hex sha256 of the Parquet footer (`parquet_read.footer_sha256`), which
    readers compare when they first open the file (the footer has no checksum of its own;
    pages have theirs); None for files recorded before gsf wrote it, which are not checked.
    """

    path: str
    rows: int
    bytes: int
    sha256: str
    footer_sha256: str | None = None

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "path": self.path,
            "rows": self.rows,
            "bytes": self.bytes,
            "sha256": self.sha256,
        }
        if self.footer_sha256 is not None:
            # absent rather than null, so records of older files stay as they were
            data["footer_sha256"] = self.footer_sha256
        return data

    @staticmethod
    def from_json(data: Any, where: str) -> FileRecord:
        obj = _object(data, where)
        footer = obj.get("footer_sha256")
        if footer is not None and not isinstance(footer, str):
            raise DatasetError(
                f"{where}: field 'footer_sha256' must be a str, got {type(footer).__name__}"
            )
        return FileRecord(
            path=_typed(obj, "path", str, where),
            rows=_count(obj, "rows", where),
            bytes=_count(obj, "bytes", where),
            sha256=_typed(obj, "sha256", str, where),
            footer_sha256=footer,
        )

    @staticmethod
    def of(root: Path, relative: str, rows: int) -> FileRecord:
        """Record an existing file under `root` (hashes it)."""
        path = root / relative
        return FileRecord(
            path=relative, rows=rows, bytes=path.stat().st_size, sha256=file_sha256(path)
        )


@dataclass(frozen=True)
class ShardEntry:
    """One shard: its name (e.g. "part-00000"), number of frames and the logs it holds."""

    name: str
    rows: int
    log_ids: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "rows": self.rows, "log_ids": list(self.log_ids)}

    @staticmethod
    def from_json(data: Any, where: str) -> ShardEntry:
        obj = _object(data, where)
        log_ids = _typed(obj, "log_ids", list, where)
        if not all(isinstance(x, str) for x in log_ids):
            raise DatasetError(f"{where}.log_ids: expected a list of strings")
        return ShardEntry(
            name=_typed(obj, "name", str, where),
            rows=_count(obj, "rows", where),
            log_ids=tuple(log_ids),
        )


@dataclass(frozen=True)
class Manifest:
    """The contents of `manifest.json`.

    parent: path of the parent dataset relative to this dataset's root, or None.
    parent_sha256: hex sha256 of the parent's manifest.json as it was when this dataset was
        derived from it (a replaced or rewritten parent is then an error on open, not a mix of
        two datasets); None without a parent, and in manifests written before gsf recorded it.
    sensors: {"lidar": {name: info}, "camera": {name: info}}, info free-form JSON.
    splits: {split: number of frames}; num_frames: their sum.
    shards: in dataset order; global frame index i runs through them in this order.
    components: {component name: files}; sharded components list one file per shard, in shard
        order; "calibration" lists its single file.
    provenance: free-form JSON (command, spec, seed, gsf version, created_at, ...).
    resolved: {component name: paths relative to this dataset's root (POSIX) of the files
        that hold it, this dataset's or an ancestor's}, so plain tools find every component
        of a derived dataset without walking its parents; "calibration" lists every level's
        file, nearest first (the reader lays a child's rows over its parents'). Empty in
        manifests written before gsf recorded it.
    """

    parent: str | None
    sensors: dict[str, dict[str, dict[str, Any]]]
    splits: dict[str, int]
    num_frames: int
    shards: tuple[ShardEntry, ...]
    components: dict[str, tuple[FileRecord, ...]]
    provenance: dict[str, Any] = field(default_factory=dict)
    resolved: dict[str, tuple[str, ...]] = field(default_factory=dict)
    parent_sha256: str | None = None
    format: str = FORMAT_NAME
    version: int = FORMAT_VERSION

    @property
    def shard_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.shards)

    def files(self) -> list[FileRecord]:
        """Every file this manifest lists (not the parent's)."""
        return [f for files in self.components.values() for f in files]

    def to_json(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "version": self.version,
            "parent": self.parent,
            **({"parent_sha256": self.parent_sha256} if self.parent_sha256 else {}),
            "num_frames": self.num_frames,
            "splits": dict(self.splits),
            "sensors": {kind: dict(self.sensors.get(kind, {})) for kind in SENSOR_KINDS},
            "shards": [s.to_json() for s in self.shards],
            "components": {
                name: [f.to_json() for f in files] for name, files in self.components.items()
            },
            "provenance": self.provenance,
            **(
                {"resolved": {name: list(paths) for name, paths in self.resolved.items()}}
                if self.resolved
                else {}
            ),
        }

    @staticmethod
    def from_json(data: Any, source: str) -> Manifest:
        """Parse manifest JSON; `source` (the file) is named in every error."""
        obj = _object(data, source)
        fmt = obj.get("format")
        if fmt != FORMAT_NAME:
            raise DatasetError(f"{source}: format is {fmt!r}; expected {_EXPECTED}")
        version = obj.get("version")
        if version != FORMAT_VERSION:
            raise DatasetError(
                f"{source}: format version {version!r} is not supported; this gsf reads "
                f"version {FORMAT_VERSION}"
            )
        parent = obj.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise DatasetError(f"{source}: 'parent' must be a path string or null")
        parent_sha256 = obj.get("parent_sha256")
        if parent_sha256 is not None and not _is_sha256(parent_sha256):
            raise DatasetError(
                f"{source}: 'parent_sha256' is {parent_sha256!r}; expected 64 hex digits"
            )

        sensors_obj = _object(obj.get("sensors", {}), f"{source}: sensors")
        sensors: dict[str, dict[str, dict[str, Any]]] = {}
        for kind in SENSOR_KINDS:
            entries = _object(sensors_obj.get(kind, {}), f"{source}: sensors.{kind}")
            sensors[kind] = {
                check_name(name, f"{source}: {kind} sensor"): _object(
                    info, f"{source}: sensors.{kind}.{name}"
                )
                for name, info in entries.items()
            }
        unknown = set(sensors_obj) - set(SENSOR_KINDS)
        if unknown:
            raise DatasetError(
                f"{source}: sensors has unknown kinds {sorted(unknown)}; expected lidar, camera"
            )

        splits_obj = _object(obj.get("splits"), f"{source}: splits")
        splits = {name: _count(splits_obj, name, f"{source}: splits") for name in splits_obj}
        shards = tuple(
            ShardEntry.from_json(s, f"{source}: shards[{i}]")
            for i, s in enumerate(_typed(obj, "shards", list, source))
        )
        components: dict[str, tuple[FileRecord, ...]] = {}
        for name, files in _object(obj.get("components"), f"{source}: components").items():
            try:
                check_component(name)
            except DatasetError as e:
                raise DatasetError(f"{source}: components: {e}") from None
            if not isinstance(files, list):
                raise DatasetError(f"{source}: components.{name}: expected a list of files")
            components[name] = tuple(
                FileRecord.from_json(f, f"{source}: components.{name}[{i}]")
                for i, f in enumerate(files)
            )
        return Manifest(
            parent=parent,
            parent_sha256=parent_sha256,
            sensors=sensors,
            splits=splits,
            num_frames=_count(obj, "num_frames", source),
            shards=shards,
            components=components,
            provenance=_object(obj.get("provenance", {}), f"{source}: provenance"),
            resolved=_resolved(obj.get("resolved", {}), f"{source}: resolved"),
        )

    @staticmethod
    def load(root: Path) -> Manifest:
        """Read `root/manifest.json`; any problem is one DatasetError naming the file."""
        path = Path(root) / MANIFEST_FILE
        if not Path(root).is_dir():
            problem = "not a directory" if Path(root).exists() else "does not exist"
            raise DatasetError(f"{root}: {problem}; expected a gsf dataset directory")
        if not path.is_file():
            hint = (
                " (a write was started here but not finalized)"
                if (Path(root) / "_staging").exists()
                else ""
            )
            raise DatasetError(f"{path}: no manifest; expected a gsf dataset directory{hint}")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise DatasetError(
                f"{path}: cannot read manifest ({e}); expected {_EXPECTED}"
            ) from None
        try:
            data = strict_json.loads(text, str(path), DatasetError)
        except json.JSONDecodeError as e:
            raise DatasetError(
                f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg}); "
                f"expected {_EXPECTED}"
            ) from None
        return Manifest.from_json(data, str(path))

    def save(self, root: Path) -> None:
        """Write `root/manifest.json` atomically."""
        write_json(Path(root) / MANIFEST_FILE, self.to_json())


def manifest_sha256(root: Path) -> str:
    """Hex sha256 of `root/manifest.json` (a dataset's identity as a derived one records it)."""
    return file_sha256(Path(root) / MANIFEST_FILE)


def _is_sha256(value: Any) -> bool:
    return (
        isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)
    )


def _resolved(value: Any, where: str) -> dict[str, tuple[str, ...]]:
    out = {}
    for name, paths in _object(value, where).items():
        if not isinstance(paths, list) or not all(isinstance(p, str) and p for p in paths):
            raise DatasetError(f"{where}.{name}: expected a list of relative file paths")
        out[name] = tuple(paths)
    return out


def _object(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise DatasetError(f"{where}: expected a JSON object, got {type(value).__name__}")
    return dict(value)


# Python's types of parsed JSON, by the names JSON gives them (what a hand-editor sees)
_JSON_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    list: "an array",
    dict: "an object",
    type(None): "null",
}


def _json_name(kind: type) -> str:
    return _JSON_NAMES.get(kind, kind.__name__)


def _typed(obj: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in obj:
        raise DatasetError(f"{where}: missing field {key!r}")
    value = obj[key]
    if not isinstance(value, kind):
        shown = "null" if value is None else f"{_json_name(type(value))} {json.dumps(value)[:40]}"
        raise DatasetError(f"{where}: field {key!r} must be {_json_name(kind)}, got {shown}")
    return value


def _count(obj: Mapping[str, Any], key: str, where: str) -> int:
    value = _typed(obj, key, int, where)
    if isinstance(value, bool) or value < 0:
        raise DatasetError(f"{where}: field {key!r} must be a non-negative integer, got {value!r}")
    return int(value)
