"""Claiming the output directory of a dataset-writing job (synth, convert, simulate-lidar,
visibility).

A job records its command and settings in `_staging/job.json` before writing any shard, so
that a rerun resumes only the same job: a finished output with the same settings is left as
it is, and an interrupted or finished output of other settings is refused, naming what
differs, rather than mixed. A claim is made while holding the output's lock
(`jobs.output_lock`), so the staging it judges is no other live job's.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gsf_data.errors import DatasetError
from gsf_data.jobs.input_identity import file_identity
from gsf_data.jobs.output_lock import LOCK_FILE
from gsf_data.store.atomic import write_json
from gsf_data.store.manifest import MANIFEST_FILE, Manifest, manifest_sha256
from gsf_data.store.manifest_checks import parent_changed
from gsf_data.store.staging import STAGING_DIR

JOB_FILE = "job.json"
# entries of an output that are the writing machinery's, not anybody's data
_MACHINERY = {STAGING_DIR, LOCK_FILE}


def as_json(spec: dict[str, Any]) -> Any:
    """`spec` as it reads back from JSON (tuples become lists), for comparisons."""
    return json.loads(json.dumps(spec))


def job_record_path(root: Path) -> Path:
    """Where a job's claim waits while it runs: `_staging/job.json`."""
    return Path(root) / STAGING_DIR / JOB_FILE


def differences(recorded: Any, expected: Any, where: str = "") -> list[str]:
    """What differs between two JSON values, one phrase per differing leaf ("seed 11, now
    12"; for lists of names, which are missing and which are new)."""
    if isinstance(recorded, Mapping) and isinstance(expected, Mapping):
        out = []
        for key in [*recorded, *(k for k in expected if k not in recorded)]:
            name = f"{where}.{key}" if where else str(key)
            if key not in expected:
                out.append(f"{name} {_show(recorded[key])}, now absent")
            elif key not in recorded:
                out.append(f"{name} absent, now {_show(expected[key])}")
            else:
                out += differences(recorded[key], expected[key], name)
        return out
    if recorded == expected:
        return []
    name = where or "value"
    if _names(recorded) and _names(expected) and set(recorded) != set(expected):
        gone = [v for v in recorded if v not in expected]
        new = [v for v in expected if v not in recorded]
        parts = [f"without {gone}" if gone else "", f"with {new}" if new else ""]
        return [f"{name} {recorded}, now {' and '.join(p for p in parts if p)}"]
    return [f"{name} {_show(recorded)}, now {_show(expected)}"]


def _show(value: Any, limit: int = 60) -> str:
    """`value` for a message: its repr, shortened (a hash or a topic map says enough in 60)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def _names(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def parent_identity(parent: Path | str) -> dict[str, Any]:
    """What a derived output's shards were computed from: the parent's absolute path and its
    manifest's identity (`input_identity`), so a parent rewritten in place since is not
    mistaken for the one an interrupted job read."""
    path = os.path.normpath(Path(parent).absolute())
    return {"path": path, "manifest": file_identity(Path(path) / MANIFEST_FILE)}


def claim_output(
    root: Path | str, command: str, spec: dict[str, Any], parent: Path | str | None = None
) -> Manifest | None:
    """Prepare `root` for `command` with `spec`, or return its manifest if that job is done.

    parent: the input dataset of a derived output, which a finished output must also name and
    an interrupted one must have been computed from (`parent_identity`). DatasetError where
    `root` holds another dataset, an interrupted job with other settings or parent (the
    message names what differs), or unrelated files. Staging without a job record (a writer
    that died before claiming) is not provably this job's and is removed. With a manifest in
    place nothing is written, so checking a finished output needs no lock.
    """
    root = Path(root)
    spec = as_json(spec)
    if (root / MANIFEST_FILE).exists():
        return _finished(root, command, spec, parent)
    job = job_record_path(root)
    record: dict[str, Any] = {"command": command, "spec": spec}
    if parent is not None:
        record["parent"] = parent_identity(parent)
    if job.exists():
        try:
            recorded = json.loads(job.read_text())
        except (OSError, ValueError):
            recorded = None
        if recorded != record:
            readable = isinstance(recorded, dict)
            what = "; ".join(differences(recorded, record)) if readable else "unreadable record"
            interrupted = recorded.get("command") if isinstance(recorded, dict) else None
            raise DatasetError(
                f"{job}: an interrupted job ({interrupted!r}) is in {root}; expected the same "
                f"command, settings and input to resume it (or remove {root}); differs in: "
                f"{what}"
            )
        return None
    if root.exists() and any(p.name not in _MACHINERY for p in root.iterdir()):
        raise DatasetError(
            f"{root}: exists and is not empty, and is no unfinished gsf job's output (no "
            f"{STAGING_DIR}/{JOB_FILE}); expected an empty output directory"
        )
    shutil.rmtree(root / STAGING_DIR, ignore_errors=True)
    job.parent.mkdir(parents=True, exist_ok=True)
    write_json(job, record)
    return None


def _finished(
    root: Path, command: str, spec: dict[str, Any], parent: Path | str | None
) -> Manifest:
    """The manifest of `root` when `command` finished it with `spec` (and `parent`)."""
    manifest = Manifest.load(root)
    provenance = manifest.provenance
    recorded_parent = (
        None if manifest.parent is None else os.path.normpath(root.absolute() / manifest.parent)
    )
    wanted_parent = None if parent is None else os.path.normpath(Path(parent).absolute())
    # the same parent path holding another dataset than the one this output was made from
    changed = None if parent is None else parent_changed(root, manifest, Path(parent))
    same_parent = parent is None or (recorded_parent == wanted_parent and changed is None)
    if provenance.get("command") == command and provenance.get("spec") == spec and same_parent:
        return manifest
    recorded = {
        "command": provenance.get("command"),
        "spec": provenance.get("spec"),
        **({"parent": recorded_parent} if parent is not None else {}),
        **({"parent manifest sha256": manifest.parent_sha256} if changed else {}),
    }
    wanted = {
        "command": command,
        "spec": spec,
        **({"parent": wanted_parent} if parent is not None else {}),
        **({"parent manifest sha256": manifest_sha256(Path(parent))} if changed and parent else {}),
    }
    raise DatasetError(
        f"{root}: already holds a dataset made with other settings (command "
        f"{provenance.get('command')!r}, settings {provenance.get('spec')}, parent "
        f"{manifest.parent!r}); expected an empty output directory or one `{command}` "
        f"wrote with {spec}; differs in: {'; '.join(differences(recorded, wanted))}"
    )
