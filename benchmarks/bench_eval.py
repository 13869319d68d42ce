"""Evaluation speed: `gsf-eval report` end to end at the paper's test-set scale vs shapely.

Generates (seeded) 9,000 frames of ~17 ground-truth cars each, about 8% of them ignored, and
~17 detections per frame (noisy copies of most cars, growing noise and misses with range,
duplicates and false positives, scores on a 1e-3 grid so ties occur) as a gsf dataset and a
run directory. Times the whole `report` (read both, match, AP overall and in every 5 m ring,
depth error, metrics.json, report.md, both plots), then ours against a baseline computing the
same definitions with shapely polygons (vectorised intersections of candidate pairs, greedy
matching and AP in plain Python/numpy; eval_baseline.py), on the same loaded arrays, and checks
they agree.
Also times `report --gt boxes.parquet`, the same ground truth as one bare Parquet file: the
dataset's boxes sit in row groups of 4 frames (cheap single-frame reads), so reading the
whole component pays a per-row-group cost that the bare file does not. The comparison with
the baseline runs without bootstrap intervals (the baseline has none); `report --bootstrap N`
(gsf-eval's default, 1,000) is timed on its own line.
Targets (docs/results.md): the report under 1.5 s, the evaluation >= 10x the baseline.
Run: .venv/bin/python benchmarks/bench_eval.py [--frames N] [--repeats N] [--workdir DIR]
     [--bootstrap N] [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from eval_baseline import baseline_evaluate
from record import Record, add_options, quick_defaults

from gsf_data.store.finalize import finalize
from gsf_data.store.schema import BOXES
from gsf_data.store.shard import shard_name, write_shard
from gsf_data.store.tables import frames_table
from gsf_eval.evaluate import evaluate
from gsf_eval.ground_truth import GroundTruth, load_ground_truth
from gsf_eval.metrics import Evaluation
from gsf_eval.predictions import Predictions, load_predictions
from gsf_eval.protocols.nuscenes import evaluate_nuscenes
from gsf_eval.protocols.waymo import evaluate_waymo
from gsf_eval.report import report_run, write_report
from gsf_eval.settings import EvalSettings

FRAMES_PER_LOG = 100
LOGS_PER_SHARD = 10
HALF_RANGE = 51.2  # metres, the paper's LiDAR encoder range in x and y


# ------------------------------------------------------------------------------------ data


def make_test_set(root: Path, frames: int, seed: int) -> Path:
    """Write DATASET and RUN_DIR under `root`; return the run directory."""
    rng = np.random.default_rng(seed)
    dataset = root / "dataset"
    run_dir = root / "run"
    run_dir.mkdir(parents=True, exist_ok=True)
    num_logs = -(-frames // FRAMES_PER_LOG)
    log_of_frame = np.arange(frames) // FRAMES_PER_LOG
    frame_id = np.arange(frames) % FRAMES_PER_LOG
    log_names = np.array([f"log-{i:04d}" for i in range(num_logs)], dtype=object)

    count = rng.poisson(17, frames)
    frame = np.repeat(np.arange(frames), count)
    n = len(frame)
    gt = {
        "x": rng.uniform(-HALF_RANGE, HALF_RANGE, n),
        "y": rng.uniform(-HALF_RANGE, HALF_RANGE, n),
        "z": rng.normal(0.8, 0.1, n),
        "length": rng.normal(4.6, 0.25, n),
        "width": rng.normal(1.9, 0.08, n),
        "height": rng.normal(1.6, 0.1, n),
        "yaw": rng.uniform(-np.pi, np.pi, n),
    }
    valid = rng.random(n) >= 0.08
    distance = np.hypot(gt["x"], gt["y"])
    # LiDAR points in each box, thinning with range: what the benchmark protocols filter and
    # grade by (a stream of its own, so the other draws stay as they were)
    points = np.random.default_rng(seed + 1).poisson(3000.0 / np.maximum(distance, 2.0) ** 1.5)

    detected = rng.random(n) < 0.97 - 0.004 * distance
    duplicate = detected & (rng.random(n) < 0.03)
    source = np.concatenate([np.flatnonzero(detected), np.flatnonzero(duplicate)])
    sigma = 0.05 + 0.006 * distance[source]
    det = {
        "x": gt["x"][source] + rng.normal(0, 1, len(source)) * sigma,
        "y": gt["y"][source] + rng.normal(0, 1, len(source)) * sigma,
        "z": gt["z"][source] + rng.normal(0, 0.1, len(source)),
        "length": gt["length"][source] * (1 + rng.normal(0, 0.04, len(source))),
        "width": gt["width"][source] * (1 + rng.normal(0, 0.04, len(source))),
        "height": gt["height"][source],
        "yaw": gt["yaw"][source] + rng.normal(0, 0.05, len(source)),
    }
    score = np.clip(0.95 - 0.006 * distance[source] + rng.normal(0, 0.08, len(source)), 0, 1)
    score[len(np.flatnonzero(detected)) :] *= 0.6  # duplicates score lower
    det_frame = frame[source]
    false_count = rng.poisson(2.8, frames)
    false_frame = np.repeat(np.arange(frames), false_count)
    m = len(false_frame)
    false = {
        "x": rng.uniform(-HALF_RANGE, HALF_RANGE, m),
        "y": rng.uniform(-HALF_RANGE, HALF_RANGE, m),
        "z": rng.normal(0.8, 0.1, m),
        "length": rng.normal(4.6, 0.3, m),
        "width": rng.normal(1.9, 0.1, m),
        "height": rng.normal(1.6, 0.1, m),
        "yaw": rng.uniform(-np.pi, np.pi, m),
    }
    det = {k: np.concatenate([det[k], false[k]]) for k in det}
    det["yaw"] = (det["yaw"] + np.pi) % (2 * np.pi) - np.pi
    score = np.round(np.concatenate([score, rng.beta(2, 5, m)]), 3)
    det_frame = np.concatenate([det_frame, false_frame])

    predictions = pa.table(
        {
            "log_id": pa.array(log_names[log_of_frame[det_frame]], pa.string()),
            "frame_id": pa.array(frame_id[det_frame]),
            "category": pa.array(np.full(len(det_frame), "car", dtype=object), pa.string()),
            **{k: pa.array(v) for k, v in det.items()},
            "score": pa.array(score),
        }
    )
    pq.write_table(predictions, run_dir / "predictions.parquet", compression="zstd")
    (run_dir / "run.json").write_text(
        json.dumps({"name": "bench", "dataset": str(dataset), "split": "val"}) + "\n"
    )

    shards = write_ground_truth(
        dataset, log_names, log_of_frame, frame_id, frame, gt, points, valid
    )
    finalize(dataset, shards, sensors={}, provenance={"command": "bench_eval", "seed": seed})
    # the same ground truth as one bare boxes Parquet in large row groups (`--gt` input)
    boxes = pq.read_table(dataset / "boxes")
    pq.write_table(boxes, root / "boxes.parquet", compression="zstd", row_group_size=1 << 20)
    return run_dir


def write_ground_truth(
    dataset: Path,
    log_names: np.ndarray,
    log_of_frame: np.ndarray,
    frame_id: np.ndarray,
    frame: np.ndarray,
    gt: dict[str, np.ndarray],
    points: np.ndarray,
    valid: np.ndarray,
) -> list[str]:
    """The dataset's shards of frames and boxes; their names."""
    num_logs = len(log_names)
    # one shard of LOGS_PER_SHARD logs, frames then boxes grouped by frame
    shards = []
    for s, first_log in enumerate(range(0, num_logs, LOGS_PER_SHARD)):
        logs = range(first_log, min(first_log + LOGS_PER_SHARD, num_logs))
        in_shard = np.isin(log_of_frame, list(logs))
        frame_tables = [
            frames_table(
                str(log_names[log]),
                frame_id[log_of_frame == log],
                1_000_000 * np.arange(int((log_of_frame == log).sum())),
                "val",
                np.tile(np.eye(4), (int((log_of_frame == log).sum()), 1, 1)),
            )
            for log in logs
        ]
        rows = np.flatnonzero(in_shard[frame])
        k = len(rows)
        sensor_map = pa.MapArray.from_arrays(
            pa.array(np.zeros(k + 1, dtype=np.int32)),
            pa.array([], pa.string()),
            pa.array([], pa.int32()),
        )
        boxes = pa.Table.from_arrays(
            [
                pa.array(log_names[log_of_frame[frame[rows]]], pa.string()),
                pa.array(frame_id[frame[rows]]),
                pa.array([f"t{i}" for i in rows], pa.string()),
                pa.array(np.full(k, "car", dtype=object), pa.string()),
                *(pa.array(gt[name][rows]) for name in gt),
                pa.array(points[rows].astype(np.int32)),
                sensor_map.cast(BOXES.field("num_lidar_points_by_sensor").type),
                pa.nulls(k, pa.float32()),
                pa.array(valid[rows]),
            ],
            schema=BOXES,
        )
        name = shard_name(s)
        write_shard(dataset, name, {"frames": pa.concat_tables(frame_tables), "boxes": boxes})
        shards.append(name)
    return shards


