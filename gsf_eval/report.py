"""`gsf-eval report`: RUN_DIR/eval/ with metrics.json, report.md and the plots."""

from __future__ import annotations

import os
import re
import shutil
from concurrent.futures import Future
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from gsf_data.jobs.output_lock import output_lock
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.store.atomic import atomic_path, atomic_write_bytes, write_json
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import file_sha256
from gsf_eval.evaluate import evaluate_run
from gsf_eval.figure_pool import FigurePool
from gsf_eval.gallery_index import GALLERY, GalleryEntry, choose_frames, gallery_markdown
from gsf_eval.ground_truth import GroundTruth
from gsf_eval.metrics import ClassMetrics, Evaluation
from gsf_eval.outcomes import PREDICTIONS_SHA256, BoxOutcomes
from gsf_eval.protocols import PROTOCOLS
from gsf_eval.run_dir import METRICS as TRAINING_LOG
from gsf_eval.run_dir import RunInfo, read_run
from gsf_eval.settings import EvalSettings
from gsf_eval.training_log import read_training_log

METRICS = "metrics.json"
MATCHES = "matches.parquet"
LOSS_CURVE = "loss_curve.png"
GALLERY_FRAMES = 3  # per reason: most misses, most false positives
REPORT = "report.md"
AP_VS_DISTANCE = "ap_vs_distance.png"
PR_CURVE = "pr_curve.png"
# where a report is written before it replaces the earlier one (inside the output: same disk)
STAGING = ".report-staging"
# every file a report may write at its top level: a new report removes an earlier one's
REPORT_FILES = (
    METRICS,
    MATCHES,
    REPORT,
    AP_VS_DISTANCE,
    PR_CURVE,
    LOSS_CURVE,
    *(f"{name}.png" for name in PROTOCOLS if name != "gsf"),  # protocols.sections.figure_name
)
# the gallery's pictures (gsf_eval.gallery): RANK_REASON_LOG_FRAME.png
GALLERY_PICTURE = re.compile(r"^\d{2}_(misses|false_positives)_.+_\d{6,}\.png$")


def report_run(
    run_dir: Path | str,
    settings: EvalSettings | None = None,
    *,
    gt: Path | str | GroundTruth | None = None,
    split: str | None = None,
    visibility: Path | str | None = None,
    out: Path | str | None = None,
    gallery: int = GALLERY_FRAMES,
    figures: FigurePool | None = None,
) -> tuple[Evaluation, RunInfo, Path]:
    """Evaluate a run and write its report to `out` (default RUN_DIR/eval); see evaluate_run.

    gallery: frames per reason (most misses, most false positives) drawn for the report's
    gallery when the ground truth is a dataset (0: none). figures: where the figures are
    drawn (default: in this process); the command passes one whose helper process started
    before the evaluation, so the drawing runs beside it. The output's lock is held from
    before the evaluation (a second report into it fails at once) until the report is in
    place; see write_report.
    """
    info = read_run(run_dir)
    out_dir = Path(out) if out is not None else info.eval_dir
    # the default is RUN/eval: the ground truth is the input a report must stay out of
    truth = gt if gt is not None else info.dataset
    check_outside_inputs(
        out_dir,
        dataset_inputs(truth.dataset)
        if isinstance(truth, GroundTruth)
        else [("ground truth", truth)],
    )
    with output_lock(out_dir):
        evaluation, run = evaluate_run(run_dir, settings, gt=gt, split=split, visibility=visibility)
        # the reader the evaluation read the ground truth through (frame keys cached)
        dataset = evaluation.outcomes.dataset if evaluation.outcomes is not None else None
        _write_locked(
            evaluation,
            out_dir,
            title=run.name,
            run=run,
            dataset=dataset,
            gallery=gallery,
            figures=figures,
        )
    return evaluation, run, out_dir


