"""Hard voxelization speed: gsf_model's numba Voxelizer vs the numpy reference of the tests,
torch (unique + scatter) and spconv's CPU PointToVoxel, on one HD LiDAR scan.

Two lattices: the paper's pillars ([0.32, 0.32, 14] m) and [0.4, 0.4, 1.0] m 3D voxels, both on
x, y in [-51.2, 51.2] m, z in [-2, 12] m (ego frame). Prints ms per scan, Mpoints/s, the ratio
to spconv (the established baseline) and to two memory-bound floors, with one and two
threads, and checks that every implementation gives exactly the voxels, points per voxel and
features of the reference. The floors are kernels that only move memory: "copy" reads the
points and writes them once (N x F floats, the bytes any voxelizer must read and at most
write as features); "output" reads the points and writes a buffer the size of the hard
voxelization's output (V x P x F floats, padding included, V the voxels made).

    .venv/bin/python benchmarks/bench_voxelize.py [--data DATASET] [--repeats 50] [--quick]
        [--json PATH]

spconv is a benchmark-only dependency (`pip install spconv`); without it that row is skipped.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from model_fixtures import voxelize_reference
from record import Record, add_options, quick_defaults

from gsf_data.geometry.se3 import transform_points
from gsf_data.store.dataset import Dataset
from gsf_model.encoders.voxelize import Voxelizer
from gsf_model.primitives.space import CartesianSpace

LATTICES = {
    # name: (resolution, max points per voxel, max voxels)
    "pillars": ((0.32, 0.32, 14.0), 32, 30000),
    "3d": ((0.4, 0.4, 1.0), 8, 60000),
}
RANGE_MIN, RANGE_MAX = (-51.2, -51.2, -2.0), (51.2, 51.2, 12.0)
COPY_FLOOR = "floor: copy points (N x F)"
OUTPUT_FLOOR = "floor: points -> V x P x F buffer"
ROWS = "gsf numba Voxelizer, (N, 4) rows"
OURS = "gsf numba Voxelizer, (4, N) columns"  # the layout of a LidarScan: the pipeline's path
SPCONV = "spconv PointToVoxel"
# spconv time / ours at one thread, and ours / the output-buffer floor (issue 23)
TARGETS = {"pillars": ">= 3.5", "3d": ">= 3"}
FLOOR_TARGET = "<= 2"


def load_scans(data: str | None) -> list[np.ndarray]:
    """Two (N, 4) float32 scans, x, y, z (ego frame) and intensity: frames 0 and 1 of `data`
    (or of a freshly synthesized two-frame dataset)."""
    if data is None:
        from gsf_data.sim.synth_job import SynthSpec, synthesize

        data = str(Path(tempfile.mkdtemp(prefix="bench_voxelize_")) / "synth")
        synthesize(data, SynthSpec(logs=1, frames=2, rig="none", seed=0), workers=1)
    ds = Dataset.open(data)
    name = ds.lidar_sensors[0]
    scans = []
    for index in (0, 1):
        frame = ds.frame(index, components=[f"lidar/{name}"])
        scan = frame.lidar[name]
        xyz = np.stack([scan.x, scan.y, scan.z], axis=1)
        points = np.empty((len(xyz), 4), np.float32)
        points[:, :3] = transform_points(frame.calibration[name].ego_from_sensor, xyz)
        points[:, 3] = scan.intensity
        scans.append(points)
    return scans


def voxelize_torch(
    points: torch.Tensor, space: CartesianSpace, max_points: int, max_voxels: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The same contract in plain torch ops: unique cells, first-appearance order, scatter."""
    nz, nx, ny = space.shape
    lo = torch.tensor(space.range_min, dtype=torch.float32)
    res = torch.tensor(space.resolution, dtype=torch.float32)
    scaled = (points[:, :3] - lo) / res
    inside = ((scaled >= 0) & (scaled < torch.tensor([nx, ny, nz]))).all(1)
    member = torch.nonzero(inside)[:, 0]
    cell = scaled[member].floor().long()
    linear = (cell[:, 2] * nx + cell[:, 0]) * ny + cell[:, 1]
    unique, inverse = torch.unique(linear, return_inverse=True)
    first = torch.full((len(unique),), len(points), dtype=torch.long)
    first = first.scatter_reduce(0, inverse, member, reduce="amin")
    order = torch.argsort(first)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(len(order))
    voxel = rank[inverse]
    num = min(len(unique), max_voxels)
    sorted_voxel, by_voxel = torch.sort(voxel, stable=True)
    counts = torch.bincount(voxel, minlength=len(unique))
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.empty_like(voxel)
    slot[by_voxel] = torch.arange(len(voxel)) - starts[sorted_voxel]
    keep = (slot < max_points) & (voxel < max_voxels)
    features = torch.zeros(num, max_points, points.shape[1])
    features[voxel[keep], slot[keep]] = points[member[keep]]
    lin = unique[order[:num]]
    coordinates = torch.stack([lin // (nx * ny), (lin // ny) % nx, lin % ny], 1).int()
    return features, coordinates, counts[:num].clamp(max=max_points).int()


@numba.njit(cache=True, nogil=True)
def _floor_kernel(points: np.ndarray, out: np.ndarray) -> None:
    """Copy the (N, F) points into the (R, F) buffer `out` (again from its start when R < N)
    and zero the rows past N: reads every point and writes max(N, R) rows, no more, in
    contiguous loops that run at memory speed."""
    src, dst = points.ravel(), out.ravel()
    n, m = src.size, dst.size
    for start in range(0, n, m):
        stop = min(n, start + m)
        for j in range(stop - start):
            dst[j] = src[start + j]
    for j in range(n, m):
        dst[j] = 0.0


def timed(
    fn: Callable[[np.ndarray, torch.Tensor], object], scans: list[np.ndarray], repeats: int
) -> float:
    """Median milliseconds per scan over `repeats` rounds (after a warm-up round) of calling
    fn on each scan in turn, so reused buffers always hold another scan's voxels."""
    tensors = [torch.from_numpy(s) for s in scans]
    for s, t in zip(scans, tensors, strict=True):
        fn(s, t)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for s, t in zip(scans, tensors, strict=True):
            fn(s, t)
        times.append((time.perf_counter() - start) / len(scans))
    return float(np.median(times) * 1e3)


def peak_mb(fn: Callable[[], object]) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="dataset whose first frame is the scan")
    parser.add_argument("--repeats", type=int, default=50)
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, repeats=3)
    with Record(__file__, args) as record:
        if args.data is not None or record.require(
            "open3d", "the synthetic scans (no --data)", "pip install 'gsf[sim]'"
        ):
            bench(args.data, args.repeats, record)