# ------------------------------------------------------------------------------- measuring


def timed(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """(median seconds, peak traced MiB of one call, last result)."""
    result = None
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return float(np.median(times)), peak / 2**20, result


def bench_protocols(
    dataset: Path, run_dir: Path, root: Path, repeats: int, devkit_frames: int
) -> tuple[list[str], tuple[float, float] | None]:
    """Each benchmark protocol on its own, and the nuScenes one against nuscenes-devkit's
    accumulate on the boxes of the first `devkit_frames` frames (in its own environment):
    the lines to print, and (gsf s, devkit s) of that metric where the devkit is present."""
    gt = load_ground_truth(dataset, "val", with_camera_columns=False, with_protocol_columns=True)
    pred = load_predictions(run_dir / "predictions.parquet", gt.frames, gt.source)
    nus_s, _, _ = timed(lambda: evaluate_nuscenes(gt, pred), repeats)
    way_s, _, _ = timed(lambda: evaluate_waymo(gt, pred), repeats)
    lines = [
        f"{'  nuScenes protocol (evaluate only)':<46}{nus_s:>9.3f}",
        f"{'  Waymo protocol, 3D IoU (evaluate only)':<46}{way_s:>9.3f}",
    ]
    gt_rows = np.flatnonzero(gt.boxes.frame < devkit_frames)
    pred_rows = np.flatnonzero(pred.boxes.frame < devkit_frames)
    assert gt.num_points is not None
    few_gt = dataclasses.replace(
        gt,
        boxes=gt.boxes.take(gt_rows),
        valid=gt.valid[gt_rows],
        num_points=gt.num_points[gt_rows],
        track_id=None,
    )
    few = Predictions(pred.boxes.take(pred_rows), pred.score[pred_rows], pred.source)
    ours_s, _, ours = timed(lambda: evaluate_nuscenes(few_gt, few), repeats)
    python = Path(__file__).resolve().parents[1] / ".venv-nuscenes" / "bin" / "python"
    if not python.is_file():
        return [
            *lines,
            f"nuscenes-devkit comparison skipped: no {python} (scripts/nuscenes_env.sh)",
        ], None
    arrays: dict[str, np.ndarray] = {"gt_points": few_gt.num_points, "pred_score": few.score}
    for side, boxes in (("gt", few_gt.boxes), ("pred", few.boxes)):
        for name in ("frame", "x", "y", "z", "length", "width", "height", "yaw"):
            arrays[f"{side}_{name}"] = np.asarray(getattr(boxes, name))
    np.savez(root / "devkit_boxes.npz", **arrays)
    script = Path(__file__).with_name("devkit_accumulate.py")
    done = subprocess.run(
        [str(python), str(script), str(root / "devkit_boxes.npz")],
        capture_output=True,
        text=True,
        check=True,
    )
    devkit = json.loads(done.stdout)
    car = next(c for c in ours.per_class if c.name == "car")
    agree = all(
        abs(car.ap_by_threshold[float(t)] - v) < 1e-6 for t, v in devkit["ap"].items()
    ) and all(abs((car.tp_errors[m] or 0.0) - v) < 1e-6 for m, v in devkit["errors"].items())
    return [
        *lines,
        f"nuScenes car metric on {devkit_frames} frames ({len(few_gt)} boxes, {len(few)} "
        "detections):",
        f"{'  gsf evaluate_nuscenes':<46}{ours_s:>9.3f}",
        f"{'  nuscenes-devkit accumulate x4 + calc_ap/tp':<46}{devkit['metric_s']:>9.3f}",
        f"{'  (devkit building its EvalBoxes)':<46}{devkit['build_s']:>9.3f}",
        f"ratio devkit / gsf, the metric itself: {devkit['metric_s'] / ours_s:.0f}x; figures "
        f"agree with the devkit's (1e-6): {agree}",
    ], (ours_s, devkit["metric_s"])


@dataclasses.dataclass
class Measured:
    """Median seconds (and peak MiB) of every step timed, with what they computed."""

    report: tuple[float, float]
    bootstrap_s: float
    bare_s: float
    gt_s: float
    pred_s: float
    ours: tuple[float, float]
    write_s: float
    base: tuple[float, float]
    every: tuple[float, float]
    gt: GroundTruth
    pred: Predictions
    result: Evaluation
    baseline: dict[str, Any]
    protocol_lines: list[str]
    devkit: tuple[float, float] | None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=9000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, help="Keep the generated set here (reused).")
    parser.add_argument(
        "--bootstrap", type=int, default=1000, help="Resamples of the timed interval run."
    )
    parser.add_argument(
        "--devkit-frames",
        type=int,
        default=1000,
        help="Frames given to nuscenes-devkit's accumulate (pure Python: minutes at 9,000).",
    )
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, frames=200, repeats=1, bootstrap=20, devkit_frames=50)
    with Record(__file__, args) as record, tempfile.TemporaryDirectory() as tmp:
        measured = measure(args.workdir or Path(tmp), args)
        agree = report(args, measured, record)
        if not agree:
            raise SystemExit("ours and the baseline disagree")


