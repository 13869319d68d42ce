"""`gsf-eval report` and `compare` through click on tiny run directories and datasets.

The dataset (written with gsf_data's writer) has a val log of two frames and a train log of
one, a forward camera "front" at (1.5, 0, 1.5) m and a backward one "back" at (-1, 0, 1.5) m.
Every box is a 4 m x 2 m car unless named otherwise; the expected figures are worked out in
the comments.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from gsf_data.store import schema
from gsf_data.store.boxes import Boxes
from gsf_data.store.finalize import finalize
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import write_shard
from gsf_data.store.tables import boxes_table, calibration_table, frames_table
from gsf_eval.cli import main

K = np.array([[320.0, 0.0, 320.0], [0.0, 320.0, 240.0], [0.0, 0.0, 1.0]])  # 640 x 480, 90 deg


def camera(name: str, rotation: list[list[float]], position: tuple[float, ...]):
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position
    return SensorCalibration(
        sensor=name,
        kind="camera",
        ego_from_sensor=pose,
        K=K,
        width=640,
        height=480,
        distortion_model="none",
        distortion=np.zeros(0),
    )


# OpenCV camera axes in the ego frame: front looks along +x, back along -x
FRONT = camera("front", [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], (1.5, 0.0, 1.5))
BACK = camera("back", [[0, 0, -1], [1, 0, 0], [0, -1, 0]], (-1.0, 0.0, 1.5))

# val frame 0: A (15, 0) seen by front, B (-15, 0) behind, C (25, 3) invalid;
# val frame 1: D (30, -2), a pedestrian E (8, 1); train frame 0: F (10, 0)
GT = {
    ("log-v", 0): [
        ("A", "car", 15.0, 0.0, True),
        ("B", "car", -15.0, 0.0, True),
        ("C", "car", 25.0, 3.0, False),
    ],
    ("log-v", 1): [("D", "car", 30.0, -2.0, True), ("E", "pedestrian", 8.0, 1.0, True)],
    ("log-t", 0): [("F", "car", 10.0, 0.0, True)],
}
# X is a false positive with the top score; A', B', D' find A, B, D; E' finds E
PREDICTIONS = [
    ("log-v", 0, "car", 40.0, 10.0, 0.95),  # X
    ("log-v", 0, "car", 15.2, 0.0, 0.9),  # A'
    ("log-v", 0, "car", -15.0, 0.3, 0.8),  # B'
    ("log-v", 1, "car", 31.0, -2.0, 0.7),  # D'
    ("log-v", 1, "pedestrian", 8.0, 1.0, 0.6),  # E'
]
# ranked cars: X FP (0, 0), A' (1/3, 1/2), B' (2/3, 2/3), D' (1, 3/4): envelope 3/4 -> AP 0.75
FULL_AP = 0.75
FULL_DEPTH = (0.2 + (math.hypot(15, 0.3) - 15) + (math.hypot(31, 2) - math.hypot(30, 2))) / 3


def boxes_of(rows) -> Boxes:
    n = len(rows)
    size = [(0.8, 0.8, 1.7) if cat == "pedestrian" else (4.0, 2.0, 1.6) for _, cat, *_ in rows]
    return Boxes.create(
        track_id=[r[0] for r in rows],
        category=[r[1] for r in rows],
        centres=[(r[2], r[3], 0.8) for r in rows],
        dims=size,
        yaw=np.zeros(n),
        valid=[r[4] for r in rows],
    )


def write_dataset(root: Path, visibility: pa.Table | None = None) -> Path:
    """The test dataset; with `visibility` (component layout) also a visibility component."""
    for shard, (log, split) in enumerate((("log-v", "val"), ("log-t", "train"))):
        ids = sorted(f for (name, f) in GT if name == log)
        tables = {
            "frames": frames_table(
                log,
                ids,
                [10**9 * (i + 1) for i in ids],
                split,
                np.tile(np.eye(4), (len(ids), 1, 1)),
            ),
            "boxes": boxes_table(log, ids, [boxes_of(GT[(log, i)]) for i in ids]),
            "calibration": calibration_table(log, [FRONT, BACK]),
        }
        if visibility is not None:
            tables["visibility"] = visibility.filter(pc.equal(visibility.column("log_id"), log))
        write_shard(root, f"part-{shard:05d}", tables)
    finalize(root, ["part-00000", "part-00001"], sensors={}, provenance={"command": "test"})
    return root


def write_predictions(path: Path, rows) -> None:
    n = len(rows)
    pq.write_table(
        pa.table(
            {
                "log_id": pa.array([r[0] for r in rows], pa.string()),
                "frame_id": pa.array([r[1] for r in rows], pa.int64()),
                "category": pa.array([r[2] for r in rows], pa.string()),
                "x": pa.array([r[3] for r in rows], pa.float64()),
                "y": pa.array([r[4] for r in rows], pa.float64()),
                "z": pa.array([0.8] * n, pa.float64()),
                "length": pa.array([0.8 if r[2] == "pedestrian" else 4.0 for r in rows]),
                "width": pa.array([0.8 if r[2] == "pedestrian" else 2.0 for r in rows]),
                "height": pa.array([1.6] * n, pa.float64()),
                "yaw": pa.array([0.0] * n, pa.float64()),
                "score": pa.array([r[5] for r in rows], pa.float64()),
            }
        ),
        path,
    )


def make_run(data: Path, directory: str, rows=PREDICTIONS, **run_json) -> Path:
    """RUN_DIR at DATASET/../runs/NAME naming the dataset by a path relative to itself."""
    run = data.parent / "runs" / directory
    run.mkdir(parents=True)
    write_predictions(run / "predictions.parquet", rows)
    relative = os.path.relpath(data, run)
    (run / "run.json").write_text(
        json.dumps({"dataset": relative, "split": "val", "seed": 0, **run_json})
    )
    return run


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("eval") / "dataset")


@pytest.fixture
def run_dir(dataset: Path, tmp_path: Path) -> Path:
    return make_run(dataset, tmp_path.name)


def invoke(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args])


def metrics(path: Path) -> dict:
    return json.loads((path / "metrics.json").read_text())


def test_report_writes_eval_dir(run_dir: Path) -> None:
    result = invoke("report", run_dir)
    assert result.exit_code == 0, result.output
    out = run_dir / "eval"
    for name in ("metrics.json", "report.md", "ap_vs_distance.png", "pr_curve.png"):
        assert (out / name).stat().st_size > 0, name
    data = metrics(out)
    assert data["ap"] == pytest.approx(FULL_AP)
    assert data["mean_depth_error_m"] == pytest.approx(FULL_DEPTH)
    assert (data["num_gt"], data["num_pred"], data["num_tp"]) == (3, 4, 3)
    assert (data["iou_threshold"], data["ap_style"], data["num_frames"]) == (0.5, "all-points", 2)
    # rings up to the farthest counted car (30.07 m): [0, 35)
    rings = data["ap_by_distance"]
    assert [(r["min_m"], r["max_m"]) for r in rings] == [(5.0 * k, 5.0 * k + 5) for k in range(7)]
    by_start = {r["min_m"]: r for r in rings}
    assert (by_start[15.0]["num_gt"], by_start[15.0]["num_tp"], by_start[15.0]["ap"]) == (2, 2, 1)
    assert by_start[30.0]["ap"] == 1.0 and by_start[0.0]["ap"] is None
    assert data["per_class"]["pedestrian"]["ap"] == 1.0
    assert data["per_class"]["car"]["ap"] == data["ap"]
    assert (out / "ap_vs_distance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| car | 75.0 |" in (out / "report.md").read_text()
    assert "car" in result.output and "75.0" in result.output


def test_report_options(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "r40"
    result = invoke("report", run_dir, "--ap-style", "r40", "--iou", "0.7", "--out", out)
    assert result.exit_code == 0, result.output
    data = metrics(out)
    # at IoU 0.7 A' (IoU 3.8/4.2 = 0.905) and B' (IoU 3.4/4.6 = 0.74) stay, D' (0.6) does not
    assert data["num_tp"] == 2 and data["ap_style"] == "r40"
    # points (0, 0), (1/3, 1/2), (2/3, 2/3), then D' is an FP: (2/3, 1/2); R40: 26 of 40 reach
    assert data["ap"] == pytest.approx((13 * 2 / 3 + 13 * 2 / 3) / 40)
    result = invoke("report", run_dir, "--category", "pedestrian", "--out", tmp_path / "ped")
    assert metrics(tmp_path / "ped")["ap"] == 1.0
    result = invoke("report", run_dir, "--max-range", "20", "--out", tmp_path / "near")
    data = metrics(tmp_path / "near")
    # D (30 m) ignored, and D' that finds it with it; X (41 m) finds nothing: dropped; A' and
    # B' find A and B -> AP 1
    assert (data["ap"], data["num_gt"], data["num_pred_outside"]) == (1.0, 2, 1)
    assert data["num_pred_ignored"] == 1
    assert data["ap_by_distance"][-1]["max_m"] == 20.0
    result = invoke("report", run_dir, "--bucket-width", "10", "--out", tmp_path / "wide")
    assert [r["max_m"] for r in metrics(tmp_path / "wide")["ap_by_distance"]] == [10, 20, 30, 40]


def test_depth_along_a_camera_axis(run_dir: Path, tmp_path: Path) -> None:
    result = invoke("report", run_dir, "--depth-axis", "front", "--out", tmp_path / "d")
    assert result.exit_code == 0, result.output
    # depth along the front camera's axis is ego x - 1.5: errors 0.2, 0, 1
    assert metrics(tmp_path / "d")["mean_depth_error_m"] == pytest.approx(0.4)
    result = invoke("report", run_dir, "--depth-axis", "left", "--out", tmp_path / "e")
    assert result.exit_code == 1
    assert "no camera 'left'" in result.output and "['back', 'front']" in result.output


def visibility_table(path: Path, layout: str) -> Path:
    # A: front 0.9, back 0.2; B: back 0.8; C: front 0.5; D: front 0.7 (E has no rows)
    rows = [("A", "front", 0.9), ("A", "back", 0.2), ("B", "back", 0.8), ("B", "front", 0.0)]
    rows += [("C", "front", 0.5), ("D", "front", 0.7), ("F", "front", 1.0)]
    frame = {"A": 0, "B": 0, "C": 0, "D": 1, "F": 0}
    log = {"A": "log-v", "B": "log-v", "C": "log-v", "D": "log-v", "F": "log-t"}
    columns = {
        "log_id": [log[t] for t, *_ in rows],
        "frame_id": [frame[t] for t, *_ in rows],
        "track_id": [t for t, *_ in rows],
    }
    if layout == "component":
        columns |= {
            "sensor": [c for _, c, _ in rows] + ["lidar_top"],
            "kind": ["camera"] * len(rows) + ["lidar"],
            "visible_fraction": pa.array([f for *_, f in rows] + [1.0], pa.float32()),
            "num_samples": [10] * (len(rows) + 1),
        }
        columns |= {k: [*v, v[0]] for k, v in columns.items() if k in ("log_id", "frame_id")}
        columns["track_id"] = [*columns["track_id"], "A"]
    else:
        columns |= {"camera": [c for _, c, _ in rows], "fraction": [f for *_, f in rows]}
    pq.write_table(pa.table(columns), path)
    return path


@pytest.mark.parametrize("layout", ["plain", "component"])
def test_visible_in_one_camera(run_dir: Path, tmp_path: Path, layout: str) -> None:
    table = visibility_table(tmp_path / "vis.parquet", layout)
    out = tmp_path / layout
    result = invoke("report", run_dir, "--visible-in", "front", "--visibility", table, "--out", out)
    assert result.exit_code == 0, result.output
    data = metrics(out)
    # counted: A, D (B not visible in front); B', centred behind the front camera, finds B,
    # which is not counted: ignored, not dropped unseen
    # ranked: X FP (0, 0), A' (1/2, 1/2), D' (1, 2/3) -> AP 1/2 * 2/3 + 1/2 * 2/3
    assert (data["num_gt"], data["num_gt_ignored"], data["num_pred_outside"]) == (2, 2, 0)
    assert data["num_pred_ignored"] == 1
    assert data["ap"] == pytest.approx(2 / 3)
    assert data["settings"]["visible_in"] == ["front"]


@pytest.mark.skipif(
    not hasattr(schema, "VISIBILITY"), reason="this gsf_data has no visibility component yet"
)
def test_visible_in_from_the_dataset_component(tmp_path: Path) -> None:
    table = pq.read_table(visibility_table(tmp_path / "vis.parquet", "component"))
    data = write_dataset(tmp_path / "dataset", visibility=table.cast(schema.VISIBILITY))
    run = make_run(data, "run")
    result = invoke("report", run, "--visible-in", "front")
    assert result.exit_code == 0, result.output
    # the same figures as with the table given by hand
    assert metrics(run / "eval")["ap"] == pytest.approx(2 / 3)
    assert metrics(run / "eval")["num_gt"] == 2


# the ground truth itself as detections (score 1): every valid box of the val split
PERFECT = [
    ("log-v", 0, "car", 15.0, 0.0, 1.0),
    ("log-v", 0, "car", -15.0, 0.0, 1.0),
    ("log-v", 1, "car", 30.0, -2.0, 1.0),
    ("log-v", 1, "pedestrian", 8.0, 1.0, 1.0),
]


@pytest.mark.parametrize(
    "region",
    [
        [],
        ["--max-range", "20"],
        ["--visible-in", "front"],
        ["--visible-in", "back"],
        ["--visible-in", "front,back"],
        ["--visible-in", "front", "--max-range", "20"],
        ["--visible-in", "front", "--min-visible", "0.8", "--max-range", "35"],
    ],
    ids=lambda region: " ".join(region) or "everywhere",
)
def test_perfect_detections_score_ap_1_in_every_region(
    dataset: Path, tmp_path: Path, region: list[str]
) -> None:
    """A region is scored symmetrically: ground truth outside it is ignored, and so is any
    detection that finds such a box, wherever its centre; only an unmatched detection
    centred outside is dropped. So the truth scores AP 1 wherever it is scored."""
    run = make_run(dataset, tmp_path.name, rows=PERFECT)
    table = visibility_table(tmp_path / "vis.parquet", "plain")
    options = ["--visibility", str(table)] if "--visible-in" in region else []
    result = invoke("report", run, *region, *options, "--out", tmp_path / "eval")
    assert result.exit_code == 0, result.output
    data = metrics(tmp_path / "eval")
    assert data["num_gt"] > 0 and data["ap"] == 1.0, data
    assert data["num_fp"] == 0 and data["num_tp"] == data["num_gt"]
    counted = [r for r in data["ap_by_distance"] if r["num_gt"]]
    assert all(r["ap"] == 1.0 for r in counted)
    # and so does every resample of its frames: the bootstrap interval is [1, 1]
    assert data["ap_interval"] == [1.0, 1.0]
    assert all(r["ap_interval"] == [1.0, 1.0] for r in counted)


def test_visible_in_every_camera_named(run_dir: Path, tmp_path: Path) -> None:
    table = visibility_table(tmp_path / "vis.parquet", "plain")
    out = tmp_path / "both"
    result = invoke(
        "report", run_dir, "--visible-in", "front,back", "--visibility", table, "--out", out
    )
    assert result.exit_code == 0, result.output
    data = metrics(out)
    # only A is visible in both; no centre lies in both frustums, yet A' finds A: a true
    # positive (regions are symmetric: the truth partly inside is found by a detection
    # centred just outside); B' and D' find boxes not counted: ignored; X finds nothing: dropped
    assert (data["num_gt"], data["num_tp"], data["num_pred_outside"], data["ap"]) == (1, 1, 1, 1)
    assert data["num_pred_ignored"] == 2
    # the threshold: with fraction > 0.5, A is no longer visible in back (0.2)
    invoke(
        "report",
        run_dir,
        "--visible-in",
        "front",
        "--min-visible",
        "0.8",
        "--visibility",
        table,
        "--out",
        tmp_path / "strict",
    )
    assert metrics(tmp_path / "strict")["num_gt"] == 1  # A (0.9) only; D has 0.7


def test_visible_in_errors(run_dir: Path, tmp_path: Path) -> None:
    result = invoke("report", run_dir, "--visible-in", "front")
    assert result.exit_code == 1
    assert "no 'visibility' component" in result.output and "--visibility" in result.output
    table = visibility_table(tmp_path / "vis.parquet", "plain")
    result = invoke("report", run_dir, "--visible-in", "side", "--visibility", table)
    assert result.exit_code == 1 and "no rows for cameras ['side']" in result.output


def test_ground_truth_from_a_bare_boxes_parquet(
    run_dir: Path, dataset: Path, tmp_path: Path
) -> None:
    boxes = pq.read_table(dataset / "boxes" / "part-00000.parquet").drop_columns(["valid"])
    pq.write_table(boxes, tmp_path / "boxes.parquet")
    result = invoke("report", run_dir, "--gt", tmp_path / "boxes.parquet", "--out", tmp_path / "b")
    assert result.exit_code == 0, result.output
    data = metrics(tmp_path / "b")
    # without `valid` every box counts, C too: X (0, 0), A' (1/4, 1/2), B' (2/4, 2/3),
    # D' (3/4, 3/4) -> AP 3/4 * 3/4
    assert (data["num_gt"], data["ap"]) == (4, pytest.approx(0.5625))
    result = invoke("report", run_dir, "--gt", tmp_path / "boxes.parquet", "--depth-axis", "front")
    assert result.exit_code == 1 and "bare table" in result.output


def test_empty_predictions_warn_and_score_zero(dataset: Path) -> None:
    run = make_run(dataset, "empty", rows=[])
    result = invoke("report", run)
    assert result.exit_code == 0, result.output
    assert "warning:" in result.output and "no detections" in result.output
    assert metrics(run / "eval")["ap"] == 0.0


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ([("log-t", 0, "car", 10.0, 0.0, 0.9)], r"absent from the ground truth.*\('log-t', 0\)"),
        ([("log-v", 0, "car", float("nan"), 0.0, 0.9)], "column 'x' is nan at row 0"),
    ],
)
def test_bad_predictions_fail_cleanly(dataset: Path, rows, message: str) -> None:
    run = make_run(dataset, f"bad-{abs(hash(message))}", rows=rows)
    result = invoke("report", run)
    assert result.exit_code == 1
    assert re.search(message, result.output), result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def test_missing_inputs_fail_cleanly(dataset: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    result = invoke("report", bare)
    assert result.exit_code == 1 and "no 'dataset'" in result.output and "--gt" in result.output
    result = invoke("report", bare, "--gt", dataset)
    assert result.exit_code == 1 and "predictions.parquet: not found" in result.output
    (bare / "predictions.parquet").mkdir()  # a folder where the file should be
    result = invoke("report", bare, "--gt", dataset)
    assert result.exit_code == 1 and "predictions.parquet: is a directory" in result.output
    result = invoke("report", tmp_path / "nowhere")
    assert result.exit_code == 1 and "nowhere: does not exist" in result.output
    run = make_run(dataset, "typo", dataset="../no-such-dataset")
    result = invoke("report", run)
    assert result.exit_code == 1 and "'../no-such-dataset' not found" in result.output
    run = make_run(dataset, "split")
    result = invoke("report", run, "--split", "train")
    assert result.exit_code == 1 and "split 'train'" in result.output
    result = invoke("report", run, "--split", "test")
    assert result.exit_code == 1 and "no split 'test'" in result.output
    result = invoke("report", run, "--iou", "0")
    assert result.exit_code == 1 and "--iou" in result.output


def test_compare(dataset: Path, tmp_path: Path) -> None:
    good = make_run(
        dataset,
        "cmp-good",
        name="LD + vision",
        latency_ms={"mean": 49.8, "p95": 55.0, "device": "cpu"},
    )
    worse = make_run(
        dataset,
        "cmp-worse",
        rows=PREDICTIONS[:2],
        timings={"latency_ms_mean": 16.0, "latency_ms_p95": 18.5, "latency_device": "cpu"},
    )
    out = tmp_path / "cmp"
    result = invoke("compare", good, worse, "--out", out)
    assert result.exit_code == 0, result.output
    table = (out / "comparison.md").read_text()
    assert "| LD + vision | 75.0 |" in table and "| 49.8 |" in table
    # the second run finds only A: X (0, 0), A' (1/3, 1/2) -> AP 1/3 * 1/2
    assert "| cmp-worse | 16.7 | [0.0, 25.0] | 20.0 | 16.0 |" in table
    with (out / "comparison.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["run"] for r in rows] == ["LD + vision", "cmp-worse"]
    assert float(rows[0]["ap"]) == pytest.approx(FULL_AP)
    assert (rows[0]["latency_ms_p95"], rows[0]["device"], rows[1]["latency_ms_p95"]) == (
        "55.0",
        "cpu",
        "18.5",
    )
    assert (out / "ap_vs_distance.png").read_bytes()[:4] == b"\x89PNG"
    assert not (good / "eval").exists()  # compare writes only to --out
    result = invoke("compare", good, tmp_path / "nothing", "--out", out)
    assert result.exit_code == 1 and "nothing: does not exist" in result.output


def test_synthetic_dataset_scored_against_itself(tmp_path: Path) -> None:
    from gsf_data.sim.synth_job import SynthSpec, synthesize
    from gsf_data.store.dataset import Dataset

    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=2, rig="none"))
    boxes = Dataset.open(tmp_path / "synth").read_component("boxes")
    columns = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height"]
    predictions = boxes.select([*columns, "yaw"]).append_column(
        "score", pa.array(np.linspace(0.99, 0.5, boxes.num_rows))
    )
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(predictions, run / "predictions.parquet")
    (run / "run.json").write_text(json.dumps({"dataset": str(tmp_path / "synth")}))
    result = invoke("report", run)
    assert result.exit_code == 0, result.output
    data = metrics(run / "eval")
    # a perfect detector: every class with ground truth has AP 1, and depth error is 0
    assert data["ap"] == pytest.approx(1.0) and data["mean_depth_error_m"] == pytest.approx(0)
    assert all(c["ap"] == 1.0 for c in data["per_class"].values() if c["num_gt"])
    valid = boxes.column("valid").to_numpy(zero_copy_only=False)
    assert sum(c["num_tp"] for c in data["per_class"].values()) == int(valid.sum())
