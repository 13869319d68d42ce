"""`gsf-data render`: its options (the work is `render_job.render_dataset`)."""

from __future__ import annotations

from pathlib import Path

import click

from gsf_data.jobs.option_types import FrameRange, finite_float

# 1 km each way at the view's 6 px/m is a 12,000-pixel square (~430 MB of RGB): beyond it a
# picture is no longer a frame's view
MAX_EXTENT_M = 1000.0


@click.command("render")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--log", "log_id", help="The log to draw (default: the dataset's first).")
@click.option(
    "--frame",
    "frame",
    type=FrameRange(),
    help="One frame id, or START:STOP frame ids (same as --frames).",
)
@click.option("--frames", "frames", type=FrameRange(), help="Frame ids START:STOP (default 0).")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=Path("renders"),
    show_default=True,
    help="Directory for the pictures (<log>_<frame>.png).",
)
@click.option(
    "--predictions",
    "run_dir",
    type=click.Path(path_type=Path),
    help="Run directory whose detections to draw; once scored by `gsf-eval report`, true and "
    "false positives, misses and ignored boxes are drawn apart.",
)
@click.option(
    "--compare",
    type=click.Path(path_type=Path),
    help="A dataset with the same frames (e.g. the HD parent of an LD dataset) drawn beside.",
)
@click.option(
    "--color-by",
    "colour_by",
    type=click.Choice(["height", "intensity"]),
    default="height",
    show_default=True,
    help="What the points' colours show.",
)
@click.option("--lidar", help="The LiDAR to draw (default: the first by name).")
@click.option(
    "--extent",
    "extent_m",
    type=finite_float(0.0, MAX_EXTENT_M, low_open=True),
    default=60.0,
    show_default=True,
    help=f"Metres from the ego to each edge of the bird's-eye view (at most {MAX_EXTENT_M:g}).",
)
@click.option("--gif", is_flag=True, help="Also write the frames as one animated GIF.")
def render_command(
    dataset: Path,
    log_id: str | None,
    frame: tuple[int, int] | None,
    frames: tuple[int, int] | None,
    out: Path,
    run_dir: Path | None,
    compare: Path | None,
    colour_by: str,
    lidar: str | None,
    extent_m: float,
    gif: bool,
) -> None:
    """Draw frames of DATASET: a bird's-eye view and every camera, points and boxes.

    The bird's-eye view has the ego at the centre, forward up, range rings every 5 m (the
    paper's distance buckets); cameras show the LiDAR points and the boxes through their
    calibration. Ground truth is green (grey: ignored), detections orange.
    """
    from gsf_data.render.render_job import render_dataset

    if frame is not None and frames is not None:
        raise click.UsageError("give --frame or --frames, not both")
    written = render_dataset(
        dataset,
        out,
        log_id=log_id,
        frames=frame or frames,
        predictions=run_dir,
        compare=compare,
        colour_by="intensity" if colour_by == "intensity" else "height",
        lidar=lidar,
        extent_m=extent_m,
        gif=gif,
    )
    for path in written:
        click.echo(f"wrote {path}")
