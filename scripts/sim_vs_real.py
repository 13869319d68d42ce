"""The sim-vs-real tables of docs/results.md: the synthetic world's LiDAR presets against the
real scans of the sensors they model, from the shared samples (../shared/data or
$GSF_TEST_DATA).

For each pair (kitti_hdl64e / the KITTI scan, nuscenes_hdl32e / the nuScenes keyframe,
av2_vlp32c / the AV2 sweep): cars' LiDAR points by 10 m range bin (median, quartiles, and
the number of cars behind each median, boxes with at least one point on both sides), the
ratio sim / real and a flag where they differ by more than 1.5x with at least 5 cars on each
side; then per scan the fill rate (returns over beams x columns), the share of returns in
the lower, middle and upper third of the beams, and reflectance quantiles; and a picture
(--figure, docs/img/sim_vs_real.png) of each pair's returns per ring against its elevation
and reflectance histograms.

    .venv/bin/python scripts/sim_vs_real.py [--logs 6] [--frames 5] [--work DIR] [--figure PNG]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.lidar.range_stats import RangeRow, points_by_range
from gsf_data.lidar.stats import lidar_stats
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_eval.protocols.classes import nuscenes_class

DATA = Path(
    os.environ.get("GSF_TEST_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")
)
# preset -> (real input, its kind, the LiDARs compared: real, synthetic)
PAIRS = {
    "kitti_hdl64e": ("kitti/training", "kitti", ("velodyne",), ("lidar_top",)),
    "nuscenes_hdl32e": ("nuscenes", "nuscenes", ("lidar_top",), ("lidar_top",)),
    "av2_vlp32c": (
        "av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76",
        "av2",
        ("up_lidar", "down_lidar"),
        ("up_lidar", "down_lidar"),
    ),
}
BIN_M, MAX_RANGE, MIN_CARS = 10.0, 60.0, 5


def car_rows(ds: Dataset, sensors: tuple[str, ...]) -> dict[float, RangeRow]:
    """The cars' rows by bin start (every category the nuScenes protocol scores as a car:
    KITTI's and the synthetic world's `car`, AV2's `regular_vehicle`, nuScenes'
    `vehicle.car`), of the rig's sum where it has several LiDARs."""
    present = set(ds.read_component("boxes", columns=["category"]).column("category").to_pylist())
    cars = tuple(c for c in sorted(present) if nuscenes_class(c) == "car")
    if not cars:
        return {}
    rows = points_by_range(
        ds,
        ds.lidar_sensors,
        categories=cars,
        bin_m=BIN_M,
        max_range=MAX_RANGE,
        valid_only=False,
        min_points=1,
    )
    wanted = "all" if len(sensors) > 1 else sensors[0]
    by_bin: dict[float, list[RangeRow]] = {}
    for r in rows:
        if r.sensor == wanted:
            by_bin.setdefault(r.range_min, []).append(r)
    if any(len(v) > 1 for v in by_bin.values()):
        raise SystemExit(f"{ds.root}: several car categories {cars}; pool them first")
    return {start: v[0] for start, v in by_bin.items()}


