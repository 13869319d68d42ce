"""Convert speed and memory against the floor: reading and decoding the same MCAP messages
with the mcap library alone.

An MCAP is built from a small synthetic dataset by export-mcap's message builders, cycling
through its DISTINCT_FRAMES frames with fresh timestamps until it reaches --mb megabytes (so
building stays cheap; a row group of converted frames never holds the same sweep twice, which
would flatter Parquet's compression). Then, each in its own process so peak RSS and CPU time
are its own: (a) the floor, every message read and CDR-decoded with mcap + mcap-ros2-support,
and (b) `gsf-data convert` of the file, run as its console script runs it (progress bar and
summary lines included). Each is run --repeat times, alternating, and the medians are
reported; with several --mb sizes, one result per size (memory should be flat in log size).
The floor reads with the mcap library's defaults (no CRC checks); convert checks the chunk and
data-section CRCs as it always does. Where the time goes: docs/convert.md, "Speed and memory".

    .venv/bin/python benchmarks/bench_convert.py [--mb 300 600 1200] [--repeat 3] [--work DIR]
        [--quick] [--json PATH]

Target (issue 23): convert at >= 0.8 of the floor's MB/s, with flat memory.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from record import Record, add_options, quick_defaults

DISTINCT_FRAMES = 20


def build_mcap(work: Path, target_mb: float) -> Path:
    from mcap_ros2.writer import Writer

    from gsf_data.convert import export_mcap as ex
    from gsf_data.convert.ros2_schemas import definition, schema_name
    from gsf_data.sim.synth_job import SynthSpec, synthesize
    from gsf_data.store.dataset import Dataset

    synth = work / "synth"
    spec = SynthSpec(
        logs=1, frames=DISTINCT_FRAMES, rig="stereo", image_width=320, image_height=180
    )
    synthesize(synth, spec, progress=False)
    ds = Dataset.open(synth)
    frames = [ds.frame(i) for i in range(DISTINCT_FRAMES)]
    calibration = ds.calibration(frames[0].log_id)
    path = work / "bench.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        types = ("tf2_msgs/TFMessage", "sensor_msgs/PointCloud2", "sensor_msgs/CompressedImage")
        types += ("sensor_msgs/CameraInfo", "visualization_msgs/MarkerArray")
        schemas = {t: writer.register_msgdef(schema_name(t), definition(t)) for t in types}
        t0 = frames[0].timestamp_ns
        static = [
            ex._transform(ex.EGO_FRAME, c.sensor, c.ego_from_sensor, t0)
            for c in calibration.values()
        ]
        writer.write_message("/tf_static", schemas[types[0]], {"transforms": static}, t0)
        i = 0
        while stream.tell() < target_mb * 1e6:
            frame = frames[i % DISTINCT_FRAMES]
            ns = t0 + i * 100_000_000
            pose = ex._transform(ex.WORLD_FRAME, ex.EGO_FRAME, frame.world_from_ego, ns)
            writer.write_message("/tf", schemas[types[0]], {"transforms": [pose]}, ns)
            for name, scan in frame.lidar.items():
                msg = ex.pointcloud2(scan, name)
                msg["header"] = ex._header(ns, name)
                writer.write_message(f"/{name}/points", schemas[types[1]], msg, ns)
            for name, image in frame.camera.items():
                info = ex.camera_info(calibration[name], ns)
                writer.write_message(f"/{name}/camera_info", schemas[types[3]], info, ns)
                msg = {"header": ex._header(ns, name), "format": image.encoding, "data": image.data}
                writer.write_message(f"/{name}/image/compressed", schemas[types[2]], msg, ns)
            writer.write_message("/boxes", schemas[types[4]], ex.marker_array(frame.boxes, ns), ns)
            i += 1
        writer.finish()
    return path


def floor(path: str) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        count = sum(
            1 for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        )
    print(count)
    print(_peak_rss_mb())


def _peak_rss_mb() -> float:
    """This process's own peak RSS: VmHWM of its address space. (A child's ru_maxrss would
    start from the parent's RSS at fork, which holds the synthetic dataset.)"""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_convert(path: str, out: str) -> None:
    """`gsf-data convert PATH --out OUT`, as its console script runs it (gsf_data.cli.run)."""
    import atexit

    from gsf_data.cli import run
    from gsf_data.store.manifest import Manifest

    def report() -> None:
        # the command prints its own lines first: measure() reads the last two words
        print(Manifest.load(Path(out)).num_frames)
        print(_peak_rss_mb())

    atexit.register(report)
    sys.argv = ["gsf-data", "convert", path, "--out", out]
    run()


