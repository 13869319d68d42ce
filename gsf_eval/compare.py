"""`gsf-eval compare`: several runs, measured the same way, in one table and one plot.

Every run is evaluated afresh with the same settings (so a table never mixes definitions);
runs on the same ground truth share one load of it. The table follows the paper's: AP@IoU
(%), mean depth error and inference latency where run.json records it.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from gsf_data.jobs.output_lock import output_lock
from gsf_data.jobs.output_paths import InputPath, check_outside_inputs, dataset_inputs
from gsf_data.store.atomic import atomic_write_bytes
from gsf_eval.errors import EvaluationError
from gsf_eval.evaluate import evaluate_run
from gsf_eval.ground_truth import GroundTruth, load_ground_truth
from gsf_eval.metrics import Evaluation
from gsf_eval.plots import plot_ap_vs_distance
from gsf_eval.report import centimetres, describe_settings, interval, percent
from gsf_eval.run_dir import RunInfo, read_run
from gsf_eval.settings import EvalSettings

TABLE_MD = "comparison.md"
TABLE_CSV = "comparison.csv"
PLOT = "ap_vs_distance.png"


@dataclass(frozen=True)
class ComparedRun:
    """One row of a comparison: the run and its evaluation; label unique among the runs."""

    label: str
    run: RunInfo
    evaluation: Evaluation


def compare_runs(
    run_dirs: Sequence[Path | str],
    settings: EvalSettings | None = None,
    *,
    gt: Path | str | None = None,
    split: str | None = None,
    visibility: Path | str | None = None,
    allow_different_frames: bool = False,
) -> list[ComparedRun]:
    """Evaluate each run with the same settings; see evaluate_run for gt, split, visibility.

    Runs scored on different frames (another split, another dataset, a bare table's frames)
    are refused unless allow_different_frames, which lets them through with the warning of
    `frames_warning` in comparison.md.
    """
    if not run_dirs:
        raise EvaluationError("compare: no run directories given; expected at least one")
    settings = settings or EvalSettings()
    loaded: dict[tuple[str, str | None], GroundTruth] = {}
    results = []
    for run_dir in run_dirs:
        run = read_run(run_dir)
        source = gt if gt is not None else run.dataset
        truth: Path | str | GroundTruth | None = None
        if source is not None:
            use_split = split if split is not None else run.split
            key = (str(Path(source).resolve()), use_split)
            if key not in loaded:
                loaded[key] = load_ground_truth(
                    source,
                    use_split,
                    with_camera_columns=settings.uses_cameras,
                    with_protocol_columns=settings.uses_protocol_columns,
                )
            truth = loaded[key]
        evaluation, run = evaluate_run(
            run_dir, settings, gt=truth, split=split, visibility=visibility
        )
        results.append((run, evaluation))
    labels = _unique_labels([run for run, _ in results])
    runs = [
        ComparedRun(label=label, run=run, evaluation=evaluation)
        for label, (run, evaluation) in zip(labels, results, strict=True)
    ]
    different = frames_warning(runs)
    if different is not None and not allow_different_frames:
        raise EvaluationError(
            f"{different}; expected every run scored on the same frames (the same dataset and "
            "split), or different frames allowed explicitly",
            field="allow_different_frames",
        )
    return runs


def frames_warning(runs: Sequence[ComparedRun]) -> str | None:
    """The line saying that the runs were scored on different frames, naming each run's frame
    count and ground truth (with its split); None when they share their frames."""
    if len({r.evaluation.frames_digest for r in runs}) <= 1:
        return None
    scored = "; ".join(
        f"{r.label}: {r.evaluation.num_frames} frames of {r.evaluation.ground_truth}" for r in runs
    )
    return f"the runs were scored on different frames ({scored}): their figures do not compare"


def write_comparison(runs: Sequence[ComparedRun], out_dir: Path) -> list[Path]:
    """comparison.md, comparison.csv and ap_vs_distance.png (a line per run) in `out_dir`."""
    if not runs:
        raise EvaluationError("compare: nothing to write; expected at least one run")
    check_outside_inputs(out_dir, _inputs(runs))
    settings = runs[0].evaluation.settings
    # one writer at a time (`gsf_data.jobs.output_lock`): a second comparison into the same
    # folder fails at once, naming the process writing
    with output_lock(out_dir):
        markdown = out_dir / TABLE_MD
        atomic_write_bytes(markdown, comparison_markdown(runs).encode())
        table = out_dir / TABLE_CSV
        atomic_write_bytes(table, comparison_csv(runs).encode())
        plot = plot_ap_vs_distance(
            [(r.label, r.evaluation.headline.ap_by_distance) for r in runs],
            out_dir / PLOT,
            title=f"{settings.category}: BEV AP by distance ({describe_settings(settings)})",
            iou_threshold=settings.iou_threshold,
            show_counts=False,
        )
    return [markdown, table, plot]


def _inputs(runs: Sequence[ComparedRun]) -> list[InputPath]:
    """Every compared run directory and the datasets its ground truth came from."""
    found: list[InputPath] = [("run directory", r.run.path) for r in runs]
    for r in runs:
        if r.evaluation.outcomes is not None:
            found += dataset_inputs(r.evaluation.outcomes.dataset)
    return found


def comparison_markdown(runs: Sequence[ComparedRun]) -> str:
    settings = runs[0].evaluation.settings
    iou = f"{settings.iou_threshold:g}"
    devices = sorted({r.run.device for r in runs if r.run.device})
    lines = [
        f"{settings.category}: BEV AP ({describe_settings(settings)}); depth error over matched "
        "objects; latency: mean inference ms per frame"
        + (f" on {', '.join(devices)}" if devices else ""),
        "",
        f"| run | AP@{iou} (%) | 95 % interval | mean depth error (cm) | latency (ms) |"
        + "".join(f" {label} (%) |" for label, _ in _protocol_figures(runs[0])),
        "|---|---:|---:|---:|---:|" + "---:|" * len(_protocol_figures(runs[0])),
    ]
    different = frames_warning(runs)
    if different is not None:
        lines[1:1] = ["", f"**Warning**: {different}."]
    for r in runs:
        head = r.evaluation.headline
        latency = "n/a" if r.run.latency_ms_mean is None else f"{r.run.latency_ms_mean:.1f}"
        lines.append(
            f"| {r.label} | {percent(head.ap)} | {interval(head.ap_interval)} | "
            f"{centimetres(head.mean_depth_error_m)} | "
            f"{latency} |" + "".join(f" {percent(v)} |" for _, v in _protocol_figures(r))
        )
    return "\n".join(lines) + "\n"


def _protocol_figures(run: ComparedRun) -> list[tuple[str, float | None]]:
    """Each chosen benchmark protocol's headline figures, labelled e.g. "nuScenes NDS"."""
    return [
        (f"{result.title} {label}", value)
        for result in run.evaluation.protocols.values()
        for label, value in result.headline_figures()
    ]


def comparison_csv(runs: Sequence[ComparedRun]) -> str:
    """One row per run; AP and its bootstrap interval (ap_low, ap_high) as fractions in
    [0, 1], depth error in metres, latency in ms; then each benchmark protocol's headline
    figures (e.g. nuscenes_nds, waymo_l2_aph) as fractions."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "run",
            "path",
            "category",
            "iou_threshold",
            "ap_style",
            "ap",
            "ap_low",
            "ap_high",
            "mean_depth_error_m",
            "latency_ms_mean",
            "latency_ms_p95",
            "device",
            "num_gt",
            "num_pred",
            "num_tp",
            "num_frames",
            *(_csv_name(label) for label, _ in _protocol_figures(runs[0])),
        ]
    )
    for r in runs:
        head = r.evaluation.headline
        settings = r.evaluation.settings
        writer.writerow(
            [
                r.label,
                str(r.run.path),
                head.category,
                settings.iou_threshold,
                settings.ap_style,
                _blank(head.ap),
                *(("", "") if head.ap_interval is None else map(_blank, head.ap_interval)),
                _blank(head.mean_depth_error_m),
                _blank(r.run.latency_ms_mean),
                _blank(r.run.latency_ms_p95),
                r.run.device or "",
                head.num_gt,
                head.num_pred,
                head.num_tp,
                r.evaluation.num_frames,
                *(_blank(v) for _, v in _protocol_figures(r)),
            ]
        )
    return buffer.getvalue()


def _csv_name(label: str) -> str:
    """ "nuScenes NDS" -> "nuscenes_nds"."""
    return label.lower().replace(" ", "_")


def _blank(value: float | None) -> str:
    return "" if value is None else repr(float(value))


def _unique_labels(runs: Sequence[RunInfo]) -> list[str]:
    """Run names, made unique by their paths where two runs share a name."""
    names = [run.name for run in runs]
    return [f"{run.name} ({run.path})" if names.count(run.name) > 1 else run.name for run in runs]
