"""Visibility speed: one frame of 50 boxes and 7 cameras, ours (numba) vs a plain numpy version.

The frame is a synthetic panoramic one (hd64 LiDAR, ~108k points; the 50 boxes nearest the
ego; the 7-camera rig). The numpy version below computes the same thing the same way (range
image from ring/azimuth_idx, face samples, per-sample classification, a splatted sparse depth
buffer per camera) with vectorised array operations and per-box loops where the sample grids
differ per face; its fractions are checked against ours. Both run on one core: numba threads 1,
BLAS/OpenMP threads 1. Target (issue 3): under 20 ms per frame.

Run: .venv/bin/python benchmarks/bench_visibility.py [--repeats N] [--image-size WxH ...]
     [--quick] [--json PATH]
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
from record import Record, add_options, quick_defaults  # noqa: E402
from timing import median_ms  # noqa: E402

from gsf_data.counter_rng import stream_key  # noqa: E402
from gsf_data.geometry.se3 import inverse  # noqa: E402
from gsf_data.store.boxes import Boxes  # noqa: E402
from gsf_data.store.lidar_scan import LidarScan  # noqa: E402
from gsf_data.store.sensor_calibration import SensorCalibration  # noqa: E402
from gsf_data.store.visibility import Visibility  # noqa: E402
from gsf_data.visibility.camera_depth import MIN_DEPTH, CameraProjection, DepthGrid  # noqa: E402
from gsf_data.visibility.range_image import MIN_RETURN_RANGE  # noqa: E402
from gsf_data.visibility.visible_fraction import VisibilityConfig, frame_visibility  # noqa: E402

NUM_BOXES = 50
BUDGET_MS = 20.0  # issue 3's target, at the synthetic default image size
DEFAULT_SIZE = "320x180"


# ------------------------------------------------------------------------------ numpy version


def numpy_frame_visibility(
    scan: LidarScan,
    lidar: SensorCalibration,
    cameras: list[SensorCalibration],
    boxes: Boxes,
    config: VisibilityConfig,
) -> Visibility:
    """frame_visibility for ring scans with a beam table, in plain numpy."""
    image = _np_range_image(scan, lidar)
    parts = [_np_lidar(scan, image, lidar.ego_from_sensor, boxes, config)]
    for camera in cameras:
        parts.append(
            _np_camera(
                scan, image, lidar.ego_from_sensor, CameraProjection.of(camera), boxes, config
            )
        )
    n = len(boxes)
    sensors = [lidar.sensor, *(c.sensor for c in cameras)]
    kinds = ["lidar", *("camera" for _ in cameras)]
    return Visibility(
        np.tile(boxes.track_id, len(parts)),
        np.repeat(np.array(sensors, object), n),
        np.repeat(np.array(kinds, object), n),
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
    )


def _np_range_image(scan: LidarScan, lidar: SensorCalibration) -> dict:
    x, y, z = (np.asarray(a, np.float64) for a in (scan.x, scan.y, scan.z))
    width = round(2 * math.pi / lidar.azimuth_step)
    step = 2 * math.pi / width
    beams = np.asarray(lidar.beam_elevations, np.float64)
    ring, column = scan.ring.astype(np.int64), scan.azimuth_idx.astype(np.int64)
    stride = max(1, len(x) // 2048)
    az = np.arctan2(y[::stride], x[::stride])
    best = None
    for sign in (1, -1):
        residual = az - sign * step * (column[::stride] + 0.5)
        origin = float(np.angle(np.mean(np.exp(1j * residual))))
        share = float(np.mean(np.abs(np.angle(np.exp(1j * (residual - origin)))) <= step))
        if best is None or share > best[2]:
            best = (sign, origin, share)
    r = np.sqrt(x * x + y * y + z * z)
    keep = np.flatnonzero(r >= MIN_RETURN_RANGE)
    cell = ring[keep] * width + column[keep]
    order = np.lexsort((r[keep], cell))
    first = np.flatnonzero(np.r_[True, np.diff(cell[order]) != 0])
    winners = keep[order[first]]
    ranges = np.full(len(beams) * width, np.inf, np.float32)
    index = np.full(len(beams) * width, -1, np.int64)
    ranges[cell[order[first]]] = r[winners]
    index[cell[order[first]]] = winners
    mid = 0.5 * (beams[1:] + beams[:-1])
    edges = np.concatenate([[2 * beams[0] - mid[0]], mid, [2 * beams[-1] - mid[-1]]])
    return {
        "range": ranges.reshape(len(beams), width),
        "index": index.reshape(len(beams), width),
        "edges": edges,
        "sign": best[0],
        "origin": best[1],
        "step": step,
        "width": width,
    }


def _np_samples(boxes: Boxes, viewpoint: np.ndarray, config: VisibilityConfig):
    grid = config.grid
    points, weights, owners = [], [], []
    for b in range(len(boxes)):
        c, s = math.cos(boxes.yaw[b]), math.sin(boxes.yaw[b])
        centre = np.array([boxes.x[b], boxes.y[b], boxes.z[b]])
        half = np.array([boxes.length[b], boxes.width[b], boxes.height[b]]) / 2
        d = viewpoint - centre
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
        for axis in range(3):
            for sign in (-1.0, 1.0):
                height = sign * local[axis] - half[axis]
                if height <= 0:
                    continue
                ua, va = (axis + 1) % 3, (axis + 2) % 3
                nu, nv = (
                    min(
                        max(math.ceil(2 * half[a] / grid.spacing), grid.min_per_edge),
                        grid.max_per_edge,
                    )
                    for a in (ua, va)
                )
                du, dv = 2 * half[ua] / nu, 2 * half[va] / nv
                gu, gv = np.meshgrid(
                    -half[ua] + (np.arange(nu) + 0.5) * du,
                    -half[va] + (np.arange(nv) + 0.5) * dv,
                    indexing="ij",
                )
                p = np.empty((nu * nv, 3))
                p[:, axis] = sign * half[axis]
                p[:, ua], p[:, va] = gu.ravel(), gv.ravel()
                d2 = np.sum((local - p) ** 2, axis=1)
                weights.append(du * dv * height / (d2 * np.sqrt(d2)))
                rotated = np.stack(
                    [c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], 1
                )
                points.append(rotated + centre)
                owners.append(np.full(nu * nv, b))
    if not points:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(points), np.concatenate(weights), np.concatenate(owners)


def _np_inside(q: np.ndarray, owner: np.ndarray, boxes: Boxes, margin: np.ndarray) -> np.ndarray:
    d = q - boxes.centres[owner]
    c, s = np.cos(boxes.yaw[owner]), np.sin(boxes.yaw[owner])
    half = boxes.dims[owner] / 2 + margin[:, None]
    return (
        (np.abs(c * d[:, 0] + s * d[:, 1]) <= half[:, 0])
        & (np.abs(-s * d[:, 0] + c * d[:, 1]) <= half[:, 1])
        & (np.abs(d[:, 2]) <= half[:, 2])
    )


def _transform(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ pose[:3, :3].T + pose[:3, 3]


def _scan_ego(scan: LidarScan, ego_from_lidar: np.ndarray, index: np.ndarray) -> np.ndarray:
    xyz = np.stack([scan.x[index], scan.y[index], scan.z[index]], 1).astype(np.float64)
    return _transform(ego_from_lidar, xyz)


def _np_lidar(scan, image, ego_from_lidar, boxes, config):
    points, weight, owner = _np_samples(boxes, ego_from_lidar[:3, 3], config)
    p = _transform(inverse(ego_from_lidar), points)
    r = np.linalg.norm(p, axis=1)
    elevation = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    edges = image["edges"]
    row = np.searchsorted(edges, elevation, side="right") - 1
    inside_rows = (elevation >= edges[0]) & (elevation < edges[-1])
    row = np.clip(row, 0, len(edges) - 2)
    u = image["sign"] * (np.arctan2(p[:, 1], p[:, 0]) - image["origin"]) / image["step"]
    col = np.floor(u).astype(np.int64) % image["width"]
    q = np.where(inside_rows, image["index"][row, col], -1)
    known = q >= 0
    tol = config.tolerance + config.tolerance_per_metre * r
    seen = image["range"][row, col] >= r - tol
    check = known & ~seen
    seen[check] = _np_inside(
        _scan_ego(scan, ego_from_lidar, q[check]), owner[check], boxes, tol[check]
    )
    n = len(boxes)
    hit = np.bincount(owner[known & seen], weight[known & seen], n)
    occluded = np.bincount(owner[known & ~seen], weight[known & ~seen], n)
    count = np.bincount(owner[known], minlength=n).astype(np.int32)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(hit + occluded > 0, hit / (hit + occluded), np.nan)
    return fraction.astype(np.float32), count


def _np_project(pc: np.ndarray, camera: CameraProjection):
    z = pc[:, 2]
    ok = z >= MIN_DEPTH
    zs = np.where(ok, z, 1.0)
    a, b = pc[:, 0] / zs, pc[:, 1] / zs
    r2 = a * a + b * b
    ok &= r2 <= camera.max_radius**2
    k1, k2, p1, p2, k3 = camera.distortion
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ad = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
    bd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    K = camera.K
    # image-area coordinates (OpenCV's plus half a pixel), as gsf_data.visibility.camera_depth
    u = K[0, 0] * ad + K[0, 1] * bd + K[0, 2] + 0.5
    return u, K[1, 1] * bd + K[1, 2] + 0.5, ok, a, b


def _np_camera(scan, image, ego_from_lidar, camera, boxes, config):
    points, weight, owner = _np_samples(boxes, camera.ego_position, config)
    pc = _transform(camera.camera_from_ego, points)
    u, v, ok, _, _ = _np_project(pc, camera)
    in_frame = ok & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    r = np.linalg.norm(pc, axis=1)
    tol = config.tolerance + config.tolerance_per_metre * r

    half_rows = 0.5 * np.diff(image["edges"])
    grid = DepthGrid(
        0.5 * image["step"] * camera.K[0, 0],
        float(np.min(half_rows) * camera.K[1, 1]),
        (0, 0),
    )
    shape = (math.ceil(camera.height / grid.cell_height), math.ceil(camera.width / grid.cell_width))
    blocks = (-(-shape[0] // grid.block), -(-shape[1] // grid.block))
    reach = np.full(blocks, -np.inf)
    br = np.minimum((v[in_frame] / grid.cell_height).astype(np.int64) // grid.block, blocks[0] - 1)
    bc = np.minimum((u[in_frame] / grid.cell_width).astype(np.int64) // grid.block, blocks[1] - 1)
    np.maximum.at(reach, (br, bc), (r - tol)[in_frame])
    padded = np.pad(reach, 1, constant_values=-np.inf)
    reach = np.max(
        [padded[i : i + blocks[0], j : j + blocks[1]] for i in range(3) for j in range(3)], axis=0
    )

    rows_of = np.nonzero(image["index"] >= 0)[0]
    cells = image["index"][image["index"] >= 0]
    xyz = np.stack([scan.x[cells], scan.y[cells], scan.z[cells]], 1).astype(np.float64)
    qc = _transform(camera.camera_from_ego @ ego_from_lidar, xyz)
    qu, qv, qok, qa, qb = _np_project(qc, camera)
    cu, cv = np.floor(qu / grid.cell_width), np.floor(qv / grid.cell_height)
    qok &= (cu >= 0) & (cv >= 0) & (cu < shape[1]) & (cv < shape[0])
    qr = np.linalg.norm(qc, axis=1)
    cu, cv = np.where(qok, cu, 0).astype(np.int64), np.where(qok, cv, 0).astype(np.int64)
    qok &= qr <= reach[cv // grid.block, cu // grid.block]
    hu = 0.5 * image["step"] * camera.K[0, 0] * (1 + qa**2)
    hv = half_rows[rows_of] * camera.K[1, 1] * (1 + qb**2)
    sel = np.flatnonzero(qok)
    c0 = np.maximum(np.floor((qu[sel] - hu[sel]) / grid.cell_width), 0).astype(np.int64)
    r0 = np.maximum(np.floor((qv[sel] - hv[sel]) / grid.cell_height), 0).astype(np.int64)
    c1 = np.minimum(np.floor((qu[sel] + hu[sel]) / grid.cell_width), shape[1] - 1).astype(np.int64)
    r1 = np.minimum(np.floor((qv[sel] + hv[sel]) / grid.cell_height), shape[0] - 1).astype(np.int64)
    nc, nr = c1 - c0 + 1, r1 - r0 + 1
    total = nc * nr
    point = np.repeat(np.arange(len(sel)), total)
    k = np.arange(int(total.sum())) - np.repeat(np.cumsum(total) - total, total)
    flat = (r0[point] + k // nc[point]) * shape[1] + c0[point] + k % nc[point]
    depth = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(depth, flat, qr[sel][point])
    winner = qr[sel][point] == depth[flat]
    depth_index = np.full(shape[0] * shape[1], -1, np.int64)
    depth_index[flat[winner]] = cells[sel][point[winner]]

    row = np.minimum((v / grid.cell_height).astype(np.int64), shape[0] - 1)
    col = np.minimum((u / grid.cell_width).astype(np.int64), shape[1] - 1)
    at = np.where(in_frame, np.clip(row, 0, None) * shape[1] + np.clip(col, 0, None), 0)
    blocked = in_frame & (depth[at] < r - tol)
    check = np.flatnonzero(blocked)
    inside = _np_inside(
        _scan_ego(scan, ego_from_lidar, depth_index[at[check]]), owner[check], boxes, tol[check]
    )
    blocked[check[inside]] = False
    visible = in_frame & ~blocked
    n = len(boxes)
    total_w = np.bincount(owner, weight, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(
            total_w > 0, np.bincount(owner[visible], weight[visible], n) / total_w, np.nan
        )
    return fraction.astype(np.float32), np.bincount(owner, minlength=n).astype(np.int32)


# ------------------------------------------------------------------------------------ driver


def peak_mib(fn: Callable[[], object]) -> float:
    """Peak memory (MiB) allocated during one call, numpy's and numba's alike (both report to
    tracemalloc)."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument(
        "--image-size",
        nargs="+",
        default=[DEFAULT_SIZE, "960x540"],
        help="camera sizes to run (the synthetic default; the paper's half resolution)",
    )
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, repeats=2, image_size=[DEFAULT_SIZE])
    numba.set_num_threads(1)
    with Record(__file__, args) as record:
        if record.require("open3d", "the synthetic frame", "pip install 'gsf[sim]'"):
            bench(args, record)


