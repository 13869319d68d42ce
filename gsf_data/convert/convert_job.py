"""`gsf-data convert`: logs and benchmark folders into a gsf dataset, one job per input.

Each input is one log (KITTI: one log per frame, as its frames are unrelated) written as
shards `part-IIIII-CCCC` of at most `frames_per_shard` frames, so memory stays bounded
whatever the log size. Before anything is written the inputs' sensors are compared
(`input_plan.check_same_sensors`) and a log given twice, by path or content, is refused
(`input_plan.check_distinct`). The job holds the output's lock for its whole run
(`jobs.output_lock`: a second job on the same output fails at once) and claims the output
for its input list and settings (`jobs.job_output`: an unfinished output of another input
list is refused, naming what differs; a non-empty folder that is no gsf job's is refused).
Each input's work is staged under its identity (`input_records`): a rerun reuses it only for
the same file, never by position. A finished dataset with the same inputs is left as it is,
and the rerun reports what the first run did, errors included. A corrupt file ends its log at
the last good message: the frames before it are kept and the error reported (with `strict`,
nothing is published and the output removed).
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import pyarrow as pa

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.frame_sources import frames_of
from gsf_data.convert.input_plan import (
    InputPlan,
    check_distinct,
    check_same_sensors,
    fingerprint,
)
from gsf_data.convert.input_records import InputResult, load_result, prepare_input, write_result
from gsf_data.jobs.job_output import claim_output, differences
from gsf_data.jobs.output_lock import LOCK_FILE, output_lock
from gsf_data.jobs.output_paths import InputPath, check_outside_inputs
from gsf_data.jobs.shard_jobs import Executor, run_shard_jobs
from gsf_data.store.finalize import finalize
from gsf_data.store.frame import Frame
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.manifest import MANIFEST_FILE, Manifest
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import FRAMES_PER_ROW_GROUP, committed_shard
from gsf_data.store.shard_stream import ShardStream
from gsf_data.store.staging import STAGING_DIR
from gsf_data.store.tables import calibration_table

COMMAND = "gsf-data convert"
FRAMES_PER_SHARD = 200
MAX_SHARD_BYTES = 256 * 2**20  # flush a shard early when its frames hold this much
_OUR_ENTRIES = {
    STAGING_DIR,
    LOCK_FILE,
    "frames",
    "lidar",
    "camera",
    "boxes",
    "calibration.parquet",
}

__all__ = ["COMMAND", "ConvertReport", "InputResult", "convert", "convert_input"]


@dataclass(frozen=True)
class ConvertReport:
    """Results by input, the dataset's manifest (None if nothing was published), and for a
    dataset that was already finished from these inputs (`finished_before`; nothing was
    converted) the results its conversion recorded.

    up_to_date: finished before and nothing to report; a finished conversion that reported
    errors is not up to date, so a rerun reports its results and errors again, as the first
    run did (the same lines, the same exit status).
    """

    results: list[InputResult]
    manifest: Manifest | None
    up_to_date: bool = False
    finished_before: bool = False

    @property
    def errors(self) -> list[str]:
        return [r.error for r in self.results if r.error]


def shard_of(index: int, chunk: int) -> str:
    return f"part-{index:05d}-{chunk:04d}"


def _frame_bytes(frame: Frame) -> int:
    return sum(12 * len(s) for s in frame.lidar.values()) + sum(
        len(c.data) for c in frame.camera.values()
    )


class _ShardWriter:
    """Streams frames into the input's numbered shards, one row group at a time.

    Frames are turned into tables FRAMES_PER_ROW_GROUP at a time and handed to a ShardStream,
    so memory holds a row group rather than a shard; the shards are those `write_shard` would
    make of the same frames. A shard already committed (a resumed run) is not rewritten. A full
    shard is committed on a background thread (its last row groups, the footers and fsyncs
    of ~150 MB of files) while the next one fills; at most one commit is in flight, and
    `finish` waits for it.
    """

    def __init__(self, root: Path, index: int, frames_per_shard: int) -> None:
        self.root, self.index, self.frames_per_shard = root, index, frames_per_shard
        self.batch: list[Frame] = []
        self.first: Frame | None = None
        self.stream: ShardStream | None = None
        self.count = 0
        self.calibration: dict[str, list[SensorCalibration]] = {}
        self.shards: list[str] = []
        self.bytes = 0
        self.total = 0
        self._committer: ThreadPoolExecutor | None = None
        self._committing: Future[object] | None = None

    def add(self, frame: Frame, calibration: list[SensorCalibration]) -> None:
        if self.first is None:
            self.first = frame
            name = shard_of(self.index, len(self.shards))
            if committed_shard(self.root, name) is None:
                self.stream = ShardStream(self.root, name)
        else:
            _check_sensors(self.first, frame)
        self.batch.append(frame)
        self.calibration.setdefault(frame.log_id, calibration)
        self.bytes += _frame_bytes(frame)
        self.total += 1
        self.count += 1
        if len(self.batch) >= FRAMES_PER_ROW_GROUP:
            self._write_batch()
        if self.count >= self.frames_per_shard or self.bytes >= MAX_SHARD_BYTES:
            self.flush()

    def _write_batch(self) -> None:
        if self.batch and self.stream is not None:
            self.stream.append(frame_tables(self.batch))
        self.batch = []

    def flush(self) -> None:
        """End the current shard (commit what it holds)."""
        if self.first is None:
            return
        self._write_batch()
        if self.stream is not None:
            calibration = pa.concat_tables(
                [calibration_table(log, calibs) for log, calibs in self.calibration.items()]
            )
            self._wait_for_commit()
            if self._committer is None:
                self._committer = ThreadPoolExecutor(1, "gsf-shard-commit")
            self._committing = self._committer.submit(self.stream.commit, calibration)
        self.shards.append(shard_of(self.index, len(self.shards)))
        self.batch, self.first, self.stream = [], None, None
        self.count, self.bytes = 0, 0
        self.calibration = {}

    def finish(self) -> None:
        """End the current shard and wait until every shard is committed."""
        self.flush()
        self._wait_for_commit()

    def _wait_for_commit(self) -> None:
        if self._committing is not None:
            committing, self._committing = self._committing, None
            committing.result()

    def abort(self) -> None:
        """Drop the current shard's uncommitted rows (no-op once flushed); a shard already
        being committed is let finish (it is whole), its error not raised again."""
        if self.stream is not None:
            self.stream.abort()
        self.batch, self.first, self.stream = [], None, None
        with contextlib.suppress(BaseException):
            self._wait_for_commit()
        if self._committer is not None:
            self._committer.shutdown(wait=True)
            self._committer = None


def _check_sensors(first: Frame, frame: Frame) -> None:
    """As `frame_tables` checks within a call: every frame of a shard has the same sensors."""
    if sorted(frame.lidar) != sorted(first.lidar) or sorted(frame.camera) != sorted(first.camera):
        raise ValueError(
            f"frame_tables: frame ({frame.log_id!r}, {frame.frame_id}) has lidar "
            f"{sorted(frame.lidar)} and camera {sorted(frame.camera)}; expected "
            f"{sorted(first.lidar)} and {sorted(first.camera)} as in the first frame"
        )


def _sensor_info(calibration: list[SensorCalibration]) -> dict[str, dict[str, dict[str, Any]]]:
    info: dict[str, dict[str, dict[str, Any]]] = {"lidar": {}, "camera": {}}
    for c in calibration:
        entry: dict[str, Any] = {"source": c.model} if c.model else {}
        if c.kind == "camera":
            entry |= {"width": c.width, "height": c.height}
        info[c.kind][c.sensor] = entry
    return info


def convert_input(
    root: Path,
    plan: InputPlan,
    strict: bool,
    frames_per_shard: int,
    identity: dict[str, Any] | None = None,
) -> InputResult:
    """Convert one input into its shards and record the result under the input's `identity`
    (default: its fingerprint now); the unit of the job's workers."""
    if identity is None:
        identity = fingerprint([plan])[0]
    prepare_input(root, plan.index, identity)
    writer = _ShardWriter(root, plan.index, frames_per_shard)
    result = InputResult(
        plan.index, plan.path, plan.log_id, skipped=[list(s) for s in plan.skipped]
    )
    stats: dict[str, Any] = {}
    calibration: list[SensorCalibration] = []
    try:
        try:
            for frame, calibration in frames_of(plan, stats):
                if plan.split is not None:
                    frame = dataclasses.replace(frame, split=plan.split)
                writer.add(frame, calibration)
        except CorruptInputError as e:
            kept = 0 if strict else writer.total
            kept_text = (
                "nothing published (strict conversion)"
                if strict
                else f"kept the {kept} frames before it"
            )
            result.error = f"{e}; {kept_text}"
        if result.error is None or not strict:
            writer.finish()
    finally:
        writer.abort()
    result.shards, result.frames = (
        writer.shards,
        writer.total if result.error is None or not strict else 0,
    )
    assembler = stats.get("assembler")
    if assembler is not None:
        result.misses = dict(assembler.stats.misses)
        result.invalid_points = assembler.stats.invalid_points
        result.identity_poses = assembler.stats.identity_poses
        result.labels_without_frame = assembler.stats.labels_without_frame
    result.missing_files = list(stats.get("missing_files", []))
    result.notes = list(stats.get("notes", []))
    if calibration:
        result.sensors = _sensor_info(calibration)
    write_result(root, identity, result)
    return result