def measure(root: Path, args: argparse.Namespace) -> Measured:
    run_dir = root / "run"
    if not (run_dir / "run.json").exists():
        start = time.perf_counter()
        make_test_set(root, args.frames, args.seed)
        print(f"generated {args.frames} frames in {time.perf_counter() - start:.1f} s")
    # the baseline computes no intervals: compare like with like, and time the bootstrap
    # (on by default in gsf-eval) separately
    settings = EvalSettings(bootstrap=0)
    with_intervals = EvalSettings(bootstrap=args.bootstrap)
    report_run(run_dir, with_intervals)  # warm-up: numba loads (or compiles) its kernels

    report_s, report_mib, _ = timed(lambda: report_run(run_dir, settings), args.repeats)
    bootstrap_s, _, _ = timed(lambda: report_run(run_dir, with_intervals), args.repeats)
    bare = root / "boxes.parquet"
    bare_s, _, _ = timed(
        lambda: report_run(run_dir, settings, gt=bare, out=root / "eval_bare"), args.repeats
    )
    dataset = root / "dataset"
    gt_s, _, gt = timed(
        lambda: load_ground_truth(dataset, "val", with_camera_columns=False), args.repeats
    )
    pred_s, _, pred = timed(
        lambda: load_predictions(run_dir / "predictions.parquet", gt.frames, gt.source),
        args.repeats,
    )
    ours_s, ours_mib, ours = timed(lambda: evaluate(gt, pred, settings), args.repeats)
    write_s, _, _ = timed(lambda: write_report(ours, root / "eval", title="bench"), args.repeats)
    base_s, base_mib, base = timed(
        lambda: baseline_evaluate(gt, pred, settings.iou_threshold, settings.bucket_width), 1
    )
    every = EvalSettings(bootstrap=0, protocols=("gsf", "nuscenes", "waymo"))
    report_run(run_dir, every, out=root / "eval_all")  # warm-up of the protocols' kernels
    all_s, all_mib, _ = timed(
        lambda: report_run(run_dir, every, out=root / "eval_all"), args.repeats
    )
    lines, devkit = bench_protocols(dataset, run_dir, root, args.repeats, args.devkit_frames)
    return Measured(
        (report_s, report_mib), bootstrap_s, bare_s, gt_s, pred_s, (ours_s, ours_mib),
        write_s, (base_s, base_mib), (all_s, all_mib), gt, pred, ours, base, lines, devkit,
    )  # fmt: skip


