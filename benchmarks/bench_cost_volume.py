"""The stereo cost volume's 3D aggregation: the DSGN-style hour-glass against the two-layer
(plain) version it replaced, and in the encoder's channels-last layout against the default
channels-first one, forward + backward time and peak memory on CPU.

The rest of the encoder (featurizer, plane sweep, depth softmax, lifting, SpaceWarp) is the
same for both, so the aggregation alone is timed, on a plane-sweep volume of the shape each
setting builds: (N, 2C + 1, D, H / s, W / s) for C feature channels at stride s (left
features, warped right features, their correlation). Settings: `tiny` (the tiny configs:
576 x 270 images, C 16, stride 4, 24 planes, width 16; plain 2 layers against a 2-layer stem
and 1 stack; N 4, their training batch), `full` (the full configs: 768 x 360, C 64, stride 8,
64 planes, width 32; plain 4 layers against a 4-layer stem and 3 stacks) and `paper` (the
paper's 1536 x 720 images, otherwise as full; slow and several GB: one timed run); full and
paper at N 1, for memory (at N 1 torch runs some small 3D convolutions on its native kernels,
not oneDNN's, and the layout matters less there). Layouts: `first` (the volume as torch.cat
builds it, channels-first, as before) and `last` (channels-last on the CPU, as the encoder
runs it today; the encoder builds its volume channels-last in one copy, `conv3d_cat`, where
this converts one inside the timed step, so it slightly understates the saving). Each
(setting, aggregation, layout) runs in its own process, so its peak RSS is its own; torch uses
--threads threads.

    .venv/bin/python benchmarks/bench_cost_volume.py [--sizes tiny full] [--repeat 3] [--threads 1]
        [--quick] [--json PATH]

No target: the figures are what the hour-glass costs over the plain aggregation (both
channels-first, as they were compared when it came) and what the channels-last layout saves.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

from record import Record, add_options, quick_defaults

SETTINGS = {
    # name: (image W, H, feature channels C, stride, planes, width, plain layers, stem, stacks,
    # batch)
    "tiny": (576, 270, 16, 4, 24, 16, 2, 2, 1, 4),
    "full": (768, 360, 64, 8, 64, 32, 4, 4, 3, 1),
    "paper": (1536, 720, 64, 8, 64, 32, 4, 4, 3, 1),
}


def run_one(
    setting: str, aggregation: str, layout: str, repeat: int, threads: int
) -> dict[str, float]:
    """Time forward + backward of one aggregation in one layout in this process; its peak RSS."""
    import torch

    from gsf_model.encoders import hourglass
    from gsf_model.encoders.stereo_cost_volume import StereoCostVolumeConfig, _aggregation

    if layout == "first":  # the code before: no layout change, the hour-glass's included
        hourglass.conv3d_layout = lambda volume: volume

    torch.set_num_threads(threads)
    width, height, channels, stride, planes, volume_width, plain, stem, stacks, batch = SETTINGS[
        setting
    ]
    config = StereoCostVolumeConfig(
        volume_channels=volume_width,
        volume_layers=plain if aggregation == "plain" else stem,
        aggregation=aggregation,  # type: ignore[arg-type]
        hourglass_stacks=stacks,
    )
    module, _ = _aggregation(config, 2 * channels + 1)
    shape = (batch, 2 * channels + 1, planes, -(-height // stride), -(-width // stride))
    volume = torch.randn(shape, requires_grad=True)

    def step() -> None:
        module.zero_grad()
        module(hourglass.conv3d_layout(volume)).square().mean().backward()

    step()  # warm-up: allocations, oneDNN primitives
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    params = sum(p.numel() for p in module.parameters())
    return {"seconds": statistics.median(times), "peak_mb": peak_mb, "parameters": params}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "full"], choices=list(SETTINGS))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--one", nargs=3, metavar=("SETTING", "AGGREGATION", "LAYOUT"), help=argparse.SUPPRESS
    )
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, sizes=["tiny"], repeat=1)
    if args.one:
        print(json.dumps(run_one(*args.one, args.repeat, args.threads)))
        return
    with Record(__file__, args) as record:
        bench(args, record)


RUNS = (("plain", "first"), ("hourglass", "first"), ("hourglass", "last"))


def bench(args: argparse.Namespace, record: Record) -> None:
    threads = f"{args.threads} thread(s)"
    print(f"forward + backward of the 3D aggregation, median of {args.repeat}, {threads}")
    print(
        "| setting | volume (N, C, D, h, w) | plain s | hourglass s | hourglass, channels-last s "
        "| hourglass / plain | channels-last speed-up | peak MB (plain / hourglass / last) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for setting in args.sizes:
        results = {}
        repeat = 1 if setting == "paper" else args.repeat
        for aggregation, layout in RUNS:
            command = [sys.executable, __file__, "--one", setting, aggregation, layout]
            command += ["--repeat", str(repeat), "--threads", str(args.threads)]
            out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
            results[aggregation, layout] = json.loads(out.strip().splitlines()[-1])
        w, h, c, s, d = SETTINGS[setting][:5]
        n = SETTINGS[setting][-1]
        plain, hour, last = (results[run] for run in RUNS)
        print(
            f"| {setting} | ({n}, {2 * c + 1}, {d}, {-(-h // s)}, {-(-w // s)}) | "
            f"{plain['seconds']:.3f} | "
            f"{hour['seconds']:.3f} | {last['seconds']:.3f} | "
            f"{hour['seconds'] / plain['seconds']:.2f} | "
            f"{hour['seconds'] / last['seconds']:.2f}x | "
            f"{plain['peak_mb']:.0f} / {hour['peak_mb']:.0f} / {last['peak_mb']:.0f} |"
        )
        what = f"{setting} ({w} x {h}), 3D aggregation forward + backward, {threads}"
        record.add(
            what,
            hour["seconds"],
            "s",
            "plain two-layer aggregation",
            plain["seconds"],
            "ours / plain",
            peak_mib=hour["peak_mb"],
        )
        record.add(
            f"{what}, channels-last (as the encoder runs it)",
            last["seconds"],
            "s",
            "the hour-glass channels-first",
            hour["seconds"],
            "channels-first / ours",
            peak_mib=last["peak_mb"],
        )


if __name__ == "__main__":
    main()
