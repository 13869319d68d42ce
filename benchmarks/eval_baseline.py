"""bench_eval.py's baseline: gsf-eval's definitions (BEV IoU, greedy matching, VOC
all-points AP per 5 m ring, mean depth error) written again with shapely polygons."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from gsf_eval.ground_truth import GroundTruth
from gsf_eval.predictions import Predictions


def _polygons(
    x: np.ndarray, y: np.ndarray, length: np.ndarray, width: np.ndarray, yaw: np.ndarray
) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([(1, 1), (-1, 1), (-1, -1), (1, -1)], dtype=float) * 0.5
    dx = corners[None, :, 0] * length[:, None]
    dy = corners[None, :, 1] * width[:, None]
    px = x[:, None] + c[:, None] * dx - s[:, None] * dy
    py = y[:, None] + s[:, None] * dx + c[:, None] * dy
    return shapely.polygons(np.stack([px, py], axis=2))


def _baseline_ap(score: np.ndarray, is_tp: np.ndarray, num_gt: int) -> float | None:
    """VOC all-points AP written independently: one PR point per distinct score."""
    if num_gt == 0:
        return None
    if len(score) == 0:
        return 0.0
    order = np.argsort(-score, kind="mergesort")
    tp = np.cumsum(is_tp[order])
    fp = np.cumsum(~is_tp[order])
    s = score[order]
    keep = np.r_[s[1:] != s[:-1], True]
    recall = np.r_[0.0, tp[keep] / num_gt, 1.0]
    precision = np.r_[0.0, tp[keep] / (tp[keep] + fp[keep]), 0.0]
    for i in range(len(precision) - 2, -1, -1):
        precision[i] = max(precision[i], precision[i + 1])
    changes = np.flatnonzero(recall[1:] != recall[:-1])
    return float(np.sum((recall[changes + 1] - recall[changes]) * precision[changes + 1]))


def baseline_evaluate(
    gt: GroundTruth, pred: Predictions, iou_threshold: float, bucket_width: float
) -> dict[str, Any]:
    """The same definitions with shapely: AP, AP per ring, mean depth error (car only)."""
    g, p = gt.boxes, pred.boxes
    g_poly = _polygons(g.x, g.y, g.length, g.width, g.yaw)
    p_poly = _polygons(p.x, p.y, p.length, p.width, p.yaw)
    g_area = shapely.area(g_poly)
    p_area = shapely.area(p_poly)
    # candidate pairs of a frame whose circumscribed circles overlap
    g_order = np.argsort(g.frame, kind="stable")
    g_start = np.searchsorted(g.frame[g_order], np.arange(len(gt.frames) + 1))
    pairs_p, pairs_g = [], []
    p_order = np.argsort(p.frame, kind="stable")
    p_start = np.searchsorted(p.frame[p_order], np.arange(len(gt.frames) + 1))
    for f in range(len(gt.frames)):
        dets = p_order[p_start[f] : p_start[f + 1]]
        boxes = g_order[g_start[f] : g_start[f + 1]]
        if len(dets) == 0 or len(boxes) == 0:
            continue
        dd, bb = np.meshgrid(dets, boxes, indexing="ij")
        pairs_p.append(dd.ravel())
        pairs_g.append(bb.ravel())
    pp = np.concatenate(pairs_p)
    gg = np.concatenate(pairs_g)
    reach = 0.5 * (np.hypot(p.length[pp], p.width[pp]) + np.hypot(g.length[gg], g.width[gg]))
    near = np.hypot(p.x[pp] - g.x[gg], p.y[pp] - g.y[gg]) < reach
    pp, gg = pp[near], gg[near]
    inter = shapely.area(shapely.intersection(p_poly[pp], g_poly[gg]))
    iou = inter / (p_area[pp] + g_area[gg] - inter)
    overlaps: dict[int, list[tuple[int, float]]] = {}
    for d, b, v in zip(pp.tolist(), gg.tolist(), iou.tolist(), strict=True):
        overlaps.setdefault(d, []).append((b, v))

    # greedy matching per frame: descending score, file order on ties
    taken = np.zeros(len(g.x), dtype=bool)
    status = np.zeros(len(p.x), dtype=np.int8)
    matched = np.full(len(p.x), -1)
    order = np.lexsort((np.arange(len(p.x)), -pred.score, p.frame))
    for d in order.tolist():
        best, best_iou, ignored = -1, -1.0, False
        for b, v in overlaps.get(d, ()):
            if v < iou_threshold:
                continue
            if gt.valid[b]:
                if not taken[b] and v > best_iou:
                    best, best_iou = b, v
            else:
                ignored = True
        if best >= 0:
            taken[best] = True
            status[d], matched[d] = 1, best
        elif ignored:
            status[d] = -1
    scored = status >= 0
    is_tp = status == 1
    g_range = np.hypot(g.x, g.y)
    p_range = np.hypot(p.x, p.y)
    depth = float(np.mean(np.abs(g_range[matched[is_tp]] - p_range[is_tp])))
    rings = int(np.floor(g_range[gt.valid].max() / bucket_width)) + 1
    g_ring = np.floor(g_range / bucket_width).astype(int)
    p_ring = np.where(is_tp, g_ring[np.maximum(matched, 0)], np.floor(p_range / bucket_width))
    by_ring = []
    for r in range(rings):
        sel = scored & (p_ring == r)
        by_ring.append(
            _baseline_ap(pred.score[sel], is_tp[sel], int((gt.valid & (g_ring == r)).sum()))
        )
    return {
        "ap": _baseline_ap(pred.score[scored], is_tp[scored], int(gt.valid.sum())),
        "ap_by_distance": by_ring,
        "mean_depth_error_m": depth,
    }
