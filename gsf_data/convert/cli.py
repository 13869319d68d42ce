"""`gsf-data convert` and `gsf-data export-mcap`: thin click commands over convert/export."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from gsf_data.jobs.option_types import POSITIVE_INT, FrameRange, InputSplit
from gsf_data.jobs.scheduling_options import executor_options
from gsf_data.jobs.shard_jobs import Executor


@click.command("convert")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(path_type=Path),
    help="Dataset directory (resumed if interrupted).",
)
@click.option(
    "--map",
    "map_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Topic map TOML (default: derived from the message types and printed).",
)
@click.option(
    "--from",
    "from_kind",
    type=click.Choice(["mcap", "ros1", "ros2", "kitti", "nuscenes", "av2", "pcd"]),
    default=None,
    help="Input kind (default: recognised from content).",
)
@click.option(
    "--labels",
    "labels_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Parquet file of 3D labels in the boxes schema, keyed by the converted (log_id, "
    "frame_id); replaces MarkerArray boxes.",
)
@click.option(
    "--split",
    "splits",
    multiple=True,
    type=InputSplit(),
    metavar="[INPUT=]SPLIT",
    help="The split of INPUT's frames (repeatable; a bare SPLIT sets every input's), e.g. "
    "--split a.mcap=train --split b.mcap=test; whole inputs, never part of one (default: the "
    "topic map's split, train; KITTI: training/testing; AV2: the log's train/val/test folder; "
    "PCD: the sensor file's).",
)
@click.option(
    "--sensor-file",
    "sensor_file",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="PCD/.bin inputs: a TOML file naming the LiDAR, its pose, intensity units, beam "
    "table and how file names give times (default: sensor.toml beside the scans; "
    "docs/convert.md).",
)
@executor_options
@click.option("--strict", is_flag=True, help="Publish nothing if any input is corrupt.")
@click.option(
    "--frames-per-shard",
    default=200,
    show_default=True,
    type=POSITIVE_INT,
    help="Frames per shard (bounds memory).",
)
def convert_command(
    inputs: tuple[Path, ...],
    out: Path,
    map_path: Path | None,
    from_kind: str | None,
    labels_path: Path | None,
    splits: tuple[tuple[str | None, str], ...],
    sensor_file: Path | None,
    executor: Executor,
    strict: bool,
    frames_per_shard: int,
) -> None:
    """Convert MCAP files, ROS 1/2 bags, a KITTI root, nuScenes/Lyft tables, Argoverse 2 logs or
    PCD/.bin scans into a dataset."""
    from gsf_data.convert.convert_job import convert
    from gsf_data.convert.input_plan import plan_inputs
    from gsf_data.convert.topic_map import load_topic_map

    topic_map = None if map_path is None else load_topic_map(map_path)
    plans = plan_inputs(list(inputs), from_kind, topic_map, labels_path, splits, sensor_file)
    shown: set[str] = set()
    for plan in plans:
        if plan.derived_map and plan.topic_map is not None:
            text = plan.topic_map.to_toml()
            if text not in shown:
                shown.add(text)
                click.echo(f"# topic map derived for {plan.path} (save, edit, pass with --map):")
                click.echo(text)
    report = convert(
        plans, out, executor=executor, strict=strict, frames_per_shard=frames_per_shard
    )
    if report.up_to_date:
        click.echo(f"{out}: already converted from these inputs; nothing to do")
        return
    for r in report.results:
        line = f"{r.path}: {r.frames} frames (log {r.log_id})"
        if r.misses:
            line += "; sweeps without a match within tolerance: " + ", ".join(
                f"{k} {v}" for k, v in sorted(r.misses.items())
            )
        if r.invalid_points:
            line += f"; {r.invalid_points} points dropped (NaN/inf, or x = y = z = 0: no return)"
        if r.labels_without_frame:
            line += f"; {r.labels_without_frame} labelled frames beyond the log's frames"
        if r.identity_poses:
            line += "; no pose source (tf above the ego frame or odometry): identity poses"
        click.echo(line)
        for note in r.notes:
            click.echo(f"  {note}")
        if r.skipped:
            click.echo("  skipped topics: " + ", ".join(f"{t} ({k})" for t, k in r.skipped))
        if r.missing_files:
            click.echo(
                f"  files named by the tables but absent ({len(r.missing_files)}): "
                + ", ".join(r.missing_files)
            )
    assert report.manifest is not None
    click.echo(f"wrote {out}: {report.manifest.num_frames} frames")
    if report.errors:
        for error in report.errors:
            click.echo(f"error: {error}", err=True)
        raise SystemExit(1)


def _log_export_options(out_help: str, predictions_help: str) -> Callable[[Any], Any]:
    """What export-mcap and export-rerun share: DATASET, --out, --frames, --log, --predictions."""

    def decorate(command: Any) -> Any:
        options = [
            click.argument("dataset", type=click.Path(path_type=Path)),
            click.option(
                "--out", "out", required=True, type=click.Path(path_type=Path), help=out_help
            ),
            click.option(
                "--frames",
                "frames",
                default=None,
                type=FrameRange(),
                help="Frame ids to export, START:STOP (default: all).",
            ),
            click.option(
                "--log",
                "log_id",
                default=None,
                help="The log to export (needed when the dataset has several).",
            ),
            click.option(
                "--predictions",
                "run_dir",
                type=click.Path(path_type=Path),
                default=None,
                help=predictions_help,
            ),
        ]
        for option in reversed(options):
            command = option(command)
        return command

    return decorate


@click.command("export-mcap")
@_log_export_options(
    "MCAP file to write.", "Run dir whose predictions.parquet to add as MarkerArray."
)
def export_mcap_command(
    dataset: Path,
    out: Path,
    frames: tuple[int, int] | None,
    log_id: str | None,
    run_dir: Path | None,
) -> None:
    """Write DATASET as a ROS 2 MCAP (PointCloud2, CompressedImage, CameraInfo, tf, boxes)."""
    from gsf_data.convert.export_mcap import export_mcap

    count = export_mcap(dataset, out, log_id=log_id, frames=frames, predictions=run_dir)
    click.echo(f"wrote {out}: {count} frames")


@click.command("export-rerun")
@_log_export_options(
    ".rrd file to write.",
    "Run dir whose detections to add (by role once `gsf-eval report` has scored it).",
)
def export_rerun_command(
    dataset: Path,
    out: Path,
    frames: tuple[int, int] | None,
    log_id: str | None,
    run_dir: Path | None,
) -> None:
    """Write one log of DATASET as a Rerun recording: points, boxes, images, poses and a run's
    detections on one timeline (open it with `rerun FILE.rrd`; needs gsf[rerun])."""
    from gsf_data.convert.export_rerun import export_rerun

    count = export_rerun(dataset, out, log_id=log_id, frames=frames, predictions=run_dir)
    click.echo(f"wrote {out}: {count} frames")
