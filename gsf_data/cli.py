"""`gsf-data`: the dataset command line. Commands stay thin; the work lives in the modules."""

from __future__ import annotations

from pathlib import Path

import click

from gsf_data.convert.cli import convert_command, export_mcap_command, export_rerun_command
from gsf_data.errors import DatasetError
from gsf_data.jobs import entry_point
from gsf_data.jobs.entry_point import Program, user_errors
from gsf_data.jobs.option_types import (
    NON_NEGATIVE_INT,
    NON_NEGATIVE_INTS,
    POSITIVE_INT,
    SEED,
    SPLIT_RATIOS,
    CommaList,
    ImageSize,
    exclusive,
    finite_float,
    ignored_with,
    requires,
)
from gsf_data.jobs.scheduling_options import executor_options
from gsf_data.jobs.shard_jobs import Executor
from gsf_data.render.cli import render_command
from gsf_data.store import strict_json
from gsf_data.store.info import format_summary, summarize
from gsf_data.store.splits import DEFAULT_SPLIT_RATIOS, SplitRatios, format_split_ratios
from gsf_data.store.validate import validate
from gsf_data.visibility.cli import visibility_command


@click.group("gsf-data", cls=Program)
def main() -> None:
    """Build, check and inspect gsf datasets.

    Errors are one `error:` line on stderr (exit 1; 2 for a bad option); --debug shows the
    traceback, --quiet hides progress bars.
    """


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
    summary = summarize(dataset)
    text = strict_json.dumps(summary, f"{dataset} (info)") if as_json else None
    click.echo(text if text is not None else format_summary(summary))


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
    type=POSITIVE_INT,
    help="Number of logs (scenes); each becomes one shard.",
)
@click.option(
    "--frames",
    default=20,
    show_default=True,
    type=POSITIVE_INT,
    help="Frames per log, 10 Hz.",
)
@click.option(
    "--rig",
    default="panoramic",
    show_default=True,
    type=click.Choice(["panoramic", "stereo", "none"]),
    help="Camera rig.",
)
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the whole dataset.")
@click.option(
    "--image-size",
    default=None,
    type=ImageSize(min_pixels=8),
    help="Pixels per camera, 8 to 8192 a side (default: 320x180 panoramic, 384x180 stereo).",
)
@click.option(
    "--image-format",
    default="jpeg",
    show_default=True,
    type=click.Choice(["jpeg", "png"]),
    help="Encoding of the camera images.",
)
@click.option(
    "--splits",
    default=format_split_ratios(DEFAULT_SPLIT_RATIOS),
    show_default=True,
    type=SPLIT_RATIOS,
    help="Whole logs dealt to splits by these ratios, from the seed; every split gets a log "
    "once there are as many logs as splits.",
)
@click.option(
    "--lidar",
    "lidar_model",  # SynthSpec's field, so that its errors name this option
    default="hd64",
    show_default=True,
    metavar="PRESET",
    help="The LiDAR rig: hd64 (the paper's), kitti_hdl64e, nuscenes_hdl32e, av2_vlp32c "
    "(two units), or a rig .toml file (docs/synthetic.md).",
)
@click.option(
    "--lanes",
    default=2,
    show_default=True,
    type=click.IntRange(1, 6),
    help="Driving lanes each way, 3.5 m each (facade to facade the street is 2 x (lanes x "
    "3.5 + 2.5 parking + 3.5 sidewalk + 1) metres).",
)
@click.option(
    "--parked-share",
    default=0.7,
    show_default=True,
    type=finite_float(0.0, 1.0),
    metavar="F",
    help="Share of curb slots (one every 6.5-10 m per side) with a parked vehicle.",
)
@click.option(
    "--traffic-gap",
    default="12,45",
    show_default=True,
    type=CommaList(finite_float(6.0, 1000.0)),
    metavar="MIN,MAX",
    help="Gap range between moving vehicles in a lane, metres.",
)
@click.option(
    "--car-height",
    default="1.4,1.9",
    show_default=True,
    type=CommaList(finite_float(0.8, 3.0)),
    metavar="MIN,MAX",
    help="Height range of cars, metres.",
)
@executor_options
@ignored_with("image_size", "rig", "none")
@ignored_with("image_format", "rig", "none")
def synth_command(
    out: Path,
    logs: int,
    frames: int,
    rig: str,
    seed: int,
    image_size: tuple[int, int] | None,
    image_format: str,
    splits: SplitRatios,
    lidar_model: str,
    lanes: int,
    parked_share: float,
    traffic_gap: tuple[float, ...],
    car_height: tuple[float, ...],
    executor: Executor,
) -> None:
    """Generate a synthetic multi-sensor dataset: a LiDAR rig (the paper's 64 beams by
    default), a camera rig, exact boxes."""
    from gsf_data.sim.scene import SceneParams
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    width, height = (None, None) if image_size is None else image_size
    for name, pair in (("--traffic-gap", traffic_gap), ("--car-height", car_height)):
        if len(pair) != 2 or pair[0] > pair[1]:
            raise click.UsageError(f"{name}: expected MIN,MAX with MIN <= MAX, got {pair}")
    with user_errors(ValueError):
        scene = SceneParams(
            lanes_per_direction=lanes,
            parked_share=parked_share,
            traffic_gap_m=(traffic_gap[0], traffic_gap[1]),
            car_height_m=(car_height[0], car_height[1]),
        )
        spec = SynthSpec(
            logs=logs,
            frames=frames,
            rig=rig,
            seed=seed,
            image_width=width,
            image_height=height,
            image_encoding=image_format,
            splits=splits,
            lidar_model=lidar_model,
            scene=scene,
        )
        manifest = synthesize(out, spec, executor=executor)
    click.echo(
        f"wrote {out}: {manifest.num_frames} frames "
        + ", ".join(f"{k}: {v}" for k, v in sorted(manifest.splits.items()))
    )


