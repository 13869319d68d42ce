"""The same simulate-lidar job on 1 and 2 local workers and on a 2-CPU local Ray cluster.

Prints wall time and speed-up against one worker, so the overhead of each engine is known,
and checks that all three wrote the same bytes. Run: .venv/bin/python benchmarks/bench_scale.py
[--logs 4 --frames 10] [--quick] [--json PATH]. Without ray (gsf[ray]) its run is skipped.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from record import Record, add_options, quick_defaults

from gsf_data.jobs.shard_jobs import Executor
from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdSpec
from gsf_data.store.manifest import Manifest

ONE = "local, 1 worker"
RAY = "ray, 2-CPU local cluster"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--frames", type=int, default=30)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, logs=2, frames=2)
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic HD dataset", "pip install 'gsf[sim]'"):
            with_ray = record.require("ray", "a Ray cluster", "pip install 'gsf[ray]'", what=RAY)
            bench(args, record, with_ray)


def bench(args: argparse.Namespace, record: Record, with_ray: bool) -> None:
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "hd"
        synthesize(
            src,
            SynthSpec(logs=args.logs, frames=args.frames, rig="none", seed=0),
            workers=2,
            progress=False,
        )
        runs = {ONE: Executor(workers=1), "local, 2 workers": Executor(workers=2)}
        if with_ray:
            import ray

            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            runs[RAY] = Executor(kind="ray")
        timings, hashes = {}, {}
        for name, executor in runs.items():
            out = Path(tmp) / name.replace(" ", "_").replace(",", "")
            start = time.perf_counter()
            simulate_lidar(src, out, LdSpec(), executor=executor, progress=False)
            timings[name] = time.perf_counter() - start
            hashes[name] = [f.sha256 for f in Manifest.load(out).files()]
        if with_ray:
            ray.shutdown()
    base = timings[ONE]
    print(f"simulate-lidar of {args.logs} logs x {args.frames} HD frames")
    print(f"{'executor':<28}{'wall s':>8}{'speed-up':>10}")
    for name, seconds in timings.items():
        print(f"{name:<28}{seconds:>8.2f}{base / seconds:>10.2f}")
    same = all(h == hashes[ONE] for h in hashes.values())
    print(f"identical bytes across executors: {same}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"driver peak RSS: {peak:.0f} MiB")
    for name, seconds in timings.items():
        if name != ONE:
            what = f"simulate-lidar, {args.logs} logs x {args.frames} HD frames, {name}"
            # the speed-up over one worker: below 1 where starting workers costs more
            record.add(what, seconds, "s", ONE, base, "1 worker / ours", peak_mib=peak)
    if not same:
        raise SystemExit("the executors wrote different bytes")


if __name__ == "__main__":
    main()
