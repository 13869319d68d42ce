"""The Waymo protocol's rules on cases worked out by hand (no TensorFlow)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from gsf_eval.ground_truth import GroundTruth, ground_truth_from_table
from gsf_eval.predictions import Predictions, predictions_from_table
from gsf_eval.protocols.waymo import WaymoConfig, evaluate_waymo, heading_accuracy

CAR = {"length": 4.0, "width": 2.0, "height": 1.5, "z": 0.75, "yaw": 0.3}


def box(x: float, y: float = 0.0, frame: int = 0, **fields: Any) -> dict[str, Any]:
    row: dict[str, Any] = {"log_id": "log", "frame_id": frame, "category": "car", "x": x, "y": y}
    return row | CAR | fields


PRED_SCHEMA = pa.schema(
    [("log_id", pa.string()), ("frame_id", pa.int64()), ("category", pa.string())]
    + [(name, pa.float64()) for name in ("x", "y", *CAR, "score")]
)


def scored(truth: GroundTruth, rows: list[dict[str, Any]]) -> Predictions:
    table = pa.Table.from_pylist(rows, schema=PRED_SCHEMA)
    return predictions_from_table(table, truth.frames, "pred", "gt")


def truth(rows: list[dict[str, Any]]) -> GroundTruth:
    return ground_truth_from_table(pa.Table.from_pylist(rows), "gt")


def detections(gt_rows: list[dict[str, Any]], **changes: Any) -> list[dict[str, Any]]:
    out = []
    for i, row in enumerate(gt_rows):
        det = {k: v for k, v in row.items() if k != "num_lidar_points"}
        out.append(det | {"score": 0.9 - 0.01 * i} | changes)
    return out


def test_perfect_detections_score_1_at_both_levels() -> None:
    rows = [
        box(10.0, num_lidar_points=100),
        box(35.0, num_lidar_points=50),
        box(60, num_lidar_points=8),
    ]
    gt = truth(rows)
    result = evaluate_waymo(gt, scored(gt, detections(rows))).to_json()
    for level in ("L1", "L2"):
        assert result[level]["ap"] == pytest.approx(1.0)
        assert result[level]["aph"] == pytest.approx(1.0)
    assert result["class"] == "vehicle" and result["iou"] == "3d"
    assert {k: v["L1"]["num_gt"] for k, v in result["by_range"].items()} == {
        "0-30": 1,
        "30-50": 1,
        "50+": 1,
    }


def test_a_box_turned_by_pi_keeps_ap_and_has_aph_0() -> None:
    rows = [box(10.0, num_lidar_points=100)]
    gt = truth(rows)
    turned = detections(rows, yaw=CAR["yaw"] + math.pi)
    result = evaluate_waymo(gt, scored(gt, turned)).to_json()
    assert result["L1"]["ap"] == pytest.approx(1.0)
    assert result["L1"]["aph"] == pytest.approx(0.0)


def test_a_box_with_5_points_is_level_2_only() -> None:
    rows = [box(10.0, num_lidar_points=5), box(20.0, num_lidar_points=6)]
    gt = truth(rows)
    result = evaluate_waymo(gt, scored(gt, detections(rows))).to_json()
    # L1 ignores the 5-point box: its detection is neither true nor false positive
    assert result["L1"] == {
        "ap": pytest.approx(1.0),
        "aph": pytest.approx(1.0),
        "num_gt": 1,
        "num_tp": 1,
        "num_fp": 0,
    }
    assert result["L2"]["num_gt"] == 2 and result["L2"]["num_tp"] == 2
    only_l2 = truth([box(10.0, num_lidar_points=5)])
    alone = evaluate_waymo(only_l2, scored(only_l2, [])).to_json()
    assert alone["L1"]["ap"] is None and alone["L2"]["ap"] == 0.0


def test_a_box_without_points_is_ignored_at_both_levels() -> None:
    rows = [box(10.0, num_lidar_points=0), box(20.0, num_lidar_points=40)]
    gt = truth(rows)
    result = evaluate_waymo(gt, scored(gt, detections(rows))).to_json()
    for level in ("L1", "L2"):
        assert result[level]["num_gt"] == 1 and result[level]["num_fp"] == 0


def test_3d_iou_by_default_bev_when_asked() -> None:
    rows = [box(10.0, num_lidar_points=100)]
    gt = truth(rows)
    # half a height up: BEV IoU 1, 3D IoU (0.75 / 2.25) = 1/3 < 0.7
    lifted = scored(gt, detections(rows, z=CAR["z"] + 0.75))
    assert evaluate_waymo(gt, lifted).to_json()["L1"]["ap"] == 0.0
    bev = evaluate_waymo(gt, lifted, config=WaymoConfig(iou="bev")).to_json()
    assert bev["L1"]["ap"] == pytest.approx(1.0) and bev["iou"] == "bev"


def test_class_thresholds_vehicle_07_pedestrian_05() -> None:
    ped = {
        "category": "pedestrian",
        "length": 1.0,
        "width": 1.0,
        "height": 1.8,
        "z": 0.9,
        "yaw": 0.0,
    }
    rows = [box(10.0, num_lidar_points=90), box(0.0, 10.0, num_lidar_points=90, **ped)]
    gt = truth(rows)
    # each detection slides 0.3 of its length along its heading: IoU 0.7 / 1.3 = 0.54
    dets = detections(rows)
    dets[0]["x"] += 4.0 * 0.3 * math.cos(CAR["yaw"])
    dets[0]["y"] += 4.0 * 0.3 * math.sin(CAR["yaw"])
    dets[1]["x"] += 0.3
    # below the vehicle's 0.7, above the pedestrian's 0.5
    result = evaluate_waymo(gt, scored(gt, dets)).to_json()
    assert result["per_class"]["vehicle"]["L1"]["num_tp"] == 0
    assert result["per_class"]["pedestrian"]["L1"]["num_tp"] == 1


def test_ap_from_the_score_cutoffs_by_hand() -> None:
    rows = [box(10.0, num_lidar_points=100), box(20.0, num_lidar_points=100)]
    gt = truth(rows)
    dets = [
        {k: v for k, v in rows[0].items() if k != "num_lidar_points"} | {"score": 0.9},
        box(40.0, 5.0) | {"score": 0.8},
        {k: v for k, v in rows[1].items() if k != "num_lidar_points"} | {"score": 0.7},
    ]
    result = evaluate_waymo(gt, scored(gt, dets)).to_json()
    # cutoffs <= 0.7: P 2/3 at R 1; (0.7, 0.8]: P 1/2 at R 1/2; (0.8, 0.9]: P 1 at R 1/2
    assert result["L1"]["ap"] == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    # a false positive in the 30-50 shell only: that shell has no ground truth
    assert result["by_range"]["30-50"]["L1"]["ap"] is None
    assert result["by_range"]["0-30"]["L1"]["ap"] == pytest.approx(1.0)


def test_heading_accuracy_wraps() -> None:
    got = heading_accuracy(
        np.array([0.0, 0.0, 0.1, 3.0]), np.array([math.pi / 2, 2 * math.pi - 0.1, -0.1, -3.0])
    )
    assert got == pytest.approx(
        [0.5, 1 - 0.1 / math.pi, 1 - 0.2 / math.pi, 1 - (2 * math.pi - 6.0) / math.pi]
    )