def measure(args: list[str]) -> tuple[float, float, float, str]:
    """Wall seconds, CPU seconds, peak RSS (MB) and count printed of a child run of `args`."""
    with tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        child = subprocess.Popen(
            [sys.executable, __file__, *args], stdout=subprocess.PIPE, stderr=err, text=True
        )
        assert child.stdout is not None
        out = child.stdout.read()
        # wait4, not RUSAGE_CHILDREN: the latter sums the CPU of every child so far
        _, status, usage = os.wait4(child.pid, 0)
        seconds = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        if child.returncode:
            err.seek(0)
            raise RuntimeError(f"{args[:2]} failed:\n{err.read().decode(errors='replace')}")
    count, peak = out.split()[-2:]
    return seconds, usage.ru_utime + usage.ru_stime, float(peak), count


def bench(work: Path, target_mb: float, repeat: int) -> dict[str, float | int]:
    """Medians of `repeat` alternating floor and convert runs on a log of `target_mb` MB."""
    path = build_mcap(work, target_mb)
    size_mb = path.stat().st_size / 1e6
    runs: dict[str, list[tuple[float, float, float]]] = {"floor": [], "convert": []}
    messages = frames = ""
    for _ in range(repeat):
        wall, cpu, peak, messages = measure(["--child", "floor", str(path)])
        runs["floor"].append((wall, cpu, peak))
        shutil.rmtree(work / "out", ignore_errors=True)
        wall, cpu, peak, frames = measure(["--child", "convert", str(path), str(work / "out")])
        runs["convert"].append((wall, cpu, peak))

    def median(kind: str, i: int) -> float:
        return statistics.median(run[i] for run in runs[kind])

    floor_s, conv_s = median("floor", 0), median("convert", 0)
    return {
        "mcap_mb": round(size_mb, 1),
        "messages": int(messages),
        "frames": int(frames),
        "repeats": repeat,
        "floor_mb_per_s": round(size_mb / floor_s, 1),
        "convert_mb_per_s": round(size_mb / conv_s, 1),
        "ratio_convert_vs_floor": round(floor_s / conv_s, 3),
        "floor_cpu_s": round(median("floor", 1), 2),
        "convert_cpu_s": round(median("convert", 1), 2),
        "ratio_cpu": round(median("floor", 1) / median("convert", 1), 3),
        "floor_peak_rss_mb": round(median("floor", 2)),
        "convert_peak_rss_mb": round(median("convert", 2)),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mb", type=float, nargs="+", default=[300.0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--child", nargs="+", default=None, help=argparse.SUPPRESS)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, mb=[5.0], repeat=1)
    if args.child:
        {"floor": floor, "convert": run_convert}[args.child[0]](*args.child[1:])
        return
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic log", "pip install 'gsf[sim]'"):
            bench_sizes(args, record)


def bench_sizes(args: argparse.Namespace, record: Record) -> None:
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_convert_"))
    results = []
    for mb in args.mb:
        size_work = work / f"{mb:g}mb"
        size_work.mkdir(parents=True, exist_ok=True)
        results.append(bench(size_work, mb, args.repeat))
        shutil.rmtree(size_work / "out", ignore_errors=True)
    print(json.dumps(results if len(results) > 1 else results[0], indent=2))
    for r in results:
        record.add(
            f"ROS 2 MCAP of {r['mcap_mb']:g} MB, {r['frames']} frames",
            r["convert_mb_per_s"],
            "MB/s",
            "floor: mcap read + CDR decode",
            r["floor_mb_per_s"],
            "ours / floor",
            ">= 0.8",  # issue 23 (0.5 before)
            r["convert_peak_rss_mb"],
        )
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