def synthetic_frame() -> tuple[LidarScan, SensorCalibration, Boxes]:
    """Frame 5 of a panoramic log: its hd64 scan, the LiDAR's calibration, the boxes nearest
    the ego."""
    from gsf_data.sim.lidar import simulate_scan
    from gsf_data.sim.lidar_rig import load_lidar_rig
    from gsf_data.sim.synth_job import SyntheticLog, SynthSpec

    roof = load_lidar_rig("hd64").units[0]
    spec = SynthSpec(logs=1, frames=20, rig="panoramic", seed=0)
    log = SyntheticLog(spec, 0)
    frame_id = 5
    world = log.world(frame_id)
    world_from_ego = log.scene.world_from_ego(log.time(frame_id))
    scan = simulate_scan(
        roof.model, world, world_from_ego @ roof.ego_from_sensor, stream_key(0, "bench"), 0
    )
    boxes = log.boxes(frame_id, {roof.name: scan})
    if len(boxes) < NUM_BOXES:
        raise SystemExit(f"the frame has {len(boxes)} boxes; expected at least {NUM_BOXES}")
    boxes = boxes.select(np.argsort(np.hypot(boxes.x, boxes.y), kind="stable")[:NUM_BOXES])
    lidar = {c.sensor: c for c in log.calibration()}["lidar_top"]
    return scan, lidar, boxes


