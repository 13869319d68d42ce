"""Convert speed and memory against the floor: reading and decoding the same MCAP messages
with the mcap library alone.

An MCAP is built from a small synthetic dataset by export-mcap's message builders, repeating
its frames with fresh timestamps until it reaches --mb megabytes (so building stays cheap);
then, each in its own process so peak RSS is its own, (a) the floor: every message read and
CDR-decoded with mcap + mcap-ros2-support, and (b) `gsf_data.convert.convert` of the file.

    .venv/bin/python benchmarks/bench_convert.py [--mb 300] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def build_mcap(work: Path, target_mb: float) -> Path:
    from mcap_ros2.writer import Writer

    from gsf_data.convert import export_mcap as ex
    from gsf_data.convert.ros2_schemas import definition, schema_name
    from gsf_data.dataset import Dataset
    from gsf_data.sim.synthesize import SynthSpec, synthesize

    synth = work / "synth"
    spec = SynthSpec(logs=1, frames=2, rig="stereo", image_width=320, image_height=180)
    synthesize(synth, spec, progress=False)
    ds = Dataset.open(synth)
    frames = [ds.frame(i) for i in range(2)]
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
            frame = frames[i % 2]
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


def run_convert(path: str, out: str) -> None:
    from gsf_data.convert.convert import convert, plan_inputs

    report = convert(plan_inputs([Path(path)], None, None), out, progress=False)
    print(report.manifest.num_frames)


def measure(args: list[str]) -> tuple[float, float, str]:
    """Seconds, peak RSS (MB) and stdout of this script run with `args` in a child process."""
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, __file__, *args], capture_output=True, text=True, check=True
    )
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return seconds, peak, out.stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mb", type=float, default=300.0)
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--child", nargs="+", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        {"floor": floor, "convert": run_convert}[args.child[0]](*args.child[1:])
        return
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_convert_"))
    path = build_mcap(work, args.mb)
    size_mb = path.stat().st_size / 1e6
    # RUSAGE_CHILDREN is the max over children so far: run the lighter floor first
    floor_s, floor_peak, messages = measure(["--child", "floor", str(path)])
    shutil.rmtree(work / "out", ignore_errors=True)
    conv_s, conv_peak, frames = measure(["--child", "convert", str(path), str(work / "out")])
    result = {
        "mcap_mb": round(size_mb, 1),
        "messages": int(messages),
        "frames": int(frames),
        "floor_mb_per_s": round(size_mb / floor_s, 1),
        "convert_mb_per_s": round(size_mb / conv_s, 1),
        "ratio_convert_vs_floor": round(floor_s / conv_s, 3),
        "floor_peak_rss_mb": round(floor_peak),
        "convert_peak_rss_mb": round(conv_peak),
    }
    print(json.dumps(result, indent=2))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