def bench(data: str | None, repeats: int, record: Record) -> None:
    scans = load_scans(data)
    print(
        f"scans: {[len(s) for s in scans]} points (ego frame), timed alternately; range x, y "
        "[-51.2, 51.2] m, z [-2, 12] m"
    )
    try:
        from spconv.pytorch.utils import PointToVoxel
    except ImportError:
        PointToVoxel = None
        print("spconv: not installed (pip install spconv); its rows are skipped")
        record.skip("every comparison with spconv", "spconv is not installed (pip install spconv)")
    for lattice, (resolution, max_points, max_voxels) in LATTICES.items():
        space = CartesianSpace(RANGE_MIN, RANGE_MAX, resolution)
        rows, memory, same = bench_lattice(
            scans, lattice, space, max_points, max_voxels, repeats, PointToVoxel
        )
        print_lattice(scans, rows, memory, same)
        add_figures(record, scans, lattice, resolution, rows, memory)


def add_figures(
    record: Record,
    scans: list[np.ndarray],
    lattice: str,
    resolution: tuple[float, float, float],
    rows: list[tuple[int, dict[str, float]]],
    memory: dict[str, float],
) -> None:
    """Ours (the columns path the pipeline takes) at one thread against spconv, with the
    target docs/results.md states, and against the output-buffer floor."""
    results = dict(rows)[1]
    n = float(np.mean([len(s) for s in scans]))
    what = f"{lattice} {list(resolution)} m, {n / 1e3:.0f}k points, 1 thread"
    ms = results[OURS]
    if SPCONV in results:
        target = TARGETS[lattice]
        baseline = f"spconv {_spconv_version()} PointToVoxel"
        record.add(what, ms, "ms", baseline, results[SPCONV], "spconv / ours", target, memory[OURS])
    record.add(
        what,
        ms,
        "ms",
        OUTPUT_FLOOR,
        results[OUTPUT_FLOOR],
        "ours / floor",
        FLOOR_TARGET,
        memory[OURS],
    )


