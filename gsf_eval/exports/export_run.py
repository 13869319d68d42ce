"""`gsf-eval export RUN --format nuscenes|kitti|av2 --out PATH`: one run's detections in a
benchmark's result format."""

from __future__ import annotations

from pathlib import Path

from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs, output_directory
from gsf_data.store.atomic import atomic_write_bytes
from gsf_eval.errors import EvaluationError
from gsf_eval.exports.av2_detections import write_av2_detections
from gsf_eval.exports.inputs import export_inputs
from gsf_eval.exports.kitti_labels import write_kitti_labels
from gsf_eval.exports.nuscenes_results import nuscenes_results

EXPORT_FORMATS = ("nuscenes", "kitti", "av2")


def export_run(
    run_dir: Path | str,
    fmt: str,
    out: Path | str,
    *,
    dataset: Path | str | None = None,
    split: str | None = None,
    camera: str | None = None,
    kitti_calib: Path | str | None = None,
) -> list[str]:
    """Write RUN_DIR's detections to `out` in `fmt` (EXPORT_FORMATS): a JSON file (nuscenes),
    a directory of label files (kitti) or a feather file (av2). Returns notes for the user."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"format: expected one of {EXPORT_FORMATS}, got {fmt!r}")
    inputs = export_inputs(run_dir, dataset=dataset, split=split)
    out = Path(out)
    check_outside_inputs(
        out,
        [
            ("run directory", run_dir),
            *dataset_inputs(inputs.dataset),
            ("calib folder", kitti_calib if fmt == "kitti" else None),
        ],
    )
    if fmt == "kitti":
        calib = None if kitti_calib is None else Path(kitti_calib)
        if calib is not None and not calib.is_dir():
            raise EvaluationError(
                f"{calib}: {'is not a folder' if calib.exists() else 'does not exist'}; "
                "expected the KITTI calib/ folder of the converted frames",
                field="kitti_calib",
            )
        with output_directory(out):
            return write_kitti_labels(inputs, out, camera, calib)
    if fmt == "av2":
        return write_av2_detections(inputs, out)
    import json  # the one format that needs it

    results, notes = nuscenes_results(inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, json.dumps(results).encode())
    return notes