def bench(args: argparse.Namespace, record: Record) -> None:
    from gsf_data.sim.synth_job import SynthSpec

    scan, lidar, boxes = synthetic_frame()
    config = VisibilityConfig()
    print(
        f"frame: {len(scan)} LiDAR points, {len(boxes)} boxes (nearest, up to "
        f"{np.hypot(boxes.x, boxes.y).max():.0f} m), 7 cameras; numba threads "
        f"{numba.get_num_threads()}"
    )
    print(
        f"{'cameras':<10}{'ours ms':>9}{'numpy ms':>10}{'speed-up':>10}{'max |diff|':>12}"
        f"{'peak MiB':>10}{'numpy MiB':>12}"
    )
    for size in args.image_size:
        width, height = (int(v) for v in size.lower().split("x"))
        cameras = [
            SensorCalibration(
                c.name, "camera", c.ego_from_camera, K=c.K, width=width, height=height,
                distortion_model="none",
            )
            for c in SynthSpec(logs=1, frames=1, rig="panoramic", image_width=width,
                               image_height=height).cameras
        ]  # fmt: skip

        def ours_run(cameras: list[SensorCalibration] = cameras) -> Visibility:
            return frame_visibility(scan, lidar, cameras, boxes, config)

        def numpy_run(cameras: list[SensorCalibration] = cameras) -> Visibility:
            return numpy_frame_visibility(scan, lidar, cameras, boxes, config)

        ours = median_ms(ours_run, args.repeats)
        baseline = median_ms(numpy_run, max(3, args.repeats // 3))
        a, b = ours_run().visible_fraction, numpy_run().visible_fraction
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            raise SystemExit("numpy and numba versions disagree on which fractions are defined")
        diff = float(np.nanmax(np.abs(a - b))) if np.isfinite(a).any() else 0.0
        peak = peak_mib(ours_run)
        print(
            f"{size:<10}{ours:>9.2f}{baseline:>10.1f}{baseline / ours:>9.1f}x{diff:>12.4f}"
            f"{peak:>10.1f}{peak_mib(numpy_run):>12.1f}"
        )
        what = f"{len(boxes)} boxes, 7 cameras {size}, one core"
        record.add(what, ours, "ms", "plain numpy", baseline, "numpy / ours", peak_mib=peak)
        if size == DEFAULT_SIZE:
            record.add(what, ours, "ms", "budget", BUDGET_MS, "ours / budget", "< 1")
    print(
        f"target: < {BUDGET_MS:.0f} ms per frame on one core (ours) at {DEFAULT_SIZE}; peak: "
        "memory allocated during one call"
    )


if __name__ == "__main__":
    main()
