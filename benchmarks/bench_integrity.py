"""What integrity costs: the same LiDAR shard written and read with and without the checks.

"before" is the store with the checks of issue #16 switched off: no page checksums written or
verified (`page_checksums.verify_pages`), no footer hash written or compared, no NaN scan of
the points in the writer, no point-list check on read. "after" is the store
as it is. Write: `write_shard` of one shard (frames + one LiDAR component, by default 64
frames of 120k points: a shard's worth) and `finalize`. Read: `Dataset.iter_frames` over
every frame of the LiDAR component (each row group decoded once), from the page cache, which
is the worst case for the checks' share.
simulate-lidar: a real command on that shard (16 of its 64 beams, every 10th column, the
builtin detection map), which reads the HD shard and writes the LD one in this process.
Timings are interleaved in this process (median and minimum of repeats), as wall time and as
this process's user CPU time (all threads; the checks are user-space work, and the kernel's
share of a write, page cache and fsync, varies with the disk), which other work on a shared
machine disturbs less; the
peak memory of each variant (process RSS and Arrow's pool) is measured once in a fresh
process of its own.
Run: .venv/bin/python benchmarks/bench_integrity.py [--frames 64 --points 120000 --repeats 5]
     [--dir /dev/shm] [--quick] [--json PATH]
Target (issue #16, docs/reliability.md): the checks cost at most 5 % of the user CPU time.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import resource
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pyarrow as pa
from record import Record, add_options, quick_defaults

from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdSpec
from gsf_data.store import conform, dataset, parquet_file, parquet_read
from gsf_data.store.dataset import Dataset
from gsf_data.store.finalize import finalize
from gsf_data.store.frame import Frame
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import write_shard
from gsf_data.store.tables import calibration_table

SENSOR = "lidar_top"


@contextlib.contextmanager
def checks(enabled: bool) -> Iterator[None]:
    """The store as it is (enabled) or with the integrity checks switched off."""
    if enabled:
        yield
        return
    writer, reader = parquet_file.pq.ParquetWriter, parquet_read.pq.ParquetFile

    def plain_writer(*args: Any, **kwargs: Any) -> Any:
        kwargs["write_page_checksum"] = False
        return writer(*args, **kwargs)

    def plain_reader(*args: Any, **kwargs: Any) -> Any:
        kwargs["page_checksum_verification"] = False
        return reader(*args, **kwargs)

    # pq is pyarrow.parquet itself: the wrappers stand in for its classes while switched off
    switched_off: list[tuple[Any, str, Any]] = [
        (parquet_file.pq, "ParquetWriter", plain_writer),
        (parquet_read.pq, "ParquetFile", plain_reader),
        (parquet_file.parquet_read, "footer_sha256", lambda path: None),
        (conform, "drop_invalid_points", lambda table, where: table),
        (dataset, "check_footer_hash", lambda *args: None),
        (dataset, "check_footer_rows", lambda *args: None),
        (dataset, "check_point_lists", lambda *args: {}),
        (parquet_read, "verify_pages", lambda *args: None),
    ]
    with contextlib.ExitStack() as stack:
        for target, name, value in switched_off:
            stack.enter_context(mock.patch.object(target, name, value))
        yield


def shard_tables(frames: int, points: int) -> dict[str, pa.Table]:
    """A shard's tables: `frames` scans of `points` points laid out like a spinning LiDAR
    (64 beams, ring-major, ranges 2-80 m) plus frames and calibration."""
    rng = np.random.default_rng(0)
    beams = 64
    ring = np.repeat(np.arange(beams, dtype=np.int16), -(-points // beams))[:points]
    column = np.tile(np.arange(-(-points // beams), dtype=np.int32), beams)[:points]
    elevation = np.linspace(-0.43, 0.05, beams)[ring]
    azimuth = column * (2 * np.pi / (points // beams))
    built = []
    for i in range(frames):
        r = rng.uniform(2.0, 80.0, points)
        xyz = np.stack(
            [
                r * np.cos(elevation) * np.cos(azimuth),
                r * np.cos(elevation) * np.sin(azimuth),
                r * np.sin(elevation),
            ],
            axis=1,
        ).astype(np.float32)
        scan = LidarScan.from_points(
            xyz, rng.random(points), timestamp_ns=i, ring=ring, azimuth_idx=column
        )
        pose = np.eye(4)
        pose[0, 3] = i
        built.append(Frame("log-0", i, i, "train", pose, {SENSOR: scan}, {}))
    tables = frame_tables(built)
    lidar = SensorCalibration(
        sensor=SENSOR,
        kind="lidar",
        model="bench-64",
        ego_from_sensor=np.eye(4),
        beam_elevations=np.linspace(-0.43, 0.05, beams),
        azimuth_step=2 * np.pi / (points // beams),
        min_range=1.0,
        max_range=100.0,
        intensity_units="reflectance",
    )
    tables["calibration"] = calibration_table("log-0", [lidar])
    return tables


def write(root: Path, tables: dict[str, pa.Table]) -> None:
    write_shard(root, "part-00000", tables)
    finalize(root, ["part-00000"], sensors={"lidar": {SENSOR: {}}}, provenance={})


def read(root: Path) -> int:
    points = 0
    for frame in Dataset.open(root).iter_frames(components=[f"lidar/{SENSOR}"]):
        points += len(frame.lidar[SENSOR])
    return points


def _peak(job: str, enabled: bool, frames: int, points: int, queue: Any) -> None:
    """Run one variant once (in a fresh process) and report its peak memory."""
    tables = shard_tables(frames, points)
    with tempfile.TemporaryDirectory() as tmp, checks(enabled):
        root = Path(tmp) / "ds"
        if job in ("read", "simulate-lidar"):
            write(root, tables)
            del tables
            base = pa.default_memory_pool().max_memory()
            if job == "read":
                read(root)
            else:
                simulate_lidar(root, Path(tmp) / "ld", LdSpec(beams=16), progress=False)
        else:
            base = pa.default_memory_pool().max_memory()
            write(root, tables)
        peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        queue.put((peak_rss, (pa.default_memory_pool().max_memory() - base) / 2**20))


def peak_memory(job: str, enabled: bool, frames: int, points: int) -> tuple[float, float]:
    """(peak RSS MiB, Arrow pool peak MiB above the start of the job) of one run."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_peak, args=(job, enabled, frames, points, queue))
    process.start()
    result: tuple[float, float] = queue.get()
    process.join()
    return result


