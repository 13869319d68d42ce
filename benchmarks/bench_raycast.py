"""Raycast speed and peak memory at the paper's setting vs a dense per-camera baseline.

Setting: one frame of the synthetic panoramic rig's 6 WFOV cameras (80 deg HFOV, images of
960 x 540, the paper's half resolution of 1920 x 1080) with 64-channel feature maps at stride
8 (120 x 68); target Space x, y in [-51.2, 51.2] m, z in [-2, 12] m at [0.4, 0.4, 1.0] m
(256 x 256 x 14 = 917,504 voxels), mean over cameras.

Baseline (ImVoxelNet-style dense sampling, the naive per-camera loop): for each camera,
project every voxel, grid_sample the feature map at every voxel, mask the ones outside the
image or behind the camera, accumulate sums and counts, divide. Same inputs, same pixel
convention and border handling, so the outputs must agree (checked). Each method runs in its
own subprocess so peak memory (CPU: the process's max RSS above its start; CUDA:
torch.cuda.max_memory_allocated) belongs to it alone.

    .venv/bin/python benchmarks/bench_raycast.py [--device cpu|cuda] [--repeats 3] [--backward]
        [--quick] [--json PATH]

Target (docs/results.md): faster than dense, and less peak memory. --quick times a coarse
lattice of 1.6 x 1.6 x 2 m (64 x 64 x 7 voxels) instead.
"""

from __future__ import annotations

import argparse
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
import torch.nn.functional as F
from record import Record, add_options

from gsf_model.encoders.raycast import raycast
from gsf_model.primitives.camera import resize_intrinsics
from gsf_model.primitives.space import CartesianSpace

SPACE = CartesianSpace((-51.2, -51.2, -2.0), (51.2, 51.2, 12.0), (0.4, 0.4, 1.0))
QUICK_SPACE = CartesianSpace((-51.2, -51.2, -2.0), (51.2, 51.2, 12.0), (1.6, 1.6, 2.0))
IMAGE = (960, 540)
FEATURE = (120, 68)  # stride 8
CHANNELS = 64


def inputs(device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """features (1, 6, C, h, w), intrinsics (1, 6, 3, 3) feature pixels, camera_from_ego."""
    from gsf_data.sim.camera import camera_rig

    cams = [c for c in camera_rig("panoramic", *IMAGE) if c.name != "cam_front_narrow"]
    intrinsics, poses = [], []
    for cam in cams:
        fx, fy, cx, cy, _, _ = resize_intrinsics(cam.K, *IMAGE, *FEATURE)
        intrinsics.append([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        poses.append(np.linalg.inv(cam.ego_from_camera))
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(1, len(cams), CHANNELS, FEATURE[1], FEATURE[0], generator=generator)
    k = torch.tensor(intrinsics, dtype=torch.float32)[None]
    m = torch.tensor(np.stack(poses), dtype=torch.float64)[None]
    return features.to(device), k.to(device), m.to(device)


def dense(
    features: torch.Tensor,
    intrinsics: torch.Tensor,
    camera_from_space: torch.Tensor,
    space: CartesianSpace = SPACE,
) -> torch.Tensor:
    """(1, C, Z, X, Y): every voxel sampled in every camera, averaged over the visible ones."""
    _, k, c, h, w = features.shape
    centres = space.cell_centres(torch.float32, features.device).reshape(-1, 3)
    total = features.new_zeros(c, len(centres))
    count = features.new_zeros(len(centres))
    for i in range(k):
        m = camera_from_space[0, i].to(torch.float32)
        cam = centres @ m[:3, :3].T + m[:3, 3]
        z = cam[:, 2]
        ahead = z > 0.1
        z = torch.where(ahead, z, torch.ones_like(z))
        kk = intrinsics[0, i]
        u = kk[0, 0] * cam[:, 0] / z + kk[0, 2]
        v = kk[1, 1] * cam[:, 1] / z + kk[1, 2]
        visible = ahead & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
        grid = torch.stack([(2 * u + 1) / w - 1, (2 * v + 1) / h - 1], -1)[None, None]
        sampled = F.grid_sample(
            features[:, i], grid, mode="bilinear", padding_mode="border", align_corners=False
        )[0, :, 0]
        total = total + sampled * visible
        count = count + visible
    return (total / count.clamp(min=1)).reshape(1, c, *space.shape)


def run_one(
    method: str,
    device_name: str,
    repeats: int,
    backward: bool,
    space: CartesianSpace,
    out_dir: Path,
) -> dict[str, Any]:
    torch.set_num_threads(1)
    device = torch.device(device_name)
    features, intrinsics, poses = inputs(device)
    features.requires_grad_(backward)
    start_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)

    def call() -> torch.Tensor:
        if method == "raycast":
            return raycast(features, intrinsics, poses, space, "mean")
        return dense(features, intrinsics, poses, space)

    times = []
    out = None
    for _ in range(repeats + 1):  # the first call warms up
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        out = call()
        if backward:
            out.sum().backward()
            features.grad = None
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t)
        if backward:
            out = out.detach()
    if device.type == "cuda":
        peak = (torch.cuda.max_memory_allocated(device) - base) / 2**20
    else:  # ru_maxrss is KiB on Linux
        peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - start_rss) / 1024
    assert out is not None
    np.save(out_dir / f"{method}.npy", out.detach().cpu().numpy())
    return {"method": method, "ms": 1e3 * float(np.median(times[1:])), "peak_mib": peak}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--backward", action="store_true", help="time forward + backward")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    add_options(parser)
    args = parser.parse_args()
    space = QUICK_SPACE if args.quick else SPACE
    if args.child:
        method, out_dir = args.child
        result = run_one(method, args.device, args.repeats, args.backward, space, Path(out_dir))
        print(json.dumps(result))
        return
    with Record(__file__, args) as record:
        if args.device.startswith("cuda") and not torch.cuda.is_available():
            record.skip("every figure", f"--device {args.device}: no CUDA device is available")
        elif record.require("open3d", "the synthetic camera rig", "pip install 'gsf[sim]'"):
            bench(args, space, record)


