"""Matching, AP overall and by distance, depth error and regions on hand-computed frames.

All boxes are 4 m x 2 m cars at yaw 0 unless said otherwise, so every IoU is a rectangle
overlap worked out on paper: a shift of d metres along x gives (4 - d) * 2 / (16 - (4 - d) * 2).
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from gsf_eval.buckets import DistanceBuckets
from gsf_eval.evaluate import evaluate
from gsf_eval.ground_truth import ground_truth_from_table
from gsf_eval.matches import FALSE_POSITIVE, IGNORED, OUTSIDE, TRUE_POSITIVE
from gsf_eval.matching import match_detections
from gsf_eval.predictions import predictions_from_table
from gsf_eval.settings import EvalSettings


def table(rows: list[dict], *, score: bool) -> pa.Table:
    columns: dict[str, list] = {
        name: []
        for name in (
            "log_id",
            "frame_id",
            "category",
            "x",
            "y",
            "z",
            "length",
            "width",
            "height",
            "yaw",
        )
    }
    columns["score" if score else "valid"] = []
    if not score:
        columns["track_id"] = []
    for i, row in enumerate(rows):
        full = {
            "log_id": "L",
            "category": "car",
            "z": 0.8,
            "length": 4.0,
            "width": 2.0,
            "height": 1.6,
            "yaw": 0.0,
            "valid": True,
            "track_id": f"t{i}",
            **row,
        }
        for name in columns:
            columns[name].append(full[name])
    return pa.table(columns)


# frame 0: g1 (10, 0), g2 (20, 0), g3 (30, 5) ignored; frame 1: g4 (15, 0), g5 (40, 0)
GT = [
    {"frame_id": 0, "x": 10.0, "y": 0.0},
    {"frame_id": 0, "x": 20.0, "y": 0.0},
    {"frame_id": 0, "x": 30.0, "y": 5.0, "valid": False},
    {"frame_id": 1, "x": 15.0, "y": 0.0},
    {"frame_id": 1, "x": 40.0, "y": 0.0},
]
PRED = [
    {"frame_id": 0, "x": 10.0, "y": 0.0, "score": 0.9},  # d1: g1, IoU 1 -> TP
    {"frame_id": 0, "x": 10.5, "y": 0.0, "score": 0.8},  # d2: g1 again (IoU 7/9) -> FP
    {"frame_id": 0, "x": 30.0, "y": 5.0, "score": 0.7},  # d3: ignored g3 -> dropped
    {"frame_id": 0, "x": 21.0, "y": 0.0, "score": 0.6},  # d4: g2, IoU 6/10 -> TP
    {"frame_id": 1, "x": 15.0, "y": 1.0, "score": 0.6},  # d5: g4, IoU 4/12 < 0.5 -> FP
    {"frame_id": 1, "x": 40.0, "y": 0.5, "score": 0.6},  # d6: g5, IoU 6/10 -> TP
    {"frame_id": 1, "x": -50.0, "y": 0.0, "score": 0.5},  # d7: nothing -> FP
]


def run(gt_rows=GT, pred_rows=PRED, **settings):
    gt = ground_truth_from_table(table(gt_rows, score=False), "gt.parquet")
    pred = predictions_from_table(
        table(pred_rows, score=True), gt.frames, "predictions.parquet", gt.source
    )
    return evaluate(gt, pred, EvalSettings(**settings)), gt, pred


def test_two_frames_worked_on_paper() -> None:
    result, _, _ = run()
    head = result.headline
    assert (head.num_gt, head.num_gt_ignored, head.num_pred) == (4, 1, 7)
    assert (head.num_tp, head.num_fp, head.num_pred_ignored, head.num_pred_outside) == (
        3,
        3,
        1,
        0,
    )
    # ranked points: 0.9 (1 TP), 0.8 (+1 FP), 0.6 (+2 TP, +1 FP, one point for the tie), 0.5
    np.testing.assert_array_equal(head.curve.tp, [1, 1, 3, 3])
    np.testing.assert_array_equal(head.curve.fp, [0, 1, 2, 3])
    # envelope 1 up to recall 1/4, then 0.6 up to 3/4
    assert head.ap == pytest.approx(0.25 * 1 + 0.5 * 0.6)
    depth = (0.0 + 1.0 + (math.hypot(40, 0.5) - 40)) / 3
    assert head.mean_depth_error_m == pytest.approx(depth)


def test_ap_styles_on_the_worked_frames() -> None:
    assert run(ap_style="r40")[0].headline.ap == pytest.approx((10 * 1 + 20 * 0.6) / 40)
    assert run(ap_style="coco101")[0].headline.ap == pytest.approx((26 * 1 + 50 * 0.6) / 101)


def test_statuses_of_each_detection() -> None:
    gt = ground_truth_from_table(table(GT, score=False), "gt")
    pred = predictions_from_table(table(PRED, score=True), gt.frames, "pred", "gt")
    codes = np.zeros(len(gt), dtype=np.int64)
    matches = match_detections(
        gt.boxes,
        codes,
        gt.valid,
        pred.boxes,
        np.zeros(len(pred), dtype=np.int64),
        pred.score,
        np.ones(len(pred), dtype=bool),
        0.5,
    )
    tp, fp, ignored = TRUE_POSITIVE, FALSE_POSITIVE, IGNORED
    np.testing.assert_array_equal(matches.status, [tp, fp, ignored, tp, fp, tp, fp])
    np.testing.assert_array_equal(matches.gt_index, [0, -1, -1, 1, -1, 4, -1])
    np.testing.assert_allclose(matches.iou[[0, 3, 5]], [1.0, 0.6, 0.6])


def test_row_order_does_not_change_anything() -> None:
    base, _, _ = run()
    rng = np.random.default_rng(0)
    for _ in range(5):
        shuffled, _, _ = run(
            [GT[i] for i in rng.permutation(len(GT))], [PRED[i] for i in rng.permutation(len(PRED))]
        )
        assert shuffled.to_json()["ap"] == base.to_json()["ap"]
        assert shuffled.to_json()["ap_by_distance"] == base.to_json()["ap_by_distance"]
        assert shuffled.headline.mean_depth_error_m == pytest.approx(
            base.headline.mean_depth_error_m
        )


def test_score_order_decides_which_detection_takes_a_box() -> None:
    # two detections on one box: the higher score takes it even when it overlaps less
    gt = [{"frame_id": 0, "x": 10.0, "y": 0.0}]
    pred = [
        {"frame_id": 0, "x": 10.0, "y": 0.0, "score": 0.3},
        {"frame_id": 0, "x": 11.0, "y": 0.0, "score": 0.9},
    ]
    result, _, _ = run(gt, pred)
    assert result.headline.curve.tp.tolist() == [1, 1]
    assert result.headline.curve.fp.tolist() == [0, 1]
    assert result.headline.mean_depth_error_m == pytest.approx(1.0)
    # a tie in score: the earlier row claims the box
    pred = [{**p, "score": 0.5} for p in pred]
    result, _, _ = run(gt, pred)
    assert result.headline.mean_depth_error_m == pytest.approx(0.0)


def test_a_detection_takes_the_box_it_overlaps_most() -> None:
    gt = [{"frame_id": 0, "x": 10.0, "y": 0.0}, {"frame_id": 0, "x": 12.5, "y": 0.0}]
    pred = [
        {"frame_id": 0, "x": 11.9, "y": 0.0, "score": 0.9},  # IoU 0.2/.. with g1, 3.4/.. with g2
        {"frame_id": 0, "x": 10.1, "y": 0.0, "score": 0.8},
    ]
    result, _, _ = run(gt, pred)
    assert result.headline.num_tp == 2
    assert result.headline.mean_depth_error_m == pytest.approx((0.6 + 0.1) / 2)


def test_distance_buckets_of_the_worked_frames() -> None:
    result, _, _ = run()
    rings = result.headline.ap_by_distance
    # rings up to the farthest counted box (40 m) -> [0, 45) in 9 rings
    assert [(r.min_m, r.max_m) for r in rings] == [(5.0 * k, 5.0 * k + 5) for k in range(9)]
    by_start = {r.min_m: r for r in rings}
    # [10, 15): g1, d1 TP then d2 FP -> AP 1
    assert (by_start[10].num_gt, by_start[10].num_tp, by_start[10].num_fp) == (1, 1, 1)
    assert by_start[10].ap == pytest.approx(1.0)
    # [15, 20): g4 and its FP d5 (15.03 m) -> AP 0
    assert (by_start[15].num_gt, by_start[15].num_tp, by_start[15].num_fp) == (1, 0, 1)
    assert by_start[15].ap == 0.0
    # [20, 25): g2 found by d4 (21 m), whose depth error is 1 m
    assert by_start[20].ap == pytest.approx(1.0)
    assert by_start[20].mean_depth_error_m == pytest.approx(1.0)
    assert by_start[40].ap == pytest.approx(1.0)
    # rings without counted ground truth have no AP; d7 (50 m) lies beyond every ring
    for start in (0, 5, 25, 30, 35):
        assert by_start[start].ap is None and by_start[start].num_gt == 0
    assert sum(r.num_fp for r in rings) == 2


def test_bucket_edges() -> None:
    buckets = DistanceBuckets.covering(5.0, 50.0)
    ranges = np.array([0.0, 4.999999, 5.0, 5.000001, 9.999999, 10.0, 49.999999, 50.0, 75.0])
    np.testing.assert_array_equal(buckets.assign(ranges), [0, 0, 1, 1, 1, 2, 9, -1, -1])
    assert DistanceBuckets.covering(5.0, 52.0).edges[-2:] == (50.0, 52.0)
    assert DistanceBuckets.covering(0.2, 0.6).edges == (0.0, 0.2, 0.4, 0.6)
    with pytest.raises(ValueError, match="bucket width"):
        DistanceBuckets.covering(0.0, 50.0)


def test_a_true_positive_counts_in_its_ground_truths_ring() -> None:
    # ground truth exactly on the 10 m edge (ring [10, 15)), its detection at 9.6 m
    gt = [{"frame_id": 0, "x": 10.0, "y": 0.0}, {"frame_id": 0, "x": 0.0, "y": 7.0}]
    pred = [
        {"frame_id": 0, "x": 9.6, "y": 0.0, "score": 0.9},
        {"frame_id": 0, "x": -9.0, "y": 0.0, "score": 0.8},  # FP in its own ring [5, 10)
    ]
    rings = {r.min_m: r for r in run(gt, pred)[0].headline.ap_by_distance}
    assert (rings[10].num_gt, rings[10].num_tp, rings[10].num_fp) == (1, 1, 0)
    assert (rings[5].num_gt, rings[5].num_tp, rings[5].num_fp) == (1, 0, 1)
    assert rings[5].ap == 0.0 and rings[10].ap == pytest.approx(1.0)


def test_max_range_ignores_far_truth_and_drops_far_detections() -> None:
    result, _, _ = run(max_range=30.0)
    head = result.headline
    # g5 (40 m) ignored, g3 already; detections are matched before their centres are judged:
    # d3 (30.4 m) finds ignored g3 and d6 (40 m) finds g5, outside: both ignored; d7 (50 m)
    # finds nothing and is centred outside: dropped
    assert (head.num_gt, head.num_gt_ignored) == (3, 2)
    assert (head.num_tp, head.num_fp, head.num_pred_ignored, head.num_pred_outside) == (2, 2, 2, 1)
    # points: (1/3, 1), (1/3, 1/2), (2/3, 1/2)
    assert head.ap == pytest.approx(1 / 3 + 1 / 3 * 0.5)
    assert [r.max_m for r in head.ap_by_distance][-1] == 30.0


def test_truth_outside_the_region_absorbs_a_detection_inside() -> None:
    gt = [{"frame_id": 0, "x": 31.0, "y": 0.0}, {"frame_id": 0, "x": 10.0, "y": 0.0}]
    pred = [
        {"frame_id": 0, "x": 29.9, "y": 0.0, "score": 0.9},  # IoU 5.8/10.2 with ignored box
        {"frame_id": 0, "x": 10.0, "y": 0.0, "score": 0.5},
    ]
    head = run(gt, pred, max_range=30.0)[0].headline
    assert (head.num_tp, head.num_fp, head.num_pred_ignored, head.ap) == (1, 0, 1, 1.0)


def test_iou_threshold_is_inclusive() -> None:
    # shift 1 m: overlap 3 * 2 = 6, union 16 - 6 -> IoU 0.6, which 0.6 admits
    gt = [{"frame_id": 0, "x": 0.0, "y": 10.0}]
    pred = [{"frame_id": 0, "x": 1.0, "y": 10.0, "score": 0.5}]
    assert run(gt, pred, iou_threshold=0.6)[0].headline.num_tp == 1
    assert run(gt, pred, iou_threshold=0.61)[0].headline.num_tp == 0


def test_classes_are_matched_separately() -> None:
    gt = [
        {"frame_id": 0, "x": 10.0, "y": 0.0},
        {"frame_id": 0, "x": 20.0, "y": 0.0, "category": "truck"},
    ]
    pred = [
        {"frame_id": 0, "x": 20.0, "y": 0.0, "score": 0.9},  # a car on the truck: FP
        {"frame_id": 0, "x": 10.0, "y": 0.0, "score": 0.8, "category": "pedestrian"},
    ]
    result, _, _ = run(gt, pred)
    per_class = {m.category: m for m in result.per_class}
    assert sorted(per_class) == ["car", "pedestrian", "truck"]
    assert (per_class["car"].num_tp, per_class["car"].num_fp, per_class["car"].ap) == (0, 1, 0.0)
    assert per_class["truck"].ap == 0.0 and per_class["truck"].num_pred == 0
    assert per_class["pedestrian"].ap is None and per_class["pedestrian"].num_fp == 1
    as_json = result.to_json()
    assert set(as_json["per_class"]) == {"car", "pedestrian", "truck"}
    assert as_json["per_class"]["pedestrian"]["ap"] is None


def test_empty_predictions_give_zero_with_a_warning() -> None:
    result, _, _ = run(GT, [])
    assert result.headline.ap == 0.0
    assert result.headline.mean_depth_error_m is None
    assert any("no detections" in w for w in result.warnings)
    assert result.to_json()["ap"] == 0.0


def test_unknown_headline_class_warns() -> None:
    result, _, _ = run(category="bus")
    assert result.headline.ap is None and result.headline.num_gt == 0
    assert any("'bus'" in w for w in result.warnings)
    assert [r.ap for r in result.headline.ap_by_distance] == [None] * 9


def test_metrics_json_fields() -> None:
    data = run()[0].to_json()
    for key in ("ap", "mean_depth_error_m", "num_gt", "num_pred", "num_tp", "iou_threshold"):
        assert key in data
    assert data["ap_style"] == "all-points" and data["iou_threshold"] == 0.5
    assert set(data["ap_by_distance"][0]) >= {"min_m", "max_m", "ap", "num_gt", "num_tp"}
    assert set(data["per_class"]["car"]) >= {"ap", "mean_depth_error_m", "ap_by_distance"}
    assert OUTSIDE == -2  # the status codes the docs name