@main.command("simulate-lidar")
@click.argument("src", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "dst",
    required=True,
    type=click.Path(path_type=Path),
    help="Directory of the derived (LD) dataset; its parent is SRC.",
)
@click.option(
    "--beams",
    default=13,
    show_default=True,
    type=POSITIVE_INT,
    help="Keep this many beams spread evenly over the vertical field of view.",
)
@click.option(
    "--keep-beams",
    default=None,
    type=NON_NEGATIVE_INTS,
    metavar="R,R,...",
    help="Keep exactly these source rings instead of --beams.",
)
@click.option(
    "--elevations",
    "target_elevations_deg",  # LdSpec's field, so that its errors name this option
    default=None,
    type=CommaList(finite_float(-90, 90)),
    metavar="DEG,DEG,...",
    help="Keep the source ring nearest each elevation (degrees) instead of --beams.",
)
@click.option(
    "--azimuth-subsample",
    default=10,
    show_default=True,
    type=POSITIVE_INT,
    help="Keep every k-th azimuth column.",
)
@click.option(
    "--azimuth-phase",
    default=0,
    show_default=True,
    type=NON_NEGATIVE_INT,
    help="Keep the columns with azimuth_idx % k == phase.",
)
@click.option(
    "--azimuth-step",
    "azimuth_step_deg",  # LdSpec's field, so that its errors name this option
    default=None,
    type=finite_float(0.0, 180.0, low_open=True),
    metavar="DEG",
    help="Instead of --azimuth-subsample: keep, per ring, the native column nearest every DEG "
    "degrees (the paper's LD is 2 on any sensor; every 10th column is 2 only from 0.2 deg).",
)
@click.option(
    "--azimuth-step-phase",
    "azimuth_phase_deg",
    default=0.0,
    show_default=True,
    type=finite_float(0.0, 360.0),
    metavar="DEG",
    help="With --azimuth-step: the first target angle, degrees.",
)
@click.option(
    "--intensity-scale",
    default=None,
    type=finite_float(0.0, low_open=True),
    metavar="F",
    help="Multiply the scans' intensities by F to get reflectance in [0, 1] for the detection "
    "map (default: by the calibration's intensity units; needed where they are unknown).",
)
@click.option(
    "--pd-map",
    default="builtin:ld",
    show_default=True,
    help="Probability-of-detection map: builtin:ld, none, or a .json/.csv table.",
)
@click.option(
    "--lidar",
    "sensor",  # LdSpec's field, so that its errors name this option
    default=None,
    metavar="NAME",
    help="The LiDAR to simulate (default: the only one).",
)
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the random drops.")
@executor_options
@exclusive("beams", "keep_beams", "target_elevations_deg")
@exclusive("azimuth_subsample", "azimuth_step_deg")
@exclusive("azimuth_phase", "azimuth_step_deg")
@requires("azimuth_phase_deg", "azimuth_step_deg")
def simulate_lidar_command(
    src: Path,
    dst: Path,
    beams: int,
    keep_beams: tuple[int, ...] | None,
    target_elevations_deg: tuple[float, ...] | None,
    azimuth_subsample: int,
    azimuth_phase: int,
    azimuth_step_deg: float | None,
    azimuth_phase_deg: float,
    intensity_scale: float | None,
    pd_map: str,
    sensor: str | None,
    seed: int,
    executor: Executor,
) -> None:
    """Simulate a low-density LiDAR from SRC's high-density one (beams, columns, detection map)."""
    from gsf_data.lidar.ld_job import simulate_lidar
    from gsf_data.lidar.ld_simulation import LdSpec

    with user_errors(ValueError):
        spec = LdSpec(
            # the three exclude each other (@exclusive); --beams alone has a default
            beams=beams if keep_beams is None and target_elevations_deg is None else None,
            keep_beams=keep_beams,
            target_elevations_deg=target_elevations_deg,
            # a target step chooses the columns alone (the two exclude each other)
            azimuth_subsample=1 if azimuth_step_deg is not None else azimuth_subsample,
            azimuth_phase=0 if azimuth_step_deg is not None else azimuth_phase,
            azimuth_step_deg=azimuth_step_deg,
            azimuth_phase_deg=azimuth_phase_deg,
            intensity_scale=intensity_scale,
            pd_map=pd_map,
            seed=seed,
            sensor=sensor,
        )
        manifest = simulate_lidar(src, dst, spec, executor=executor)
    rings = manifest.provenance.get("ring_sources", {})
    click.echo(
        f"wrote {dst}: {manifest.num_frames} frames, parent {src}; rings from "
        + (", ".join(f"{k}: {v} scans" for k, v in rings.items()) or "earlier runs")
    )


