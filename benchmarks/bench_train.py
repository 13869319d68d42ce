"""Training-step speed of the tiny LiDAR and fusion configs: today's code vs candidate
speed-ups, side by side in one process on the same batch.

A step is forward, losses, backward and an Adam step on a batch of 4 synthetic frames, one
torch thread (as `train.threads` sets): panoramic frames, or stereo ones at 576 x 270 for the
`stereo_*` configs (e.g. `--configs stereo_cv_supervised_tiny`). Variants:

- `baseline`: the model as `gsf-model train` builds it today;
- `before`: the code before the speed-ups (`train_before.py`): the grid_sample warp of every
  encoder Grid onto the backbone lattice (today a lattice of the same extent is a bilinear
  resize), the PointNet encoder's scatter pooling over every point slot and torch's batch
  norm and ReLU on its points (today numba loops over each voxel's run of real points and one
  numba batch norm + ReLU, `voxel_pooling`, `point_layer`), torch's own backward of the
  Raycast's bilinear gather, the stereo cost volume channels-first with a grid_sample plane
  sweep and SSIM's window means by avg_pool2d;
- `channels_last`: every 4-D parameter and activation in channels-last memory format;
- `compile`: `torch.compile` of the backbone and the heads (inductor, CPU; the first step
  pays the compilation, reported apart).

The variants take turns step by step (so drifting machine load hits them alike); the median of
`--steps` is reported with the ratio to the baseline, and each variant's loss after one step
from the same weights (numerically the same model: the losses must agree to ~1e-5). Peak
memory is the max RSS of a child process running one variant's steps alone.

    .venv/bin/python benchmarks/bench_train.py [--configs hd_lidar_tiny,hd_lidar_vision_tiny]
        [--variants baseline,before,channels_last] [--steps 8] [--quick] [--json PATH]

Target (docs/results.md): today's step 1.5x faster than the code before (`before`).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from record import Record, add_options, quick_defaults
from train_before import before

from gsf_data.store.dataset import Dataset
from gsf_model.config import load_config
from gsf_model.data import Collate, FrameSamples
from gsf_model.model import GSFModel

VARIANTS = ("baseline", "before", "channels_last", "compile")
LIDAR_BEFORE = (
    "the code before (grid_sample warp, scatter pooling, torch's point batch norm, "
    "embedding_bag backward)"
)


def make_batch(model: GSFModel, data: Path, size: int = 4) -> dict[str, Any]:
    """The collated inputs and targets of the first `size` training frames of `data`."""
    ds = Dataset.open(data)
    samples = FrameSamples(
        ds, ds.frame_indices("train"), model.encoder_inputs(), model.head_targets()
    )
    return Collate(samples.inputs, samples.targets)([samples[i] for i in range(size)])


def prepare(base: GSFModel, variant: str) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    """A copy of `base` (same weights) set up as `variant`, and its optimizer."""
    model = copy.deepcopy(base)
    if variant == "channels_last":
        with torch.no_grad():  # the 4-D ones: the stereo configs' 3D convolutions have 5-D
            for parameter in model.parameters():
                if parameter.dim() == 4:
                    parameter.data = parameter.data.contiguous(memory_format=torch.channels_last)
    elif variant == "compile":
        model.backbone = torch.compile(model.backbone)  # type: ignore[assignment]
        for name in list(model.heads):
            model.heads[name] = torch.compile(model.heads[name])  # type: ignore[assignment]
    elif variant not in ("baseline", "before"):
        raise SystemExit(f"error: --variants: {variant!r}; expected some of {VARIANTS}")
    return model, torch.optim.Adam(model.parameters(), lr=1e-3)


def step(
    model: Any, optimizer: torch.optim.Optimizer, batch: dict[str, Any], variant: str = ""
) -> float:
    """One training step; the loss before it. `before` steps run as the code was before the
    speed-ups (`train_before.before`)."""
    with before() if variant == "before" else contextlib.nullcontext():
        loss = model.losses(model(batch["inputs"]), batch["targets"])["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return float(loss.detach())


def peak_rss_mib(config: str, variant: str, data: Path, steps: int) -> float:
    """Max RSS (MiB) of a child process that runs `steps` steps of one variant."""
    code = (
        "import json, resource, sys, torch; sys.path.insert(0, 'benchmarks');"
        "import bench_train as b; torch.set_num_threads(1); torch.manual_seed(0);"
        f"m = b.GSFModel.from_config(b.load_config({config!r}));"
        f"x = b.make_batch(m, b.Path({str(data)!r})); m, o = b.prepare(m, {variant!r});"
        f"[b.step(m, o, x, {variant!r}) for _ in range({steps})];"
        "print(json.dumps(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


def bench(config: str, variants: list[str], data: Path, steps: int, record: Record) -> None:
    torch.manual_seed(0)
    base = GSFModel.from_config(load_config(config))
    batch = make_batch(base, data)
    prepared, first_loss, first_s = {}, {}, {}
    for variant in variants:
        start = time.perf_counter()
        prepared[variant] = prepare(base, variant)
        first_loss[variant] = step(*prepared[variant], batch, variant)
        first_s[variant] = time.perf_counter() - start
    times: dict[str, list[float]] = {v: [] for v in variants}
    for _ in range(steps):
        for variant in variants:
            start = time.perf_counter()
            step(*prepared[variant], batch, variant)
            times[variant].append(time.perf_counter() - start)
    baseline = float(np.median(times[variants[0]]))
    print(f"\n{config}: step of 4 frames, 1 thread, median of {steps}")
    print(f"{'variant':<16}{'ms':>9}{'ratio':>8}{'first step s':>14}{'loss 1':>12}{'peak MiB':>10}")
    peaks = {}
    for variant in variants:
        median = float(np.median(times[variant]))
        mib = peaks[variant] = peak_rss_mib(config, variant, data, 2)
        print(
            f"{variant:<16}{1e3 * median:>9.0f}{baseline / median:>7.2f}x{first_s[variant]:>14.1f}"
            f"{first_loss[variant]:>12.6f}{mib:>10.0f}"
        )
    step_of = f"step of 4 frames, 1 thread, median of {steps}"
    ms = {v: 1e3 * float(np.median(times[v])) for v in variants}
    for variant in variants[1:]:
        if variant == "before":
            what = f"{config}, training {step_of}"
            reference = (
                "the code before (channels-first cost volume, grid_sample plane sweep, "
                "avg_pool2d SSIM)"
                if config.startswith("stereo_")
                else LIDAR_BEFORE
            )
            record.add(
                what,
                ms["baseline"],
                "ms",
                reference,
                ms[variant],
                "before / ours",
                ">= 1.5",
                peak_mib=peaks["baseline"],
            )
        else:
            what = f"{config}, training {step_of}, {variant}"
            today = "today's model (baseline variant)"
            record.add(
                what,
                ms[variant],
                "ms",
                today,
                ms["baseline"],
                "today / ours",
                peak_mib=peaks[variant],
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="hd_lidar_tiny,hd_lidar_vision_tiny")
    parser.add_argument("--variants", default="baseline,before,channels_last")
    parser.add_argument("--steps", type=int, default=8)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, configs="hd_lidar_tiny", variants="baseline,before", steps=1)
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic training frames", "pip install 'gsf[sim]'"):
            run(args, record)


def run(args: argparse.Namespace, record: Record) -> None:
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    torch.set_num_threads(1)
    variants = args.variants.split(",")
    if variants[0] != "baseline":
        variants.insert(0, "baseline")
    with tempfile.TemporaryDirectory() as tmp:
        datasets: dict[str, Path] = {}
        for config in args.configs.split(","):
            rig = "stereo" if config.startswith("stereo_") else "panoramic"
            if rig not in datasets:
                datasets[rig] = Path(tmp) / rig
                # the stereo configs' own image size (no upsampling inside the step)
                width, height = (576, 270) if rig == "stereo" else (None, None)
                spec = SynthSpec(
                    logs=1,
                    frames=4,
                    rig=rig,
                    splits=(("train", 1.0),),
                    image_width=width,
                    image_height=height,
                )
                synthesize(datasets[rig], spec, progress=False)
            print(
                f"peak RSS of this process so far: "
                f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB"
            )
            bench(config, variants, datasets[rig], args.steps, record)


if __name__ == "__main__":
    main()