def report(args: argparse.Namespace, m: Measured, record: Record) -> bool:
    """Print the figures and record them; whether ours and the baseline agree."""
    head, base = m.result.headline, m.baseline
    (report_s, report_mib), (ours_s, ours_mib), (base_s, base_mib) = m.report, m.ours, m.base
    rings = [r.ap for r in head.ap_by_distance]
    agree = (
        abs(head.ap - base["ap"]) < 1e-9
        and abs(head.mean_depth_error_m - base["mean_depth_error_m"]) < 1e-9
        and len(rings) == len(base["ap_by_distance"])
        and all(
            (a is None and b is None) or (a is not None and b is not None and abs(a - b) < 1e-9)
            for a, b in zip(rings, base["ap_by_distance"], strict=True)
        )
    )
    print(
        f"{len(m.gt.frames)} frames, {head.num_gt + head.num_gt_ignored} ground-truth cars "
        f"({head.num_gt_ignored} ignored), {len(m.pred)} detections; AP {100 * head.ap:.2f}%, "
        f"mean depth error {100 * head.mean_depth_error_m:.1f} cm, {len(rings)} rings"
    )
    print(f"{'step (median of ' + str(args.repeats) + ')':<46}{'seconds':>9}{'peak MiB':>10}")
    print(f"{'report end to end (ours, --bootstrap 0)':<46}{report_s:>9.3f}{report_mib:>10.1f}")
    print(f"{f'report end to end, --bootstrap {args.bootstrap}':<46}{m.bootstrap_s:>9.3f}")
    print(f"{'  load ground truth (dataset reader)':<46}{m.gt_s:>9.3f}")
    print(f"{'  load predictions':<46}{m.pred_s:>9.3f}")
    print(f"{'  evaluate: match, AP, all rings, depth':<46}{ours_s:>9.3f}{ours_mib:>10.1f}")
    print(f"{'  write metrics.json, matches, report.md, plots':<46}{m.write_s:>9.3f}")
    print(f"{'report end to end, --gt boxes.parquet':<46}{m.bare_s:>9.3f}")
    print(f"{'evaluate, shapely baseline (same arrays)':<46}{base_s:>9.3f}{base_mib:>10.1f}")
    print(f"ratio baseline / ours, evaluate: {base_s / ours_s:.1f}x")
    end_to_end = (base_s + report_s - ours_s) / report_s
    print(f"ratio baseline / ours, report end to end (same reading and plots): {end_to_end:.1f}x")
    print(f"results agree with the baseline (AP, every ring, depth error, 1e-9): {agree}")
    all_s, all_mib = m.every
    print(f"{'report end to end, --protocol nuscenes waymo':<46}{all_s:>9.3f}{all_mib:>10.1f}")
    print(f"ratio all three protocols / gsf alone, report end to end: {all_s / report_s:.2f}x")
    for line in m.protocol_lines:
        print(line)
    print(f"process peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    print(f"Arrow memory pool peak: {pa.default_memory_pool().max_memory() / 2**20:.0f} MiB")
    print("(peak MiB: tracemalloc, numpy and Python allocations of one call)")

    scale = f"{len(m.gt.frames):,} frames, {head.num_gt + head.num_gt_ignored:,} cars"
    shapely_name = "shapely evaluator (same arrays)"
    record.add(
        f"report end to end, {scale}, --bootstrap 0", report_s, "s", "budget", 1.5,
        "ours / budget", "< 1", report_mib,
    )  # fmt: skip
    record.add(
        f"evaluate: match, AP, all rings, depth, {scale}", ours_s, "s", shapely_name, base_s,
        "shapely / ours", ">= 10", ours_mib,
    )  # fmt: skip
    record.add(
        f"report end to end, {scale}, --bootstrap 0", report_s, "s",
        "shapely evaluator with our reading and plots", base_s + report_s - ours_s,
        "shapely / ours", peak_mib=report_mib,
    )  # fmt: skip
    record.add(
        f"report end to end, {scale}, --bootstrap {args.bootstrap}", m.bootstrap_s, "s",
        "the same report, --bootstrap 0", report_s, "ours / no intervals",
    )  # fmt: skip
    if m.devkit is None:
        record.skip("nuscenes-devkit comparison", "no .venv-nuscenes (scripts/nuscenes_env.sh)")
    else:
        gsf_s, devkit_s = m.devkit
        what = f"nuScenes car metric, first {args.devkit_frames:,} frames"
        record.add(what, gsf_s, "s", "nuscenes-devkit accumulate", devkit_s, "devkit / ours")
    return agree


if __name__ == "__main__":
    main()