def _remove_output(root: Path, existed: bool) -> None:
    """Remove an unfinished output this job created, or one holding only its entries."""
    if not root.exists() or (root / MANIFEST_FILE).exists():
        return
    if not existed or {p.name for p in root.iterdir()} <= _OUR_ENTRIES:
        shutil.rmtree(root, ignore_errors=True)


def convert(
    plans: Sequence[InputPlan],
    out: Path | str,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    strict: bool = False,
    frames_per_shard: int = FRAMES_PER_SHARD,
    progress: bool = True,
) -> ConvertReport:
    """Convert every planned input into the dataset at `out` (resuming, see module docstring).

    Raises ConversionError, before anything is written, for inputs of different sensors, a
    log given twice (by path or content) or a finished dataset of other inputs (naming what
    differs), and for input that cannot be converted at all (missing calibration, no frames,
    with `strict` any corrupt input) after removing a partial output it created.
    DatasetError, with nothing written, while another job writes `out`, for an unfinished
    output of another input list or settings (naming what differs), and for a non-empty
    folder that is no gsf job's output.
    """
    root = Path(out)
    _check_outside_inputs(root, plans)
    check_same_sensors(plans)
    prints = fingerprint(plans)
    check_distinct(plans, prints)
    claim = _claim(plans, frames_per_shard)
    if (root / MANIFEST_FILE).exists():
        return _finished(root, prints, claim)
    existed = root.exists()
    with output_lock(root):
        if (root / MANIFEST_FILE).exists():  # finished by a job that held the lock before
            return _finished(root, prints, claim)
        claim_output(root, COMMAND, claim)
        executor = executor or Executor(workers=workers)
        todo = [
            (p, identity)
            for p, identity in zip(plans, prints, strict=True)
            if load_result(root, p.index, identity) is None
        ]
        job: Callable[[int], object] = partial(
            _run_plan, root, {p.index: (p, identity) for p, identity in todo}, strict,
            frames_per_shard,
        )  # fmt: skip
        try:
            run_shard_jobs(
                job,
                [p.index for p, _ in todo],
                executor=executor,
                names={p.index: str(p.path) for p in plans}.__getitem__,
                desc="convert logs",
                progress=progress,
            )
        except BaseException:
            # an output with no committed shard holds nothing worth resuming
            if strict or not any((root / STAGING_DIR / "commits").glob("*.json")):
                _remove_output(root, existed)
            raise
        return _publish(root, plans, prints, executor, strict, frames_per_shard, existed)


