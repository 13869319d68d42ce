"""`gsf-eval`: score a run directory, or compare several. Commands stay thin; see report.py."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from gsf_data.jobs import entry_point
from gsf_data.jobs.entry_point import Program
from gsf_data.jobs.option_types import (
    FINITE_FLOAT,
    NAMES,
    NON_NEGATIVE_INT,
    POSITIVE_FLOAT,
    finite_float,
    ignored_with,
    requires,
)
from gsf_eval.average_precision import AP_STYLES
from gsf_eval.protocols import PROTOCOLS
from gsf_eval.settings import EvalSettings


@click.group("gsf-eval", cls=Program)
def main() -> None:
    """Score detections: BEV AP by distance, mean depth error, reports, comparisons, exports.

    Errors are one `error:` line on stderr (exit 1; 2 for a bad option); --debug shows the
    traceback, --quiet hides progress bars.
    """


# which benchmarks' definitions are scored besides gsf's own (gsf_eval/protocols)
_PROTOCOL_OPTIONS = [
    click.option(
        "--protocol",
        "protocols",
        multiple=True,
        type=click.Choice(PROTOCOLS),
        help="Benchmark protocol to add (repeatable): nuscenes (the devkit's mAP, TP "
        "errors, NDS), waymo (AP and APH at LEVEL_1/LEVEL_2, by range). gsf's own figures "
        "are always computed. [default: gsf]",
    ),
    click.option(
        "--waymo-iou",
        default="3d",
        show_default=True,
        type=click.Choice(["3d", "bev"]),
        help="The IoU the Waymo protocol matches on.",
    ),
]


def _evaluation_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """The options every command shares: where ground truth comes from and what is measured."""
    options = [
        click.option(
            "--gt",
            type=click.Path(path_type=Path),
            help="Ground truth: a dataset, or a boxes Parquet (boxes columns, `valid` "
            "optional; it has no splits: the frames scored are those the predictions cover); "
            "default: the dataset named in run.json.",
        ),
        click.option(
            "--split",
            help="Split of the dataset to evaluate (default: run.json's, else all frames); "
            "refused with a boxes Parquet --gt.",
        ),
        click.option(
            "--category",
            "category",
            default="car",
            show_default=True,
            help="Headline class (one of the ground truth's or the detections' classes); "
            "per-class results cover every class present.",
        ),
        click.option(
            "--iou",
            "iou_threshold",
            default=0.5,
            show_default=True,
            # the range, (0, 1], is EvalSettings' to check
            type=FINITE_FLOAT,
            help="BEV IoU a match needs, in (0, 1].",
        ),
        click.option(
            "--ap-style",
            default="all-points",
            show_default=True,
            type=click.Choice(AP_STYLES),
            help="all-points: area under the precision envelope (VOC 2010+); r40: KITTI's "
            "40 recall points; coco101: COCO's 101.",
        ),
        click.option(
            "--bucket-width",
            default=5.0,
            show_default=True,
            type=POSITIVE_FLOAT,
            help="Width of the radial distance rings, metres (at most 1000 rings out to "
            "--max-range, else past the farthest ground truth).",
        ),
        click.option(
            "--max-range",
            type=POSITIVE_FLOAT,
            help="Evaluate only within this ground range, metres (ground truth beyond is "
            "ignored, detections beyond dropped).",
        ),
        click.option(
            "--visible-in",
            type=NAMES,
            metavar="CAM[,CAM...]",
            help="Evaluate only objects visible in every named camera (visibility component) "
            "and detections centred in every camera's view.",
        ),
        click.option(
            "--min-visible",
            default=0.0,
            show_default=True,
            type=finite_float(0.0, 1.0, high_open=True),
            help="With --visible-in: a box is visible in a camera when its fraction > this.",
        ),
        click.option(
            "--visibility",
            type=click.Path(path_type=Path),
            help="Visibility table (Parquet) to use instead of the dataset's component.",
        ),
        click.option(
            "--depth-axis",
            metavar="CAMERA",
            help="Measure depth along this camera's optical axis (default: ground range).",
        ),
        click.option(
            "--bootstrap",
            default=1000,
            show_default=True,
            type=NON_NEGATIVE_INT,
            help="Resamples of the frames behind each AP's 95 % confidence interval (0: none).",
        ),
        click.option(
            "--bootstrap-seed",
            default=0,
            show_default=True,
            type=NON_NEGATIVE_INT,
            help="Seed of the resamples (the same seed resamples runs on one split alike).",
        ),
        *_PROTOCOL_OPTIONS,
    ]
    # --min-visible and --visibility only refine --visible-in
    command = requires("min_visible", "visible_in")(requires("visibility", "visible_in")(command))
    for option in reversed(options):
        command = option(command)
    return command


def _settings(options: dict[str, Any]) -> EvalSettings:
    visible = options.pop("visible_in") or ()
    return EvalSettings(
        category=options.pop("category"),
        iou_threshold=options.pop("iou_threshold"),
        ap_style=options.pop("ap_style"),
        bucket_width=options.pop("bucket_width"),
        max_range=options.pop("max_range"),
        visible_in=tuple(visible),
        min_visible=options.pop("min_visible"),
        depth_axis=options.pop("depth_axis"),
        bootstrap=options.pop("bootstrap"),
        bootstrap_seed=options.pop("bootstrap_seed"),
        protocols=tuple(options.pop("protocols")) or ("gsf",),
        waymo_iou=options.pop("waymo_iou"),
    )


@main.command("report")
@click.argument("run_dir", type=click.Path(path_type=Path))
@_evaluation_options
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="Directory for the report (default: RUN_DIR/eval).",
)
@click.option(
    "--gallery",
    default=3,
    show_default=True,
    type=NON_NEGATIVE_INT,
    help="Frames per reason (most misses, most false positives) drawn in the report (0: none).",
)
def report_command(run_dir: Path, out: Path | None, gallery: int, **options: Any) -> None:
    """Evaluate RUN_DIR/predictions.parquet and write RUN_DIR/eval/.

    Writes metrics.json, matches.parquet (what became of every box), report.md,
    ap_vs_distance.png, pr_curve.png, gallery/ (the frames with most misses and false
    positives, seen from above), loss_curve.png (from the run's metrics.jsonl), and
    nuscenes.png, waymo.png with --protocol; prints a short table. The report replaces an
    earlier one in that folder as a whole (its other files are left alone); while it is
    written the folder is locked, and a second report into it fails at once.
    """
    from gsf_eval.figure_pool import FigurePool

    gt, split, visibility = options.pop("gt"), options.pop("split"), options.pop("visibility")
    settings = _settings(options)
    # the figures' process starts first, so matplotlib loads while this one imports the
    # evaluation and evaluates
    with FigurePool(background=True) as figures:
        from gsf_eval.report import report_run, summary_table

        evaluation, _, out_dir = report_run(
            run_dir,
            settings,
            gt=gt,
            split=split,
            visibility=visibility,
            out=out,
            gallery=gallery,
            figures=figures,
        )
    for warning in evaluation.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(summary_table(evaluation))
    click.echo(f"wrote {out_dir}")


@main.command("compare")
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    required=True,
    type=click.Path(path_type=Path),
    help="Directory for comparison.md, comparison.csv and ap_vs_distance.png.",
)
@click.option(
    "--allow-different-frames",
    is_flag=True,
    help="Compare runs scored on different frames (another split or dataset) anyway, with a "
    "warning in comparison.md; without it they are refused.",
)
@_evaluation_options
def compare_command(
    run_dirs: tuple[Path, ...], out: Path, allow_different_frames: bool, **options: Any
) -> None:
    """Evaluate every RUN_DIR the same way; one table (markdown, CSV) and one plot.

    Every run must be scored on the same frames (its split of its dataset, or the --gt and
    --split given); runs scored on different frames are refused, naming each run's frame
    count and ground truth, unless --allow-different-frames.
    """
    from gsf_eval.compare import (
        compare_runs,
        comparison_markdown,
        frames_warning,
        write_comparison,
    )

    gt, split, visibility = options.pop("gt"), options.pop("split"), options.pop("visibility")
    runs = compare_runs(
        list(run_dirs),
        _settings(options),
        gt=gt,
        split=split,
        visibility=visibility,
        allow_different_frames=allow_different_frames,
    )
    for run in runs:
        for warning in run.evaluation.warnings:
            click.echo(f"warning: {run.label}: {warning}", err=True)
    different = frames_warning(runs)
    if different is not None:
        click.echo(f"warning: {different}", err=True)
    write_comparison(runs, out)
    click.echo(comparison_markdown(runs), nl=False)
    click.echo(f"wrote {out}")


@main.command("export")
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    required=True,
    type=click.Choice(["nuscenes", "kitti", "av2"]),
    help="nuscenes: a results JSON (global frame, by sample token); kitti: a directory of "
    "result files, one per frame (camera frame); av2: a detections feather (ego frame).",
)
@click.option(
    "--out",
    required=True,
    type=click.Path(path_type=Path),
    help="The JSON or feather file to write, or the directory for KITTI's files.",
)
@click.option(
    "--dataset",
    type=click.Path(path_type=Path),
    help="The dataset the detections are for (default: the one named in run.json).",
)
@click.option("--split", help="Split whose frames are exported (default: run.json's).")
@click.option(
    "--camera",
    help="kitti: the camera whose frame labels are in (default: image_2, else the first).",
)
@click.option(
    "--kitti-calib",
    type=click.Path(path_type=Path),
    help="kitti: the KITTI calib/ folder of a converted KITTI dataset; labels then go to "
    "KITTI's rectified camera-0 frame, as its label files are.",
)
@ignored_with("camera", "fmt", "nuscenes", "av2")
@ignored_with("kitti_calib", "fmt", "nuscenes", "av2")
def export_command(
    run_dir: Path,
    fmt: str,
    out: Path,
    dataset: Path | None,
    split: str | None,
    camera: str | None,
    kitti_calib: Path | None,
) -> None:
    """Write RUN_DIR's detections in a benchmark's result format, for its own tools.

    Frames are named by the source's names kept at conversion (nuScenes sample tokens, KITTI
    frame names, AV2 log ids and timestamps); docs/evaluation.md#exports has the details.
    """
    from gsf_eval.exports.export_run import export_run

    notes = export_run(
        run_dir, fmt, out, dataset=dataset, split=split, camera=camera, kitti_calib=kitti_calib
    )
    for note in notes:
        click.echo(f"note: {note}", err=True)
    click.echo(f"wrote {out}")


def run() -> None:
    """The `gsf-eval` program (pyproject's entry point)."""
    entry_point.run(main)