def write_report(
    evaluation: Evaluation,
    out_dir: Path,
    *,
    title: str,
    run: RunInfo | None = None,
    dataset: Dataset | None = None,
    gallery: int = GALLERY_FRAMES,
    figures: FigurePool | None = None,
) -> list[Path]:
    """metrics.json, matches.parquet, report.md, ap_vs_distance.png and pr_curve.png in
    `out_dir`; each benchmark protocol's figure (nuscenes.png, waymo.png); with the run, its
    loss curve (loss_curve.png, from metrics.jsonl); with the dataset, the gallery.

    The report is written as a whole: into `out_dir/.report-staging/` first, then moved into
    place, an earlier report's files that this one does not write (a protocol's figure, the
    gallery's pictures; REPORT_FILES, GALLERY_PICTURE) removed; other files in `out_dir` are
    left alone. The whole write holds `out_dir`'s lock (`gsf_data.jobs.output_lock`): a
    second report into it meanwhile fails at once, naming the process writing. Should
    anything fail, the earlier report stays as it was.

    The figures are handed to `figures` first (default: drawn here), so a helper process draws
    them while this one writes the tables; report.md waits only for the gallery's entries.
    """
    with output_lock(out_dir):
        return _write_locked(
            evaluation,
            out_dir,
            title=title,
            run=run,
            dataset=dataset,
            gallery=gallery,
            figures=figures,
        )


def _write_locked(
    evaluation: Evaluation,
    out_dir: Path,
    *,
    title: str,
    run: RunInfo | None,
    dataset: Dataset | None,
    gallery: int,
    figures: FigurePool | None,
) -> list[Path]:
    """write_report's work, `out_dir`'s lock held."""
    stage = out_dir / STAGING
    # what a report that died under the lock left half written
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    try:
        staged = _write_files(evaluation, stage, title, run, dataset, gallery, figures)
        return _move_into_place(stage, staged, out_dir)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _write_files(
    evaluation: Evaluation,
    out_dir: Path,
    title: str,
    run: RunInfo | None,
    dataset: Dataset | None,
    gallery: int,
    figures: FigurePool | None,
) -> list[Path]:
    """Every file of the report, written into `out_dir`; their paths."""
    with FigurePool(background=False) if figures is None else nullcontext(figures) as pool:
        drawn = _submit_figures(evaluation, out_dir, title, run, dataset, gallery, pool)
        metrics = out_dir / METRICS
        write_json(metrics, evaluation.to_json())
        written = [metrics]
        if evaluation.outcomes is not None:
            predictions = None if run is None else run.path / "predictions.parquet"
            written.append(_write_matches(evaluation.outcomes, out_dir / MATCHES, predictions))
        entries: list[GalleryEntry] = [] if drawn.gallery is None else drawn.gallery.result()
        text = markdown_report(evaluation, title)
        if entries:
            text += "\n" + "\n".join(gallery_markdown(entries))
        if drawn.loss_curve is not None:
            text += f"\n## Training\n\n![loss curve]({LOSS_CURVE})\n"
        report = out_dir / REPORT
        atomic_write_bytes(report, text.encode())
        plots = [future.result() for future in drawn.plots]
        loss_curve = [] if drawn.loss_curve is None else [drawn.loss_curve.result()]
    return [*written, *loss_curve, report, *plots, *(out_dir / e.path for e in entries)]


def _move_into_place(stage: Path, staged: list[Path], out_dir: Path) -> list[Path]:
    """The staged report's files moved from `stage` into `out_dir`, replacing the earlier
    report's (each rename atomic); the earlier report's files the new one lacks removed
    first. report.md and metrics.json go last: once they are new, so is everything else."""
    relative = [path.relative_to(stage) for path in staged]
    new = {str(r) for r in relative}
    for name in _earlier_report(out_dir):
        if name not in new:
            (out_dir / name).unlink(missing_ok=True)
    last = {REPORT, METRICS}
    ordered = [r for r in relative if str(r) not in last] + [r for r in relative if str(r) in last]
    if any(r.parent != Path(".") for r in ordered):
        (out_dir / GALLERY).mkdir(exist_ok=True)
    for r in ordered:
        os.replace(stage / r, out_dir / r)
    gallery_dir = out_dir / GALLERY
    if gallery_dir.is_dir() and not any(gallery_dir.iterdir()):
        gallery_dir.rmdir()
    return [out_dir / r for r in relative]


def _earlier_report(out_dir: Path) -> list[str]:
    """The files of a report in `out_dir` (relative names): REPORT_FILES and the gallery's
    pictures, nothing else."""
    names = [name for name in REPORT_FILES if (out_dir / name).is_file()]
    gallery_dir = out_dir / GALLERY
    if gallery_dir.is_dir():
        names += [
            f"{GALLERY}/{p.name}"
            for p in sorted(gallery_dir.iterdir())
            if p.is_file() and GALLERY_PICTURE.match(p.name)
        ]
    return names