def _publish(
    root: Path,
    plans: Sequence[InputPlan],
    prints: list[dict[str, Any]],
    executor: Executor,
    strict: bool,
    frames_per_shard: int,
    existed: bool,
) -> ConvertReport:
    """Finalize the dataset from every input's recorded result (or remove it, see convert)."""
    results = [
        load_result(root, p.index, identity) for p, identity in zip(plans, prints, strict=True)
    ]
    missing = [p.path for p, r in zip(plans, results, strict=True) if r is None]
    if missing:
        raise ConversionError(f"{root}: no complete conversion record for {missing}")
    done = [r for r in results if r is not None]
    errors = [r.error for r in done if r.error]
    if strict and errors:
        _remove_output(root, existed)
        raise ConversionError("; ".join(errors))
    shards = [s for r in done for s in r.shards]
    if not shards:
        _remove_output(root, existed)
        raise ConversionError("no frames converted" + (f": {'; '.join(errors)}" if errors else ""))
    sensors: dict[str, dict[str, dict[str, Any]]] = {"lidar": {}, "camera": {}}
    for r in done:
        for kind, entries in r.sensors.items():
            sensors[kind].update(entries)
    manifest = finalize(
        root,
        shards,
        sensors=sensors,
        provenance={
            "command": COMMAND,
            "spec": _claim(plans, frames_per_shard),
            "inputs": prints,
            "errors": errors,
            # what each input gave, so a rerun on the finished dataset reports it again
            "results": [asdict(r) for r in done],
            "frames_per_input": {r.path: r.frames for r in done},
            "executor": executor.provenance(),
        },
    )
    return ConvertReport(done, manifest)


