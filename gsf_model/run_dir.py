"""Writing the run directory: checkpoints, predictions.parquet and run.json.

The layout itself (file names, PREDICTION_SCHEMA, run.json's format, fields, status values
and latency object) is the torch-free contract in `gsf_eval.run_dir`, which gsf-eval reads
by; this module holds only what needs torch or the model's types. Every file is written to a
temporary name and renamed into place.
"""

from __future__ import annotations

import hashlib
import json
import platform
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from gsf_data.errors import GsfError
from gsf_data.jobs.job_output import as_json, differences
from gsf_data.jobs.output_lock import LOCK_FILE
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.store.atomic import atomic_path, write_json
from gsf_data.store.manifest import MANIFEST_FILE
from gsf_eval.run_dir import (
    CHECKPOINTS_DIR,
    LATENCY,
    METRICS,
    PREDICTION_SCHEMA,
    PREDICTIONS,
    RUN_FORMAT,
    RUN_JSON,
    RUN_VERSION,
    latency_entry,
)
from gsf_model.heads import Detections

if TYPE_CHECKING:
    from gsf_data.store.dataset import Dataset

__all__ = [
    "DATASET_SHA256",
    "atomic_torch_save",
    "check_predict_output",
    "check_same_run",
    "check_train_output",
    "dataset_sha256",
    "predictions_table",
    "versions",
    "write_predictions",
    "write_run_json",
]


DATASET_SHA256 = "dataset_manifest_sha256"
"""The checkpoint key of the dataset's identity when its run started (`dataset_sha256`)."""


def dataset_sha256(dataset: Path) -> str:
    """Hex sha256 of the dataset's manifest.json bytes: its identity. The manifest lists every
    shard's size and sha256 (and its splits, sensors and provenance), so a dataset converted
    again, replaced or edited in place has another."""
    return hashlib.sha256((Path(dataset) / MANIFEST_FILE).read_bytes()).hexdigest()


def atomic_torch_save(obj: Any, path: Path) -> None:
    """torch.save to `path` atomically (a checkpoint is complete or absent)."""
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def predictions_table(
    keys: Sequence[tuple[str, int]], detections: Sequence[Detections], classes: Sequence[str]
) -> pa.Table:
    """One row per detection (ego frame, metres, radians) for frames `keys`, in
    PREDICTION_SCHEMA."""
    log_ids: list[str] = []
    frame_ids: list[int] = []
    categories: list[str] = []
    boxes = [np.zeros((0, 7))]
    scores = [np.zeros(0)]
    for (log_id, frame_id), det in zip(keys, detections, strict=True):
        log_ids += [log_id] * len(det.label)
        frame_ids += [frame_id] * len(det.label)
        categories += [classes[int(k)] for k in det.label]
        boxes.append(det.boxes)
        scores.append(det.score.astype(np.float64))
    b = np.concatenate(boxes)
    columns: dict[str, Any] = {"log_id": log_ids, "frame_id": frame_ids, "category": categories}
    for i, name in enumerate(("x", "y", "z", "length", "width", "height", "yaw")):
        columns[name] = b[:, i]
    columns["score"] = np.concatenate(scores)
    return pa.table(columns, schema=PREDICTION_SCHEMA)


def write_predictions(run: Path, table: pa.Table) -> Path:
    """predictions.parquet of the run directory, written atomically."""
    path = run / PREDICTIONS
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_page_checksum=True)
    return path


def versions() -> dict[str, str]:
    try:
        gsf = metadata.version("gsf")
    except metadata.PackageNotFoundError:
        gsf = "unknown"
    return {
        "gsf": gsf,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def write_run_json(run: Path, content: Mapping[str, Any]) -> Path:
    """run.json (`gsf_eval.run_dir.RunJson`): the format header, then `content`, versions and
    the creation time; when content's timings hold a latency, also its "latency_ms" object
    (`gsf_eval.run_dir.latency_entry`, what gsf-eval reads)."""
    body = {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        **content,
        "versions": versions(),
        "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    latency = latency_entry(content.get("timings") or {})
    if latency is not None:
        body[LATENCY] = latency
    path = run / RUN_JSON
    write_json(path, body)
    return path


def check_same_run(
    saved: Mapping[str, Any],
    config: Mapping[str, Any],
    dataset: Path,
    path: Path,
    manifest_sha256: str | None = None,
) -> None:
    """GsfError (field "resume") unless the checkpoint `saved` (read from `path`, i.e.
    RUN/checkpoints/NAME) was trained with `config` (a config's raw table) on `dataset` as it
    is now (`manifest_sha256`, its `dataset_sha256` now): a resume continues the same run, and
    weights of another config or dataset would go on silently under this run's name.
    Checkpoints written before the dataset was recorded are judged by their config alone, and
    those written before its identity was (DATASET_SHA256) by their config and dataset path:
    old run directories resume as before."""

    def comparable(raw: Mapping[str, Any]) -> Any:
        # loader workers change no result, so a resume may use others
        return as_json({**raw, "train": {**raw.get("train", {}), "num_workers": None}})

    changed = differences(comparable(saved["config"]), comparable(config))
    if saved.get("dataset", str(dataset)) != str(dataset):
        changed.append(f"dataset {saved['dataset']}, now {dataset}")
    if changed:
        raise GsfError(
            f"{path}: is a checkpoint of another run ({'; '.join(changed)}); expected the "
            "config and dataset it was trained with, or a new run directory",
            field="resume",
        )
    # run directories from before the identity was recorded hold none: they resume as before
    recorded = saved.get(DATASET_SHA256)
    if recorded is not None and manifest_sha256 is not None and recorded != manifest_sha256:
        raise GsfError(
            f"{path.parent.parent} was trained on {dataset} as it was (manifest sha256 "
            f"{str(recorded)[:12]}...), which has changed since; expected the same dataset",
            field="resume",
        )


def check_train_output(out: Path, dataset: Dataset) -> None:
    """GsfError unless `out` may become (or is) this training's run directory: outside the
    dataset and its parents (`check_outside_inputs`), and new, empty or a run directory (one
    with run.json, checkpoints/ or metrics.jsonl) rather than a folder of other files."""
    check_outside_inputs(out, dataset_inputs(dataset))
    entries = {p.name for p in out.iterdir()} - {LOCK_FILE} if out.is_dir() else set()
    if entries and not entries & {RUN_JSON, CHECKPOINTS_DIR, METRICS}:
        raise GsfError(
            f"{out}: exists and is not empty, and is no gsf run directory (no {RUN_JSON}, "
            f"{CHECKPOINTS_DIR}/ or {METRICS}); expected a new or empty directory, or a run "
            "to resume"
        )


def check_predict_output(out: Path, run: Path, dataset: Dataset) -> None:
    """GsfError unless `out` may take a prediction run's files: outside the training run and
    the dataset (`check_outside_inputs`), and no training run directory, whose run.json and
    predictions it would replace."""
    check_outside_inputs(out, [("run directory", run), *dataset_inputs(dataset)])
    try:
        kind = json.loads((out / RUN_JSON).read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        kind = None
    if kind == "train" or (out / CHECKPOINTS_DIR).exists():
        raise GsfError(
            f"{out}: is a training run directory ({RUN_JSON} of kind 'train' or "
            f"{CHECKPOINTS_DIR}/); expected a new directory or one `gsf-model predict` wrote"
        )