@dataclass(frozen=True)
class _Drawing:
    """The report's figures being drawn: the gallery (its entries), the loss curve, the plots."""

    gallery: Future[list[GalleryEntry]] | None
    loss_curve: Future[Path] | None
    plots: list[Future[Path]]


def _submit_figures(
    evaluation: Evaluation,
    out_dir: Path,
    title: str,
    run: RunInfo | None,
    dataset: Dataset | None,
    gallery: int,
    pool: FigurePool,
) -> _Drawing:
    settings = evaluation.settings
    head = evaluation.headline
    drawn_gallery = None
    outcomes = evaluation.outcomes
    frames = [] if outcomes is None or dataset is None else choose_frames(outcomes, gallery)
    if outcomes is not None and frames:
        drawn_gallery = pool.submit(
            "gsf_eval.gallery:write_gallery",
            frames,
            outcomes.in_frames([f.frame for f in frames]),
            dataset,
            out_dir,
        )
    loss_curve = None
    log_path = None if run is None else run.path / TRAINING_LOG
    if log_path is not None and log_path.is_file():
        log = read_training_log(log_path)
        if len(log):
            loss_curve = pool.submit(
                "gsf_eval.plots:plot_loss_curve",
                log,
                out_dir / LOSS_CURVE,
                title=f"{title}: training",
            )
    plots = [
        pool.submit(
            "gsf_eval.plots:plot_ap_vs_distance",
            [(f"{title}: {head.category}", head.ap_by_distance)],
            out_dir / AP_VS_DISTANCE,
            title=f"{head.category}: BEV AP by distance ({describe_settings(settings)})",
            iou_threshold=settings.iou_threshold,
        ),
        pool.submit(
            "gsf_eval.plots:plot_precision_recall",
            [(m.category, m.curve, m.ap) for m in _with_truth(evaluation)],
            out_dir / PR_CURVE,
            title=f"{title}: precision-recall, BEV IoU >= {settings.iou_threshold:g}",
        ),
        *(
            pool.submit("gsf_eval.protocols.sections:plot_protocol", result, out_dir, title)
            for result in evaluation.protocols.values()
        ),
    ]
    return _Drawing(gallery=drawn_gallery, loss_curve=loss_curve, plots=plots)


def _write_matches(outcomes: BoxOutcomes, path: Path, predictions: Path | None) -> Path:
    """matches.parquet (gsf_eval/outcomes.py), written whole or not at all, with the sha256
    of the `predictions` file it scored in its metadata (where there is one)."""
    import pyarrow.parquet as pq

    table = outcomes.table()
    if predictions is not None and predictions.is_file():
        metadata = {**(table.schema.metadata or {}), PREDICTIONS_SHA256: file_sha256(predictions)}
        table = table.replace_schema_metadata(metadata)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, write_page_checksum=True)
    return path


def describe_settings(settings: EvalSettings) -> str:
    """One line saying what was measured, e.g. "IoU 0.5, all-points AP, < 50 m"."""
    parts = [f"IoU {settings.iou_threshold:g}", f"{settings.ap_style} AP"]
    if settings.max_range is not None:
        parts.append(f"< {settings.max_range:g} m")
    if settings.visible_in:
        parts.append(f"visible in {' and '.join(settings.visible_in)}")
    return ", ".join(parts)


def summary_table(evaluation: Evaluation) -> str:
    """The short plain-text table the command prints."""
    settings = evaluation.settings
    lines = [
        f"{evaluation.num_frames} frames; {describe_settings(settings)}; depth: "
        f"{_depth_axis(settings)}; intervals: {_bootstrap_note(settings)}",
        f"{'class':<14}{'AP (%)':>8}{'95 % interval':>16}{'depth err (cm)':>16}{'GT':>9}"
        f"{'TP':>9}{'FP':>9}",
    ]
    for m in _ordered(evaluation):
        lines.append(
            f"{m.category:<14}{percent(m.ap):>8}{interval(m.ap_interval):>16}"
            f"{centimetres(m.mean_depth_error_m):>16}"
            f"{m.num_gt:>9}{m.num_tp:>9}{m.num_fp:>9}"
        )
    head = evaluation.headline
    rings = " ".join(
        f"{r.min_m:g}-{r.max_m:g}:{percent(r.ap)}"
        + ("" if r.ap_interval is None else f" {interval(r.ap_interval)}")
        for r in head.ap_by_distance
        if r.num_gt
    )
    lines.append(f"{head.category} AP (%) by distance (m): {rings or 'no ground truth'}")
    if evaluation.protocols:
        from gsf_eval.protocols.sections import summary_lines

        for result in evaluation.protocols.values():
            lines += summary_lines(result)
    return "\n".join(lines)


