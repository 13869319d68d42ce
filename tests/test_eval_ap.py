"""Precision-recall curves and each AP style against its published definition."""

from __future__ import annotations

import numpy as np
import pytest

from gsf_eval.average_precision import AP_STYLES, average_precision, precision_recall


def voc_reference(recall: np.ndarray, precision: np.ndarray) -> float:
    """PASCAL VOC 2010+ devkit: sentinels, backward max, sum where recall changes."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[idx] - mrec[idx - 1]) * mpre[idx]))


def sampled_reference(recall: np.ndarray, precision: np.ndarray, thresholds: np.ndarray) -> float:
    """KITTI R40 / COCO: mean over thresholds r of max precision at recall >= r (0 if none)."""
    values = [precision[recall >= r].max() if (recall >= r).any() else 0.0 for r in thresholds]
    return float(np.mean(values))


def ranked_curve(score: np.ndarray, is_tp: np.ndarray, num_gt: int):
    """Recall and precision after each detection in rank order (no ties in these tests)."""
    order = np.argsort(-score)
    tp = np.cumsum(is_tp[order])
    fp = np.cumsum(~is_tp[order])
    return tp / num_gt, tp / (tp + fp)


def test_hand_computed_curve_and_every_style() -> None:
    # ranked: TP, FP, TP, FP, TP with 4 ground-truth boxes (one never found)
    score = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    is_tp = np.array([True, False, True, False, True])
    curve = precision_recall(score, is_tp, 4)
    np.testing.assert_array_equal(curve.tp, [1, 1, 2, 2, 3])
    np.testing.assert_array_equal(curve.fp, [0, 1, 1, 2, 2])
    np.testing.assert_allclose(curve.recall, [0.25, 0.25, 0.5, 0.5, 0.75])
    np.testing.assert_allclose(curve.precision, [1, 0.5, 2 / 3, 0.5, 0.6])
    np.testing.assert_allclose(curve.envelope(), [1, 2 / 3, 2 / 3, 0.6, 0.6])
    # all points: 0.25 * 1 + 0.25 * 2/3 + 0.25 * 0.6
    assert average_precision(curve, "all-points") == pytest.approx(0.25 + 1 / 6 + 0.15)
    # R40: recall 1/40..10/40 -> 1, 11/40..20/40 -> 2/3, 21/40..30/40 -> 0.6, beyond -> 0
    assert average_precision(curve, "r40") == pytest.approx((10 + 20 / 3 + 6) / 40)
    # COCO: recall 0..0.25 (26 points) -> 1, 0.26..0.5 (25) -> 2/3, 0.51..0.75 (25) -> 0.6
    assert average_precision(curve, "coco101") == pytest.approx((26 + 50 / 3 + 15) / 101)


def test_ties_form_one_point_whatever_their_order() -> None:
    score = np.array([0.9, 0.6, 0.6, 0.6, 0.5])
    first = precision_recall(score, np.array([True, True, False, True, False]), 4)
    second = precision_recall(score, np.array([True, False, True, True, False]), 4)
    for curve in (first, second):
        np.testing.assert_array_equal(curve.threshold, [0.9, 0.6, 0.5])
        np.testing.assert_array_equal(curve.tp, [1, 3, 3])
        np.testing.assert_array_equal(curve.fp, [0, 1, 2])
    for style in AP_STYLES:
        assert average_precision(first, style) == average_precision(second, style)
    # envelope 1 at recall 1/4, 3/4 at recall 3/4: 0.25 * 1 + 0.5 * 0.75
    assert average_precision(first, "all-points") == pytest.approx(0.625)


@pytest.mark.parametrize("seed", range(20))
def test_styles_match_published_definitions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    num_gt = 37  # recalls k/37 never sit exactly on a k/40 or k/100 threshold below 1
    is_tp = rng.random(n) < rng.uniform(0.2, 0.9)
    is_tp[np.flatnonzero(is_tp)[num_gt:]] = False
    score = rng.permutation(n) / n + 0.01  # distinct scores
    recall, precision = ranked_curve(score, is_tp, num_gt)
    curve = precision_recall(score, is_tp, num_gt)
    assert average_precision(curve, "all-points") == pytest.approx(
        voc_reference(recall, precision), abs=1e-12
    )
    assert average_precision(curve, "r40") == pytest.approx(
        sampled_reference(recall, precision, np.linspace(1 / 40, 1, 40)), abs=1e-12
    )
    assert average_precision(curve, "coco101") == pytest.approx(
        sampled_reference(recall, precision, np.linspace(0, 1, 101)), abs=1e-12
    )


def test_recall_exactly_on_a_threshold_reaches_it() -> None:
    # 20 boxes, 7 found first: recall 7/20 reaches the COCO threshold 0.35, which
    # np.linspace(0, 1, 101) holds as 0.35000000000000003 and a float comparison would miss
    assert np.linspace(0, 1, 101)[35] > 7 / 20
    curve = precision_recall(np.linspace(0.9, 0.3, 7), np.ones(7, dtype=bool), 20)
    assert average_precision(curve, "coco101") == pytest.approx(36 / 101)
    assert average_precision(curve, "r40") == pytest.approx(14 / 40)


def test_edge_cases() -> None:
    empty = precision_recall(np.zeros(0), np.zeros(0, dtype=bool), 5)
    no_truth = precision_recall(np.array([0.5]), np.array([False]), 0)
    perfect = precision_recall(np.array([0.9, 0.8]), np.array([True, True]), 2)
    wrong = precision_recall(np.array([0.9, 0.8]), np.array([False, False]), 2)
    for style in AP_STYLES:
        assert average_precision(empty, style) == 0.0
        assert average_precision(no_truth, style) is None
        assert average_precision(perfect, style) == pytest.approx(1.0)
        assert average_precision(wrong, style) == 0.0
    with pytest.raises(ValueError, match="ap style"):
        average_precision(perfect, "voc07")
    with pytest.raises(ValueError, match="true positives"):
        precision_recall(np.array([0.9, 0.8]), np.array([True, True]), 1)