Times = dict[tuple[str, bool, str], list[float]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--points", type=int, default=120_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--dir",
        default=None,
        help="where to write (default: the system's temporary folder); a tmpfs such as "
        "/dev/shm takes the disk's own variation out of the write timings",
    )
    add_options(parser)
    args = parser.parse_args()
    # CPU time counts in 10 ms ticks: the quick shard is still big enough to tick
    quick_defaults(parser, args, frames=8, points=60_000, repeats=1)
    with Record(__file__, args) as record:
        tables = shard_tables(args.frames, args.points)
        size, times = time_jobs(tables, args.repeats, args.dir)
        report(args, size, times, record)


def time_jobs(tables: dict[str, pa.Table], repeats: int, where: str | None) -> tuple[float, Times]:
    """MiB of the shard's Parquet, and ms per (job, checks enabled, clock) of each repeat."""
    with tempfile.TemporaryDirectory(dir=where) as tmp:
        roots = {enabled: Path(tmp) / f"read-{enabled}" for enabled in (False, True)}
        for enabled, root in roots.items():
            with checks(enabled):
                write(root, tables)
        size = sum(f.stat().st_size for f in roots[True].rglob("*.parquet")) / 2**20
        counter = iter(range(10**6))

        def timed_write(enabled: bool) -> None:
            root = Path(tmp) / f"write-{next(counter)}"
            with checks(enabled):
                write(root, tables)
            shutil.rmtree(root)

        def timed_read(enabled: bool) -> None:
            with checks(enabled):
                read(roots[enabled])

        def timed_command(enabled: bool) -> None:
            out = Path(tmp) / f"ld-{next(counter)}"
            with checks(enabled):
                simulate_lidar(roots[enabled], out, LdSpec(beams=16), progress=False)
            shutil.rmtree(out)

        jobs: dict[str, Callable[[bool], None]] = {
            "write": timed_write,
            "read": timed_read,
            "simulate-lidar": timed_command,
        }
        # a warm-up call, then the variants interleaved, so that drift on a shared machine hits
        # both alike; the minimum of the repeats is reported beside the median, as the checks'
        # cost (a few per cent) is smaller than the spread of a median on a loaded 2-core box
        times: Times = {}
        for repeat in range(repeats + 1):
            for job, fn in jobs.items():
                # the order alternates: the second write of a pair pays for the first one's
                # dirty pages (the kernel throttles the writer that fills its cache)
                for enabled in (False, True) if repeat % 2 else (True, False):
                    wall, cpu = time.perf_counter(), os.times().user
                    fn(enabled)
                    if repeat:
                        spent = {
                            "wall": time.perf_counter() - wall,
                            "cpu": os.times().user - cpu,
                        }
                        for clock, seconds in spent.items():
                            times.setdefault((job, enabled, clock), []).append(1e3 * seconds)
    return size, times


def report(args: argparse.Namespace, size: float, times: Times, record: Record) -> None:
    print(
        f"integrity checks on one shard: {args.frames} frames x {args.points} points "
        f"({size:.0f} MiB of Parquet), {args.repeats} repeats"
    )
    print(
        f"{'':<20}{'median before/after ms':>24}{'ratio':>7}{'min before/after ms':>22}"
        f"{'ratio':>7}{'peak RSS MiB':>16}{'Arrow peak MiB':>16}"
    )
    shard = f"{args.frames} frames x {args.points:,} points"
    for job in ("write", "read", "simulate-lidar"):
        memory = [peak_memory(job, e, args.frames, args.points) for e in (False, True)]
        for clock in ("wall", "cpu"):
            line = f"{job + ' ' + clock:<20}"
            for label, statistic in (("median", np.median), ("min", np.min)):
                before, after = (float(statistic(times[(job, e, clock)])) for e in (False, True))
                ratio = after / before if before > 0 else float("nan")
                line += f"{before:>16.0f} /{after:>5.0f}{ratio:>7.3f}"
                if clock != "cpu":
                    continue
                what = f"{job}, {shard}, user CPU, {label} of {args.repeats}"
                if min(before, after) <= 0:
                    record.skip(what, "shorter than a tick of the CPU clock (10 ms)")
                    continue
                off = "the store with the checks off"
                peak = memory[1][0]
                record.add(what, after, "ms", off, before, "ours / off", "<= 1.05", peak)
            if clock == "wall":
                (rss_b, pool_b), (rss_a, pool_a) = memory
                line += f"{rss_b:>8.0f} ->{rss_a:>5.0f}{pool_b:>9.0f} ->{pool_a:>5.0f}"
            print(line)


if __name__ == "__main__":
    main()
