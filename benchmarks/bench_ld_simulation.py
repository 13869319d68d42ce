"""LD simulation of one HD scan: ours vs a memory-bound floor and a plain numpy version.

The floor reads and copies the same columns (x, y, z, intensity, ring, azimuth_idx) once,
which any implementation must at least do. The plain numpy version computes the same result
with whole-array operations (beam mask, column mask, detection map, drops). Target: ours
within 3x of the floor. Run: .venv/bin/python benchmarks/bench_ld_simulation.py [--repeats 500]
[--quick] [--json PATH]

The three are timed in interleaved rounds (each round: ours, floor, numpy, each the median of
`repeats` calls), and the figures are the medians over rounds, so a burst of load on a shared
machine moves all three alike.
"""

from __future__ import annotations

import argparse
import resource

import numpy as np
from record import Record, add_options, quick_defaults
from timing import median_ms

from gsf_data.counter_rng import uniform_array
from gsf_data.lidar.ld_simulation import LdScanSimulator, LdSpec, scan_key
from gsf_data.lidar.pd_map import builtin_ld


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200, help="calls per timing")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, repeats=20, rounds=1)
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic world", "pip install 'gsf[sim]'"):
            bench(args, record)


def bench(args: argparse.Namespace, record: Record) -> None:
    from gsf_data.sim.synth_job import SyntheticLog, SynthSpec

    log = SyntheticLog(SynthSpec(logs=1, frames=1, rig="none", seed=0), 0)
    scan = log.frame(0).lidar["lidar_top"]
    calibration = log.calibration()[0]
    pd_map = builtin_ld()
    spec = LdSpec(beams=13, azimuth_subsample=10)
    simulator = LdScanSimulator(spec, calibration, pd_map)
    key = scan_key(0, "bench", 0, "lidar_top")

    def floor() -> None:
        for column in (scan.x, scan.y, scan.z, scan.intensity, scan.ring, scan.azimuth_idx):
            column.copy()

    kept = simulator.kept

    def plain_numpy() -> tuple[np.ndarray, ...]:
        mask = np.isin(scan.ring, kept) & (scan.azimuth_idx % 10 == 0)
        r = np.sqrt(scan.x[mask].astype(np.float64) ** 2 + scan.y[mask] ** 2 + scan.z[mask] ** 2)
        p = pd_map(r, scan.intensity[mask])
        u = uniform_array(key, len(scan))[mask]
        keep = np.flatnonzero(mask)[u < p]
        return scan.x[keep], scan.y[keep], scan.z[keep], scan.intensity[keep]

    rounds = [
        (
            median_ms(lambda: simulator(scan, key), args.repeats),
            median_ms(floor, args.repeats),
            median_ms(plain_numpy, args.repeats),
        )
        for _ in range(args.rounds)
    ]
    ours, base, numpy_ms = (float(np.median(column)) for column in zip(*rounds, strict=True))
    spread = [r[0] / r[1] for r in rounds]
    out = simulator(scan, key).scan
    assert np.array_equal(out.x, plain_numpy()[0]), "the two implementations disagree"
    print(
        f"HD scan: {len(scan):,} points -> LD {len(out):,} points (13 beams, 1/10 columns, "
        "builtin:ld)"
    )
    print(f"{'':<28}{'ms':>8}{'ratio to ours':>15}")
    print(f"{'ours (gsf LdScanSimulator)':<28}{ours:>8.3f}{1.0:>15.2f}")
    print(f"{'floor: read+copy columns':<28}{base:>8.3f}{base / ours:>15.2f}")
    print(f"{'plain numpy':<28}{numpy_ms:>8.3f}{numpy_ms / ours:>15.2f}")
    print(
        f"ours / floor = {ours / base:.2f} (target <= 3; per round {min(spread):.2f}-"
        f"{max(spread):.2f}); numpy / ours = {numpy_ms / ours:.1f}x; {args.rounds} rounds x "
        f"{args.repeats} calls"
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: {peak:.0f} MiB")
    what = f"HD scan -> LD (13 beams, 1/10 columns, builtin:ld), {len(scan):,} points"
    record.add(what, ours, "ms", "floor: read+copy columns", base, "ours / floor", "<= 3", peak)
    record.add(what, ours, "ms", "plain numpy", numpy_ms, "numpy / ours", peak_mib=peak)


if __name__ == "__main__":
    main()
