"""Argoverse 2 and PCD conversion speed against the floor of merely reading the same files.

Inputs are built from the shared real scans (../shared/data, or $GSF_TEST_DATA): an AV2 log
of --sweeps copies of the shared sweep (each with its own timestamp, pose and cuboids) and a
folder of --sweeps copies of the shared VLP-32C PCD, written as binary and as
binary_compressed (open3d, where it is installed). Without the shared files nothing is
measured, and the output says so.

In one process, per input: (a) the floor, every file read as bytes and decoded to arrays
(pyarrow's feather reader for AV2; one numpy view over the PCD's binary records, LZF
included for binary_compressed), (b) convert's read stage alone (every frame assembled in
gsf's frames: units split, points moved into their sensor's frame, rings, boxes counted;
nothing written), (c) the write floor: pyarrow alone writing those frames' points (x, y, z,
intensity, ring) as zstd Parquet, nothing else, and (d) `convert` of the same input into a
dataset, one worker, no progress bar. Each is run --repeat times after a warm-up,
alternating, and the medians are printed as MB/s of input with the ratio convert / floor (the
issue's target is >= 0.5), the bounds that a converter doing nothing but the floor's read and
pyarrow's write would reach: floor / (floor + write floor) in one thread, floor / write floor
with the write overlapped on a second thread (convert's writer threads), and the peak memory
each allocated (tracemalloc for numpy and Python, plus Arrow's pool). Where a bound is below
0.5, that many threads writing zstd Parquet cannot meet the target on this machine.

    .venv/bin/python benchmarks/bench_convert_scans.py [--sweeps 50] [--repeat 3] [--quick]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
import statistics
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
from record import Record, add_options, quick_defaults

from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.convert.pcd_file import read_pcd

DATA = Path(
    os.environ.get("GSF_TEST_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")
)
AV2_LOG = DATA / "av2" / "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
VLP32 = DATA / "pcd" / "velodyne_vlp32.pcd"
SWEEP_NS = 100_000_000


def build_av2(work: Path, sweeps: int) -> Path:
    """A log of `sweeps` copies of the shared sweep, poses and cuboids at each timestamp."""
    log = work / "av2" / AV2_LOG.name
    (log / "sensors" / "lidar").mkdir(parents=True)
    shutil.copytree(AV2_LOG / "calibration", log / "calibration")
    source = next((AV2_LOG / "sensors" / "lidar").glob("*.feather"))
    first = int(source.stem)
    stamps = [first + i * SWEEP_NS for i in range(sweeps)]
    for stamp in stamps:
        shutil.copyfile(source, log / "sensors" / "lidar" / f"{stamp}.feather")
    poses = pd.read_feather(AV2_LOG / "city_SE3_egovehicle.feather")
    nearest = poses.iloc[(poses.timestamp_ns - first).abs().argsort()[:1]]
    pd.concat([nearest.assign(timestamp_ns=s) for s in stamps]).to_feather(
        log / "city_SE3_egovehicle.feather"
    )
    boxes = pd.read_feather(AV2_LOG / "annotations.feather")
    at = boxes[boxes.timestamp_ns == first]
    pd.concat([at.assign(timestamp_ns=s) for s in stamps]).to_feather(log / "annotations.feather")
    return log


def build_pcds(work: Path, sweeps: int) -> dict[str, Path]:
    """Folders of `sweeps` copies of the shared VLP-32C scan: binary, and binary_compressed
    where open3d can write it."""
    folders = {"pcd binary": work / "pcd_binary"}
    folders["pcd binary"].mkdir()
    for i in range(sweeps):
        shutil.copyfile(
            VLP32, folders["pcd binary"] / f"{1_600_000_000_000_000_000 + i * SWEEP_NS}.pcd"
        )
    try:
        import open3d
    except ImportError:
        return folders
    cloud = open3d.io.read_point_cloud(VLP32)
    compressed = work / "pcd_compressed"
    compressed.mkdir()
    open3d.io.write_point_cloud(compressed / "0.pcd", cloud, compressed=True)
    for i in range(1, sweeps):
        shutil.copyfile(compressed / "0.pcd", compressed / f"{i}.pcd")
    folders["pcd binary_compressed"] = compressed
    return folders


def av2_floor(log: Path) -> None:
    for path in sorted((log / "sensors" / "lidar").glob("*.feather")):
        table = feather.read_table(path)
        for name in table.column_names:
            table.column(name).to_numpy()
    feather.read_table(log / "annotations.feather")
    feather.read_table(log / "city_SE3_egovehicle.feather")


def pcd_floor(folder: Path) -> None:
    for path in sorted(folder.glob("*.pcd")):
        cloud = read_pcd(path)  # binary: one frombuffer view; compressed: LZF, then columns
        for values in cloud.fields.values():
            np.ascontiguousarray(values)


def frames_only(source: Path, kind: str) -> None:
    """convert's read stage alone: every frame assembled from the input, nothing written."""
    from gsf_data.convert.frame_sources import frames_of

    for plan in plan_inputs([source], kind, None):
        for _ in frames_of(plan, {}):
            pass


