"""`gsf-data`: the dataset command line. Commands stay thin; the work lives in the modules."""

from __future__ import annotations

import json
from pathlib import Path

import click

from gsf_data.errors import DatasetError
from gsf_data.info import format_summary, summarize
from gsf_data.validate import validate


@click.group()
def main() -> None:
    """Build, check and inspect gsf datasets."""


@main.command("validate")
@click.argument("dataset", type=click.Path(path_type=Path))
def validate_command(dataset: Path) -> None:
    """Re-hash and cross-check every file of DATASET (and its parents) against the format."""
    report = validate(dataset, progress=True)
    if not report.ok:
        for error in report.errors:
            click.echo(f"error: {error}", err=True)
        click.echo(f"INVALID {dataset}: {len(report.errors)} problems", err=True)
        raise SystemExit(1)
    click.echo(
        f"OK {dataset}: {report.num_frames} frames, {report.num_files} files, "
        f"{report.num_bytes} bytes checked"
    )


@main.command("info")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def info_command(dataset: Path, as_json: bool) -> None:
    """Summarise DATASET: frames per split, logs, sensors, boxes, bytes per component."""
    _echo_summary(dataset, as_json=as_json)


def _echo_summary(dataset: Path, *, as_json: bool) -> None:
    try:
        summary = summarize(dataset)
    except DatasetError as e:
        click.echo(f"error: {e}", err=True)
        raise SystemExit(1) from None
    click.echo(json.dumps(summary, indent=2) if as_json else format_summary(summary))


@main.command("synth")
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(path_type=Path),
    help="Directory of the new dataset (resumed if interrupted).",
)
@click.option(
    "--logs",
    default=4,
    show_default=True,
    type=click.IntRange(min=1),
    help="Number of logs (scenes); each becomes one shard.",
)
@click.option(
    "--frames",
    default=20,
    show_default=True,
    type=click.IntRange(min=1),
    help="Frames per log, 10 Hz.",
)
@click.option(
    "--rig",
    default="panoramic",
    show_default=True,
    type=click.Choice(["panoramic", "stereo", "none"]),
    help="Camera rig.",
)
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the whole dataset.")
@click.option(
    "--image-size",
    default=None,
    metavar="WxH",
    help="Pixels per camera (default: 320x180 panoramic, 384x180 stereo).",
)
@click.option(
    "--image-format",
    default="jpeg",
    show_default=True,
    type=click.Choice(["jpeg", "png"]),
    help="Encoding of the camera images.",
)
@click.option(
    "--val-fraction",
    default=0.25,
    show_default=True,
    type=click.FloatRange(0, 1, max_open=True),
    help="Share of logs (the last ones) in the val split.",
)
@click.option(
    "--workers",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="Processes generating logs in parallel; the output does not depend on it.",
)
def synth_command(
    out: Path,
    logs: int,
    frames: int,
    rig: str,
    seed: int,
    image_size: str | None,
    image_format: str,
    val_fraction: float,
    workers: int,
) -> None:
    """Generate a synthetic multi-sensor dataset: 64-beam LiDAR, camera rig, exact boxes."""
    from gsf_data.sim.synthesize import SynthSpec, synthesize

    width = height = None
    if image_size is not None:
        try:
            width, height = (int(v) for v in image_size.lower().split("x"))
        except ValueError:
            raise click.BadParameter(
                f"expected WIDTHxHEIGHT such as 320x180, got {image_size!r}",
                param_hint="--image-size",
            ) from None
        if width < 8 or height < 8:
            raise click.BadParameter(
                f"expected at least 8x8 pixels, got {image_size!r}", param_hint="--image-size"
            )
    try:
        spec = SynthSpec(
            logs=logs,
            frames=frames,
            rig=rig,
            seed=seed,
            image_width=width,
            image_height=height,
            image_encoding=image_format,
            val_fraction=val_fraction,
        )
        manifest = synthesize(out, spec, workers=workers)
    except (DatasetError, ValueError) as e:
        click.echo(f"error: {e}", err=True)
        raise SystemExit(1) from None
    click.echo(
        f"wrote {out}: {manifest.num_frames} frames "
        + ", ".join(f"{k}: {v}" for k, v in sorted(manifest.splits.items()))
    )