def _spconv_version() -> str:
    """spconv's version (its wheels are named spconv, spconv-cu118, ...: ask the module)."""
    import spconv

    return str(getattr(spconv, "__version__", "?"))


def bench_lattice(
    scans: list[np.ndarray],
    lattice: str,
    space: CartesianSpace,
    max_points: int,
    max_voxels: int,
    repeats: int,
    point_to_voxel: type | None,
) -> tuple[list[tuple[int, dict[str, float]]], dict[str, float], dict[str, str]]:
    """ms per scan of every implementation at 1 and 2 threads; peak MB; equality verdicts."""
    points = scans[0]
    resolution = space.resolution
    reference = voxelize_reference(
        points, space.range_min, space.resolution, space.shape, max_points, max_voxels
    )
    v = len(reference["coordinates"])
    print(
        f"\n{lattice}: voxel {list(resolution)} m, lattice (Z, X, Y) {space.shape}, "
        f"caps {max_points} points x {max_voxels} voxels -> {v} voxels, "
        f"{int(reference['points_per_voxel'].sum())} points kept"
    )
    voxelizer = Voxelizer(space, max_points, max_voxels)
    spconv_gen = None
    if point_to_voxel is not None:
        spconv_gen = point_to_voxel(
            vsize_xyz=list(resolution),
            coors_range_xyz=[*RANGE_MIN, *RANGE_MAX],
            num_point_features=4,
            max_num_voxels=max_voxels,
            max_num_points_per_voxel=max_points,
        )
    copy_out = np.empty((min(len(x) for x in scans), 4), np.float32)
    # as many rows as the output (V x P slots) of the scan that makes more voxels
    refs = [
        voxelize_reference(s, space.range_min, space.resolution, space.shape, 1, max_voxels)
        for s in scans
    ]
    made = max(len(r["coordinates"]) for r in refs)
    output_out = np.empty((made * max_points, 4), np.float32)
    # the layout a LidarScan has (and LidarVoxelInput builds); the transpose is not timed
    columns = [np.ascontiguousarray(x.T) for x in scans]
    rows = []
    for threads in (1, 2):
        numba.set_num_threads(threads)
        torch.set_num_threads(threads)
        results: dict[str, float] = {}
        results[COPY_FLOOR] = timed(lambda p, _: _floor_kernel(p, copy_out), scans, repeats)
        results[OUTPUT_FLOOR] = timed(lambda p, _: _floor_kernel(p, output_out), scans, repeats)
        results[ROWS] = timed(lambda p, _: voxelizer(p, copy=False), scans, repeats)
        results[OURS] = timed(
            lambda c, _: voxelizer.voxelize_columns(c, copy=False), columns, repeats
        )
        results["numpy reference"] = timed(
            lambda p, _: voxelize_reference(
                p, space.range_min, space.resolution, space.shape, max_points, max_voxels
            ),
            scans,
            max(2, repeats // 25),
        )
        results["torch unique + scatter"] = timed(
            lambda _, t: voxelize_torch(t, space, max_points, max_voxels),
            scans,
            max(3, repeats // 5),
        )
        if spconv_gen is not None:
            results[SPCONV] = timed(lambda _, t: spconv_gen(t), scans, repeats)
        rows.append((threads, results))
    same = equality(voxelizer, points, columns[0], space, max_points, max_voxels, spconv_gen)
    memory = {
        ROWS: peak_mb(lambda: voxelizer(points)),
        OURS: peak_mb(lambda: voxelizer.voxelize_columns(columns[0])),
        "numpy reference": peak_mb(
            lambda: voxelize_reference(
                points, space.range_min, space.resolution, space.shape, max_points, max_voxels
            )
        ),
    }
    return rows, memory, same


def equality(
    voxelizer: Voxelizer,
    points: np.ndarray,
    columns: np.ndarray,
    space: CartesianSpace,
    max_points: int,
    max_voxels: int,
    spconv_gen: Callable[[torch.Tensor], tuple[torch.Tensor, ...]] | None,
) -> dict[str, str]:
    """Each implementation's verdict against the numpy reference on the first scan."""
    reference = voxelize_reference(
        points, space.range_min, space.resolution, space.shape, max_points, max_voxels
    )
    torch_points = torch.from_numpy(points)
    rows_out = voxelizer(points)
    columns_out = voxelizer.voxelize_columns(columns)
    got_torch = voxelize_torch(torch_points, space, max_points, max_voxels)
    f, c, k = (t.numpy() for t in got_torch)
    same = {
        ROWS: _same(
            rows_out.features,
            rows_out.coordinates,
            rows_out.points_per_voxel,
            reference,
            ordered=True,
        ),
        OURS: _same(
            columns_out.features,
            columns_out.coordinates,
            columns_out.points_per_voxel,
            reference,
            ordered=True,
        ),
        "torch unique + scatter": _same(f, c, k, reference, ordered=True),
    }
    if spconv_gen is not None:
        f, c, k = (t.numpy() for t in spconv_gen(torch_points))
        same[SPCONV] = _same(f, c[:, [0, 2, 1]], k, reference, ordered=False)
    return same


def print_lattice(
    scans: list[np.ndarray],
    rows: list[tuple[int, dict[str, float]]],
    memory: dict[str, float],
    same: dict[str, str],
) -> None:
    n = float(np.mean([len(s) for s in scans]))
    spconv_ms = {t: r.get(SPCONV) for t, r in rows}
    print(
        f"{'method':36s} {'thr':>3s} {'ms':>8s} {'Mpts/s':>8s} {'vs spconv':>10s} "
        f"{'x copy':>7s} {'x output':>8s} {'peak MB':>8s}  same as reference"
    )
    for threads, results in rows:
        for name, ms in results.items():
            spconv = spconv_ms[threads]
            ratio = f"{spconv / ms:9.2f}x" if spconv else "      n/a"
            mem = f"{memory[name]:8.1f}" if name in memory else "       -"
            print(
                f"{name:36s} {threads:3d} {ms:8.3f} {n / ms / 1e3:8.1f} {ratio:>10s} "
                f"{ms / results[COPY_FLOOR]:7.1f} {ms / results[OUTPUT_FLOOR]:8.1f} {mem}  "
                f"{same.get(name, '')}"
            )


def _same(
    features: np.ndarray,
    coordinates: np.ndarray,
    counts: np.ndarray,
    reference: dict[str, np.ndarray],
    ordered: bool,
) -> str:
    """ "yes" when voxels, points per voxel and features equal the reference's (in the same
    voxel order, or matched by coordinate when `ordered` is False)."""
    want_f, want_c, want_k = (reference[k] for k in ("features", "coordinates", "points_per_voxel"))
    if not ordered:

        def by_cell(c: np.ndarray) -> np.ndarray:
            return np.lexsort(c.T[::-1])

        a, b = by_cell(coordinates), by_cell(want_c)
        features, coordinates, counts = features[a], coordinates[a], counts[a]
        want_f, want_c, want_k = want_f[b], want_c[b], want_k[b]
    if coordinates.shape != want_c.shape:
        return f"NO: {len(coordinates)} voxels vs {len(want_c)}"
    bad = int(
        np.sum(
            np.any(coordinates != want_c, axis=1)
            | (counts != want_k)
            | np.any(features != want_f, axis=(1, 2))
        )
    )
    return "yes" if bad == 0 else f"NO: {bad} voxels differ"


if __name__ == "__main__":
    main()