@main.command("lidar-stats")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--lidar", default=None, metavar="NAME", help="One LiDAR (default: every LiDAR).")
@click.option(
    "--category",
    "categories",
    multiple=True,
    help="Count points per object only for these categories (repeatable).",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@click.option(
    "--by-range",
    is_flag=True,
    help="Points per object by range bin and category (median, quartiles, counts) instead.",
)
@click.option(
    "--bin",
    "bin_m",
    default=10.0,
    show_default=True,
    type=finite_float(0.0, 1000.0, low_open=True),
    metavar="M",
    help="With --by-range: the width of a range bin, metres.",
)
@click.option(
    "--max-range",
    default=80.0,
    show_default=True,
    type=finite_float(0.0, 10000.0, low_open=True),
    metavar="M",
    help="With --by-range: objects up to this BEV range, metres.",
)
@click.option(
    "--all-boxes",
    is_flag=True,
    help="With --by-range: count every box, not only those marked valid (fair to score).",
)
@click.option(
    "--min-points",
    default=0,
    show_default=True,
    type=NON_NEGATIVE_INT,
    help="With --by-range: count only boxes with at least this many points.",
)
@requires("bin_m", "by_range")
@requires("max_range", "by_range")
@requires("all_boxes", "by_range")
@requires("min_points", "by_range")
def lidar_stats_command(
    dataset: Path,
    lidar: str | None,
    categories: tuple[str, ...],
    as_json: bool,
    by_range: bool,
    bin_m: float,
    max_range: float,
    all_boxes: bool,
    min_points: int,
) -> None:
    """The paper's LiDAR table: angular step, beams, max points/scan, points per object; with
    --by-range, points per object by range bin and category, for comparing datasets."""
    from gsf_data.lidar.stats import format_table, lidar_stats
    from gsf_data.store.dataset import Dataset

    ds = Dataset.open(dataset)
    sensors = ds.lidar_sensors if lidar is None else (lidar,)
    for name in sensors:
        if name not in ds.lidar_sensors:
            raise DatasetError(f"{dataset}: no LiDAR {name!r}; available: {list(ds.lidar_sensors)}")
    if by_range:
        from gsf_data.lidar.range_stats import format_range_table, points_by_range

        cells = points_by_range(
            ds,
            sensors,
            categories=categories or None,
            bin_m=bin_m,
            max_range=max_range,
            valid_only=not all_boxes,
            min_points=min_points,
        )
        if as_json:
            click.echo(strict_json.dumps([c.to_json() for c in cells], f"{dataset} (by range)"))
        else:
            click.echo(format_range_table(cells))
        return
    rows = [lidar_stats(ds, name, categories or None) for name in sensors]
    if as_json:
        click.echo(strict_json.dumps([r.to_json() for r in rows], f"{dataset} (lidar-stats)"))
    else:
        click.echo(format_table(rows))


@main.command("views")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="Write the SQL to this file (default: print it).",
)
def views_command(dataset: Path, out: Path | None) -> None:
    """Print DuckDB views that open every component of DATASET by name, its parents' included.

    `duckdb -c ".read views.sql" -c "SELECT count(*) FROM boxes"`: a derived dataset's views
    read the files that hold each component wherever in the parent chain they are.
    """
    from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
    from gsf_data.store.atomic import atomic_write_bytes
    from gsf_data.store.dataset import Dataset
    from gsf_data.store.sql_views import duckdb_views

    ds = Dataset.open(dataset)
    if out is not None:
        check_outside_inputs(out, dataset_inputs(ds))
    sql = duckdb_views(ds)
    if out is None:
        click.echo(sql, nl=False)
    else:
        atomic_write_bytes(out, sql.encode())
        click.echo(f"wrote {out}")


# commands whose options live beside their work
main.add_command(visibility_command)
main.add_command(convert_command)
main.add_command(export_mcap_command)
main.add_command(export_rerun_command)
main.add_command(render_command)


def run() -> None:
    """The `gsf-data` program (pyproject's entry point)."""
    entry_point.run(main)