def markdown_report(evaluation: Evaluation, title: str) -> str:
    settings = evaluation.settings
    head = evaluation.headline
    out = [
        f"# Evaluation: {title}",
        "",
        f"- ground truth: `{evaluation.ground_truth}` ({evaluation.num_frames} frames)",
        f"- predictions: `{evaluation.predictions}`",
        f"- headline class: {head.category}; BEV IoU >= {settings.iou_threshold:g}; "
        f"AP style {settings.ap_style}",
        f"- region: {_region(settings)}",
        f"- depth: {_depth_axis(settings)}",
        "",
    ]
    if evaluation.warnings:
        out += ["**Warnings**", "", *(f"- {w}" for w in evaluation.warnings), ""]
    out += [
        "## Summary",
        "",
        "| class | AP (%) | 95 % interval | mean depth error (cm) | GT | GT ignored | detections "
        "| TP | FP | dropped (ignored GT) | dropped (outside) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in _ordered(evaluation):
        out.append(
            f"| {m.category} | {percent(m.ap)} | {interval(m.ap_interval)} | "
            f"{centimetres(m.mean_depth_error_m)} | "
            f"{m.num_gt} | {m.num_gt_ignored} | {m.num_pred} | {m.num_tp} | {m.num_fp} | "
            f"{m.num_pred_ignored} | {m.num_pred_outside} |"
        )
    out += [
        "",
        f"## {head.category}: AP by distance",
        "",
        "A true positive counts in its ground truth's ring, a false positive in its own. "
        f"Intervals: {_bootstrap_note(settings)}.",
        "",
        "| distance (m) | AP (%) | 95 % interval | GT | TP | FP | mean depth error (cm) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in head.ap_by_distance:
        out.append(
            f"| {r.min_m:g}-{r.max_m:g} | {percent(r.ap)} | {interval(r.ap_interval)} | "
            f"{r.num_gt} | {r.num_tp} | "
            f"{r.num_fp} | {centimetres(r.mean_depth_error_m)} |"
        )
    out += [
        "",
        f"![AP by distance]({AP_VS_DISTANCE})",
        "",
        f"![precision-recall]({PR_CURVE})",
        "",
    ]
    if evaluation.protocols:
        from gsf_eval.protocols.sections import protocol_markdown

        for result in evaluation.protocols.values():
            out += protocol_markdown(result)
    return "\n".join(out)


def percent(ap: float | None) -> str:
    return "n/a" if ap is None else f"{100.0 * ap:.1f}"


def interval(bounds: tuple[float, float] | None) -> str:
    """A bootstrap interval of an AP in percent, e.g. "[61.2, 74.0]"; "n/a" without one."""
    return "n/a" if bounds is None else f"[{100 * bounds[0]:.1f}, {100 * bounds[1]:.1f}]"


def _bootstrap_note(settings: EvalSettings) -> str:
    if settings.bootstrap == 0:
        return "none (--bootstrap 0)"
    return (
        f"95 % percentile bootstrap over frames, {settings.bootstrap} resamples, seed "
        f"{settings.bootstrap_seed}"
    )


def centimetres(metres: float | None) -> str:
    return "n/a" if metres is None else f"{100.0 * metres:.1f}"


def _ordered(evaluation: Evaluation) -> list[ClassMetrics]:
    """The headline class first, then the others by name."""
    head = evaluation.headline
    return [head, *(m for m in evaluation.per_class if m.category != head.category)]


def _with_truth(evaluation: Evaluation) -> list[ClassMetrics]:
    return [m for m in _ordered(evaluation) if m.num_gt > 0]


def _region(settings: EvalSettings) -> str:
    parts = []
    if settings.max_range is not None:
        parts.append(f"ground range < {settings.max_range:g} m")
    if settings.visible_in:
        parts.append(
            f"visible in {', '.join(settings.visible_in)} (fraction > {settings.min_visible:g})"
        )
    return "; ".join(parts) if parts else "everything"


def _depth_axis(settings: EvalSettings) -> str:
    if settings.depth_axis is None:
        return "ground-plane range from the ego origin"
    return f"along the optical axis of camera {settings.depth_axis}"