def scan_summary(ds: Dataset, sensor: str) -> str:
    """Fill rate, returns per third of the beams, reflectance p10/p50/p90 of the first scan;
    beams and step as lidar-stats finds them (calibration, else the scan itself)."""
    frame = ds.frame(0)
    scan, cal = frame.lidar[sensor], frame.calibration[sensor]
    stats = lidar_stats(ds, sensor)
    beams = stats.beams
    step_deg = stats.angular_step_deg or stats.achieved_step_deg or 0.2
    columns = round(360 / step_deg)
    fill = len(scan) / max(beams * columns, 1)
    ring = scan.ring if scan.ring is not None else np.zeros(len(scan), np.int16)
    thirds = np.bincount(np.minimum(ring * 3 // max(beams, 1), 2), minlength=3) / max(len(scan), 1)
    factor = cal.reflectance_factor
    if factor is None:
        reflect = "n/a"
    else:
        q = np.percentile(scan.intensity.astype(float) * factor, [10, 50, 90])
        reflect = f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}"
    return (
        f"{len(scan):,} | {beams} x {columns} | {100 * fill:.0f} % | "
        f"{' / '.join(f'{100 * t:.0f}' for t in thirds)} % | {reflect}"
    )


def ring_fill(ds: Dataset, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    """(elevation deg, share of the ring's columns that returned) per ring of the first scan."""
    frame = ds.frame(0)
    scan, stats = frame.lidar[sensor], lidar_stats(ds, sensor)
    columns = round(360 / (stats.angular_step_deg or stats.achieved_step_deg or 0.2))
    elevation = np.degrees(np.arctan2(scan.z, np.hypot(scan.x, scan.y)))
    assert scan.ring is not None
    rings = np.unique(scan.ring)
    # each ring at the median elevation of its far returns: a beam table may be absent
    far = np.hypot(scan.x, scan.y) > 10
    at = [
        np.median(
            elevation[(scan.ring == r) & far]
            if np.any((scan.ring == r) & far)
            else elevation[scan.ring == r]
        )
        for r in rings
    ]
    counts = np.array([np.sum(scan.ring == r) for r in rings]) / columns
    return np.asarray(at), counts


def reflectance(ds: Dataset, sensor: str) -> np.ndarray | None:
    frame = ds.frame(0)
    factor = frame.calibration[sensor].reflectance_factor
    return None if factor is None else frame.lidar[sensor].intensity.astype(float) * factor


def draw(
    pairs: list[tuple[str, Dataset, Dataset, tuple[str, ...], tuple[str, ...]]], out: Path
) -> None:
    """Per pair: returns per ring against elevation, and reflectance histograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 2, figsize=(11, 3.2 * len(pairs)), squeeze=False)
    for row, (preset, real, sim, real_sensors, sim_sensors) in enumerate(pairs):
        fill_ax, hist_ax = axes[row]
        for name, ds, sensors, style in (
            ("sim", sim, sim_sensors, "-"),
            ("real", real, real_sensors, "--"),
        ):
            for sensor in sensors:
                at, fill = ring_fill(ds, sensor)
                fill_ax.plot(at, np.minimum(fill, 1.0), style, marker=".", label=f"{name} {sensor}")
                values = reflectance(ds, sensor)
                if values is not None:
                    hist_ax.hist(
                        np.clip(values, 0, 1),
                        bins=50,
                        range=(0, 1),
                        histtype="step",
                        density=True,
                        linestyle=style,
                        label=f"{name} {sensor}",
                    )
        fill_ax.set(
            title=f"{preset}: returns per ring",
            xlabel="ring elevation (deg)",
            ylabel="share of columns returned",
            ylim=(0, 1.05),
        )
        hist_ax.set(
            title=f"{preset}: reflectance",
            xlabel="intensity as reflectance",
            ylabel="density",
            yscale="log",
        )
        fill_ax.legend(fontsize=7)
        hist_ax.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=6)
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--figure", type=Path, default=None, help="Write the picture here.")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="sim_vs_real_"))
    summaries = []
    drawn = []
    for preset, (relative, kind, real_sensors, sim_sensors) in PAIRS.items():
        source = DATA / relative
        if not source.exists():
            print(f"{preset}: {source} is absent; skipped")
            continue
        real_root, sim_root = work / f"real_{kind}", work / f"sim_{preset}"
        if not (real_root / "manifest.json").exists():
            convert(plan_inputs([source], kind, None), real_root, progress=False)
        spec = SynthSpec(logs=args.logs, frames=args.frames, rig="none", lidar_model=preset)
        synthesize(sim_root, spec, progress=False)
        real, sim = Dataset.open(real_root), Dataset.open(sim_root)
        drawn.append((preset, real, sim, real_sensors, sim_sensors))
        real_rows, sim_rows = car_rows(real, real_sensors), car_rows(sim, sim_sensors)
        frames = f"{len(real)} real, {len(sim)} synthetic frames"
        print(f"\n**{preset} against the real {kind} data ({frames})**\n")
        print("| range | sim median (q1-q3), cars | real median (q1-q3), cars | sim / real |")
        print("|---|---|---|---|")
        for start in sorted(set(real_rows) | set(sim_rows)):
            s, r = sim_rows.get(start), real_rows.get(start)

            def cell(row: RangeRow | None) -> str:
                return (
                    "-" if row is None else f"{row.median:g} ({row.q1:g}-{row.q3:g}), {row.objects}"
                )

            ratio = "-"
            if s is not None and r is not None and r.median > 0:
                value = s.median / r.median
                enough = s.objects >= MIN_CARS and r.objects >= MIN_CARS
                flag = " **differs**" if enough and not 1 / 1.5 <= value <= 1.5 else ""
                ratio = f"{value:.2f}{flag}" + ("" if enough else " (few cars)")
            print(f"| {start:g}-{start + BIN_M:g} m | {cell(s)} | {cell(r)} | {ratio} |")
        for name, ds, sensors in (("sim", sim, sim_sensors), ("real", real, real_sensors)):
            for sensor in sensors:
                summaries.append(f"| {preset} | {name} | {sensor} | {scan_summary(ds, sensor)} |")
    print(
        "\n| preset | scan | LiDAR | returns | beams x columns | fill | lower / middle / upper "
        "third | reflectance p10 / p50 / p90 |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(summaries))
    if args.figure is not None:
        draw(drawn, args.figure)
        print(f"\nwrote {args.figure}")


if __name__ == "__main__":
    main()