def point_table(source: Path, kind: str) -> pa.Table:
    """Every scan's points of the input as convert's read stage gives them, one table of flat
    columns (x, y, z, intensity float32; ring int16): what any converter must write."""
    from gsf_data.convert.frame_sources import frames_of

    columns: dict[str, list[np.ndarray]] = {c: [] for c in ("x", "y", "z", "intensity", "ring")}
    for plan in plan_inputs([source], kind, None):
        for frame, _ in frames_of(plan, {}):
            for scan in frame.lidar.values():
                for name, values in columns.items():
                    values.append(np.asarray(getattr(scan, name)))
    return pa.table({name: np.concatenate(values) for name, values in columns.items()})


def writing(table: pa.Table, out: Path) -> Callable[[], None]:
    """The write floor: pyarrow alone writing `table` as the store compresses (zstd at its
    default level), no checksums, statistics or dictionaries, row groups of ~4 sweeps."""

    def run() -> None:
        pq.write_table(
            table,
            out,
            compression="zstd",
            use_dictionary=False,
            write_statistics=False,
            row_group_size=max(1, table.num_rows // 12),
        )

    return run


def converting(source: Path, kind: str, out: Path) -> Callable[[], None]:
    def run() -> None:
        shutil.rmtree(out, ignore_errors=True)
        convert(plan_inputs([source], kind, None), out, progress=False)

    return run


def seconds(fn: Callable[[], None]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def peak_mb(fn: Callable[[], None]) -> float:
    """Peak MB allocated by one run: tracemalloc's peak (numpy, Python) plus the growth of
    Arrow's pool. A run of its own: tracing slows allocation-heavy code several times."""
    pool = pa.default_memory_pool()
    base = pool.bytes_allocated()
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return (peak + max(pool.max_memory() - base, 0)) / 2**20


def input_mb(path: Path) -> float:
    files = [p for p in path.rglob("*") if p.is_file()]
    return sum(p.stat().st_size for p in files) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=3)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, sweeps=3, repeat=1)
    with Record(__file__, args) as record:
        if not AV2_LOG.is_dir() or not VLP32.is_file():
            record.skip(
                "every figure", f"the shared scans are absent from {DATA}: set GSF_TEST_DATA"
            )
        else:
            bench(args.sweeps, args.repeat, record)


def bench(sweeps: int, repeat: int, record: Record) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        inputs: dict[str, tuple[Path, str, Callable[[Path], None]]] = {
            "av2": (build_av2(work, sweeps), "av2", av2_floor)
        }
        for name, folder in build_pcds(work, sweeps).items():
            inputs[name] = (folder, "pcd", pcd_floor)
        if "pcd binary_compressed" not in inputs:
            record.skip("pcd binary_compressed", "open3d (gsf[sim]), which writes it, is absent")
        print(f"{sweeps} sweeps per input, medians of {repeat} runs after a warm-up")
        print(
            f"{'input':22} {'MB':>6} {'floor MB/s':>11} {'read stage MB/s':>16} "
            f"{'write floor MB/s':>17} {'convert MB/s':>13} {'ratio':>6} "
            f"{'bound, 1 / 2 threads':>21} "
            f"{'floor peak MB':>14} {'convert peak MB':>16}"
        )
        for name, (source, kind, floor) in inputs.items():
            run = converting(source, kind, work / "out")
            floor_fn = functools.partial(floor, source)
            read_fn = functools.partial(frames_only, source, kind)
            write_fn = writing(point_table(source, kind), work / "points.parquet")
            floor_fn(), read_fn(), write_fn(), run()  # warm-up: numba caches, page cache
            floors, reads, writes, ours = [], [], [], []
            for _ in range(repeat):
                floors.append(seconds(floor_fn))
                reads.append(seconds(read_fn))
                writes.append(seconds(write_fn))
                ours.append(seconds(run))
            mb = input_mb(source)
            floor_s, read_s, write_s, ours_s = (
                statistics.median(t) for t in (floors, reads, writes, ours)
            )
            floor_peak, convert_peak = peak_mb(floor_fn), peak_mb(run)
            # the best any converter could do here: the floor's read, then pyarrow's write of
            # the points (a converter overlapping them on two threads: the slower of the two)
            bound, overlapped = floor_s / (floor_s + write_s), min(1.0, floor_s / write_s)
            print(
                f"{name:22} {mb:6.1f} {mb / floor_s:11.1f} {mb / read_s:16.1f} "
                f"{mb / write_s:17.1f} {mb / ours_s:13.1f} {floor_s / ours_s:6.2f} "
                f"{bound:14.2f} / {overlapped:4.2f} {floor_peak:14.1f} {convert_peak:16.1f}"
            )
            record.add(
                f"{name}, {sweeps} sweeps, the bound (not gsf): the floor's read, then pyarrow's "
                "zstd write of the points",
                mb / (floor_s + write_s),
                "MB/s",
                "floor: read the files into arrays",
                mb / floor_s,
                "ours / floor",
            )
            record.add(
                f"{name}, {sweeps} sweeps, {mb:.1f} MB, 1 worker",
                mb / ours_s,
                "MB/s",
                "floor: read the files into arrays",
                mb / floor_s,
                "ours / floor",
                ">= 0.5",
                convert_peak,
            )


if __name__ == "__main__":
    main()