def _check_outside_inputs(root: Path, plans: Sequence[InputPlan]) -> None:
    """GsfError unless `root` lies outside every input, its labels, topic map and sensor
    file (and holds none): an output inside an input folder would become part of that input,
    whose identity would then change with every run, and an input inside the output would be
    written over."""
    inputs: list[InputPath] = [("", plan.path) for plan in plans]
    inputs += [("labels", p.labels) for p in plans]
    inputs += [("topic map", p.topic_map.source) for p in plans if p.topic_map is not None]
    inputs += [("sensor file", p.sensor_file.source) for p in plans if p.sensor_file is not None]
    check_outside_inputs(root, inputs)


def _claim(plans: Sequence[InputPlan], frames_per_shard: int) -> dict[str, Any]:
    """What a conversion's output is claimed for: the whole input list, in order, and the
    settings that shape its shards. Each input's content is judged input by input
    (`input_records`), so a replaced file is converted again rather than refused."""
    labels = next((p.labels for p in plans if p.labels is not None), None)
    return {
        "inputs": [str(Path(p.path).resolve()) for p in plans],
        "labels": None if labels is None else str(Path(labels).resolve()),
        "frames_per_shard": frames_per_shard,
    }


def _finished(root: Path, prints: list[dict[str, Any]], claim: dict[str, Any]) -> ConvertReport:
    """The report of a dataset finished from these inputs and settings: the results its
    conversion recorded; ConversionError naming what differs when it was made otherwise."""
    existing = Manifest.load(root)
    recorded = existing.provenance.get("inputs")
    if recorded != prints:
        raise ConversionError(
            f"{root}: already holds a dataset made from other inputs; expected an empty output "
            f"directory or one converted from these inputs; differs in: "
            f"{_input_differences(recorded, prints)}"
        )
    settings = existing.provenance.get("spec")
    if settings != claim:
        raise ConversionError(
            f"{root}: already holds a dataset converted from these inputs with other settings; "
            f"expected an empty output directory or one converted with these; differs in: "
            f"{'; '.join(differences(settings, claim)) if settings else 'no settings recorded'}"
        )
    stored = existing.provenance.get("results") or []
    results = [r for r in map(InputResult.from_json, stored) if r is not None]
    errors = [r.error for r in results if r.error]
    return ConvertReport(results, existing, up_to_date=not errors, finished_before=True)


def _input_differences(recorded: Any, prints: list[dict[str, Any]]) -> str:
    """Input by input (by path, not position), what differs between two fingerprints."""
    if not isinstance(recorded, list) or not all(isinstance(r, dict) for r in recorded):
        return f"the recorded inputs are unreadable ({str(recorded)[:80]})"
    before = {r.get("path"): r for r in recorded}
    now = {p["path"]: p for p in prints}
    parts = [f"{path}: not an input now" for path in before if path not in now]
    parts += [f"{path}: not an input then" for path in now if path not in before]
    for path, entry in now.items():
        changed = differences(before[path], entry) if path in before else []
        if changed:
            parts.append(f"{path}: {', '.join(changed)}")
    if not parts:
        parts.append(f"the input order {list(before)}, now {list(now)}")
    return "; ".join(parts)


def _run_plan(
    root: Path,
    plans: dict[int, tuple[InputPlan, dict[str, Any]]],
    strict: bool,
    frames_per_shard: int,
    index: int,
) -> InputResult:
    plan, identity = plans[index]
    return convert_input(root, plan, strict, frames_per_shard, identity)
