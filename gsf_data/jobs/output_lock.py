"""One writer per output: the exclusive lock every dataset-writing job holds for its whole run.

The lock is `fcntl.flock` on `OUTPUT/.gsf-lock`, a file that records who holds it (process id,
host, start time) so a second job on the same output fails at once saying who is writing.
The kernel releases a flock when its process dies however it dies (crash, SIGKILL, power
loss), so a lock file left by a dead writer is simply taken over: no timeout, no guessing
from the process id. The lock file lives in the output itself, not in `_staging/`, because
`finalize` removes `_staging/` while the job still holds the lock.

Under the lock no other writer can be at work, so temporary files found in the output
(`store.atomic`'s hidden `.NAME.<12 hex>.tmp` siblings) are what a dead writer left half
written; they are removed before the job starts. What else a dead writer left (committed
shards, job records) is the claim's to judge (`job_output`): kept only for the same job.

flock works on local file systems; on NFS it depends on the server (Linux clients map it to
POSIX locks), and on some network file systems it does nothing, which this module cannot
detect.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsf_data.errors import DatasetError

LOCK_FILE = ".gsf-lock"
# the names store.atomic.temporary_sibling gives files being written
TEMPORARY_NAME = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")
# how long a second job waits for the holder to have written its record, for the message
_RECORD_WAIT_S = 1.0


@dataclass(frozen=True)
class LockHolder:
    """Who holds (or held) an output's lock: process id, host name, start time (UTC ISO 8601)."""

    pid: int | None
    host: str | None
    started: str | None

    @staticmethod
    def current() -> LockHolder:
        now = datetime.datetime.now(datetime.timezone.utc)
        started = now.isoformat(timespec="seconds").replace("+00:00", "Z")
        return LockHolder(os.getpid(), socket.gethostname(), started)

    @staticmethod
    def parse(text: str) -> LockHolder | None:
        """The holder recorded in a lock file's text; None for an empty or garbled record."""
        try:
            data: Any = json.loads(text)
        except ValueError:
            return None
        if not isinstance(data, dict):
            return None
        pid = data.get("pid")
        return LockHolder(
            pid if isinstance(pid, int) else None,
            str(data["host"]) if data.get("host") is not None else None,
            str(data["started"]) if data.get("started") is not None else None,
        )

    def to_json(self) -> dict[str, Any]:
        return {"pid": self.pid, "host": self.host, "started": self.started}

    def describe(self) -> str:
        """'process 123 on host since 2024-01-01T00:00:00Z', with what is known of it."""
        who = "another process" if self.pid is None else f"process {self.pid}"
        if self.host is not None:
            who += f" on {self.host}"
        return who if self.started is None else f"{who} since {self.started}"


@dataclass(frozen=True)
class HeldLock:
    """The lock this process holds on `root`; `took_over`: the holder recorded by a writer
    that died holding it (None when the output was free)."""

    root: Path
    holder: LockHolder
    took_over: LockHolder | None


@contextlib.contextmanager
def output_lock(root: Path | str, *, wait: bool = False) -> Iterator[HeldLock]:
    """Hold `root`'s writer lock for the block (creating `root` if needed).

    DatasetError at once, naming the holder, when another process holds it; with `wait`,
    block until it is free instead (for a short write that must not fail because another
    one is under way). On entry,
    temporary files a dead writer left are removed; on exit the lock file is removed (and
    `root` too when this call created it and it is left empty).
    """
    root = Path(root)
    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_FILE
    fd, previous = _acquire(path, root, wait)
    try:
        holder = LockHolder.current()
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(holder.to_json()) + "\n").encode(), 0)
        os.fsync(fd)
        remove_temporary_files(root)
        yield HeldLock(root, holder, previous)
    finally:
        # unlink before unlocking: a job that opened this file meanwhile sees on locking it
        # that it is no longer the lock file (`_acquire` checks) and opens the new one
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        os.close(fd)
        if created:
            with contextlib.suppress(OSError):
                root.rmdir()  # only succeeds when the job left nothing


def _acquire(path: Path, root: Path, wait: bool) -> tuple[int, LockHolder | None]:
    """An open descriptor of `path` holding its flock, and the record of a dead holder (or,
    with `wait`, of the last one)."""
    while True:
        # again on each try: a holder that created the output removes it, left empty, as it
        # lets go of the lock this loop may have been waiting for
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _wait_for_record(fd)
            os.close(fd)
            raise DatasetError(
                f"{root} is being written by {holder.describe()}; expected one job at a time "
                "per output directory (wait for it to finish, or write elsewhere)"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, LockHolder.parse(_read(fd))
        os.close(fd)  # its holder removed it as we opened it: lock the new one


def _wait_for_record(fd: int) -> LockHolder:
    """The holder's record, waiting briefly for a holder that has just taken the lock."""
    deadline = time.monotonic() + _RECORD_WAIT_S
    while True:
        holder = LockHolder.parse(_read(fd))
        if holder is not None or time.monotonic() > deadline:
            return holder or LockHolder(None, None, None)
        time.sleep(0.05)


def _read(fd: int) -> str:
    return os.pread(fd, 4096, 0).decode("utf-8", "replace")


def remove_temporary_files(root: Path) -> list[Path]:
    """Remove the temporary files under `root` (see the module docstring); the paths removed.

    Only to be called while holding `root`'s lock: a live writer's files look the same.
    """
    removed = []
    for directory, _, files in os.walk(root):
        for name in files:
            if TEMPORARY_NAME.match(name):
                path = Path(directory) / name
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
                    removed.append(path)
    return removed
