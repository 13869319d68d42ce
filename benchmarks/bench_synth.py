"""Synthetic sensor speed: our LiDAR scan and camera renders vs open3d casting the same rays.

The floor for this design is open3d's `RaycastingScene.cast_rays` on prebuilt ray tensors in
the same world; everything we add (ray setup, echo model, noise, shading) shows as the ratio.
Also times a whole panoramic frame as `gsf-data synth` makes it (world, LiDAR, 7 cameras,
JPEG encoding, boxes). Run: .venv/bin/python benchmarks/bench_synth.py [--repeats N] [--quick]
[--json PATH]
"""

from __future__ import annotations

import argparse
import resource

import numpy as np
from record import Record, add_options, quick_defaults
from timing import median_ms

from gsf_data.counter_rng import stream_key

FRAME_BUDGET_MS = 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, repeats=2)
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic world", "pip install 'gsf[sim]'"):
            bench(args, record)


def bench(args: argparse.Namespace, record: Record) -> None:
    import open3d as o3d

    from gsf_data.sim.camera import render
    from gsf_data.sim.lidar import simulate_scan
    from gsf_data.sim.lidar_rig import load_lidar_rig
    from gsf_data.sim.synth_job import SyntheticLog, SynthSpec

    roof = load_lidar_rig("hd64").units[0]

    spec = SynthSpec(logs=1, frames=20, rig="panoramic", seed=0)
    log = SyntheticLog(spec, 0)
    world = log.world(5)
    world_from_ego = log.scene.world_from_ego(log.time(5))
    world_from_sensor = world_from_ego @ roof.ego_from_sensor
    key = stream_key(0, "bench")

    directions = roof.model.ray_table[0] @ world_from_sensor[:3, :3].astype(np.float32).T
    origins = np.broadcast_to(world_from_sensor[:3, 3].astype(np.float32), directions.shape)
    lidar_rays = o3d.core.Tensor(np.concatenate([origins, directions], axis=1))
    raycast = world._raycast

    ours = median_ms(
        lambda: simulate_scan(roof.model, world, world_from_sensor, key, 0), args.repeats
    )
    floor = median_ms(lambda: raycast.cast_rays(lidar_rays), args.repeats)
    n = len(directions)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    record.add(
        f"one HD scan, lidar_top (hd64), {n:,} rays",
        ours,
        "ms",
        "open3d cast_rays on prebuilt rays",
        floor,
        "ours / open3d",
        "<= 1.5",
        peak,
    )
    print(f"{'sensor':<18}{'rays':>9}{'ours ms':>10}{'open3d ms':>11}{'ratio':>7}{'Mrays/s':>9}")
    print(
        f"{'lidar_top (hd64)':<18}{n:>9}{ours:>10.2f}{floor:>11.2f}{ours / floor:>7.2f}"
        f"{n / ours / 1e3:>9.2f}"
    )

    for cam in log.cameras:
        world_from_camera = world_from_ego @ cam.ego_from_camera
        d = cam.pixel_rays @ world_from_camera[:3, :3].astype(np.float32).T
        o = np.broadcast_to(world_from_camera[:3, 3].astype(np.float32), d.shape)
        rays = o3d.core.Tensor(np.concatenate([o, d], axis=1))
        ours = median_ms(lambda cam=cam: render([cam], world, world_from_ego), args.repeats)
        floor = median_ms(lambda rays=rays: raycast.cast_rays(rays), args.repeats)
        print(
            f"{cam.name:<18}{len(d):>9}{ours:>10.2f}{floor:>11.2f}{ours / floor:>7.2f}"
            f"{len(d) / ours / 1e3:>9.2f}"
        )

    all_cams = median_ms(lambda: render(log.cameras, world, world_from_ego), args.repeats)
    frame = median_ms(lambda: log.frame(5), max(3, args.repeats // 3))
    width, height = spec.image_size
    print(f"all 7 cameras in one batched cast: {all_cams:.1f} ms")
    print(
        f"whole panoramic frame ({width}x{height} per camera, JPEG, boxes): {frame:.1f} ms "
        f"(target < {FRAME_BUDGET_MS:.0f} ms)"
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: {peak:.0f} MiB")
    record.add(
        f"whole panoramic frame: LiDAR + 7 cameras {width}x{height}, JPEG, boxes",
        frame,
        "ms",
        "budget",
        FRAME_BUDGET_MS,
        "ours / budget",
        "< 1",
        peak,
    )


if __name__ == "__main__":
    main()