def bench(args: argparse.Namespace, space: CartesianSpace, record: Record) -> None:
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_raycast_") as tmp:
        for method in ("raycast", "dense"):
            cmd = [sys.executable, __file__, "--child", method, tmp, "--device", args.device]
            cmd += ["--repeats", str(args.repeats)] + (["--backward"] if args.backward else [])
            cmd += ["--quick"] if args.quick else []
            line = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            results[method] = json.loads(line.strip().splitlines()[-1])
        a = np.load(Path(tmp) / "raycast.npy")
        b = np.load(Path(tmp) / "dense.npy")
    seen = np.abs(b).sum(1) > 0
    passes = "forward + backward" if args.backward else "forward"
    setting = "a coarse (--quick)" if args.quick else "the paper's"
    print(
        f"Raycast at {setting} setting: 6 cameras, {CHANNELS} x {FEATURE[1]} x {FEATURE[0]} "
        f"features, {np.prod(space.shape)} voxels {space.shape}, device {args.device}, "
        f"{passes}, 1 thread"
    )
    print(
        f"voxels seen by >= 1 camera: {seen.mean():.1%}; max |raycast - dense| = "
        f"{np.abs(a - b).max():.2e}"
    )
    for name in ("raycast", "dense"):
        r = results[name]
        print(f"  {name:8s} {r['ms']:9.1f} ms   peak {r['peak_mib']:8.1f} MiB")
    ratio = results["dense"]["ms"] / results["raycast"]["ms"]
    memory = results["dense"]["peak_mib"] / max(results["raycast"]["peak_mib"], 1e-9)
    print(f"  raycast is {ratio:.2f}x faster, {memory:.2f}x less peak memory than dense")
    ours, base = results["raycast"], results["dense"]
    what = f"6 cameras, {np.prod(space.shape):,} voxels, {passes}, {args.device}, 1 thread"
    dense_name = "dense per-camera grid_sample"
    peak = ours["peak_mib"] if ours["peak_mib"] > 0 else None
    record.add(what, ours["ms"], "ms", dense_name, base["ms"], "dense / ours", "> 1", peak)
    if peak is None or base["peak_mib"] <= 0:
        record.skip(f"{what}: peak memory", "the growth of max RSS was 0: too small to measure")
    else:
        what += ", peak memory"
        record.add(what, peak, "MiB", dense_name, base["peak_mib"], "dense / ours", "> 1", peak)
    if not np.allclose(a, b, atol=1e-4):
        raise SystemExit("raycast and dense outputs differ")


if __name__ == "__main__":
    main()
