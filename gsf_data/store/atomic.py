"""Atomic file replacement: a file appears under its final name complete, or not at all."""

from __future__ import annotations

import contextlib
import os
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gsf_data.errors import GsfError
from gsf_data.store import strict_json

# what an existing path other than a regular file is, by its lstat mode, for the message
_KINDS = (
    (stat.S_ISLNK, "symlink"),
    (stat.S_ISDIR, "directory"),
    (stat.S_ISFIFO, "FIFO"),
    (stat.S_ISCHR, "device"),
    (stat.S_ISBLK, "device"),
    (stat.S_ISSOCK, "socket"),
)


def temporary_sibling(path: Path) -> Path:
    """A unique temporary name beside `path`.

    Same directory, so `os.replace` is a rename within one file system; the leading dot makes
    pandas/pyarrow/Spark directory scans skip it while it is being written.
    """
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")


def fsync_file(path: Path) -> None:
    """Flush a file's data to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_directory(path: Path) -> None:
    """Flush a directory entry (a rename) to disk; a no-op where the OS does not allow it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_replaceable(path: Path) -> None:
    """GsfError unless `path` is a regular file or absent: a rename would replace a symlink,
    a FIFO, a device or a directory itself rather than write through it."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISREG(mode):
        return
    kind = next((name for test, name in _KINDS if test(mode)), "special file")
    raise GsfError(f"{path}: is a {kind}; expected a regular file or a new path")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces `path`, on error it is removed.

    The temporary file is fsynced before the rename and the directory after it, so after a
    crash `path` holds either its previous content or the complete new one. GsfError, before
    anything is written, where `path` exists and is no regular file (`check_replaceable`).
    """
    check_replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    try:
        yield tmp
        fsync_file(tmp)
        os.replace(tmp, path)
    finally:
        # After a successful replace tmp no longer exists; after an error it must not linger.
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    fsync_directory(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically (see `atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: Path, obj: Any) -> None:
    """Write `obj` to `path` atomically as JSON: indent=2, keys in insertion order, one trailing
    newline, UTF-8 (ASCII-escaped, json's default).

    Every JSON record gsf writes (manifest, shard commits, job records, run.json, metrics)
    goes through here so their bytes stay identical however they are produced. Strict JSON:
    a NaN or infinite value raises GsfError naming `path` and the value's key path
    (`strict_json.dumps`), and nothing is written.
    """
    atomic_write_bytes(path, (strict_json.dumps(obj, str(path)) + "\n").encode("utf-8"))
