"""Greedy matching of detections to ground truth, per frame and class.

In each (frame, class), detections are taken in descending score (ties: file order). Each
takes the not-yet-matched counted ground-truth box of highest BEV IoU >= the threshold (ties
in IoU: the earlier box); failing that, a detection with IoU >= the threshold against an
ignored box is dropped (neither true nor false positive; an ignored box may absorb several);
otherwise it is a false positive. Regions are scored symmetrically: every detection is
matched, wherever its centre lies, and only one that would be a false positive while centred
outside the evaluated region is dropped instead (OUTSIDE). One numba kernel does every frame,
in parallel over (frame, class) groups.
"""

from __future__ import annotations

import numba
import numpy as np

from gsf_eval.box_table import BoxArrays
from gsf_eval.iou import MAX_VERTICES, bev_iou_pair, iou_3d_pair
from gsf_eval.matches import FALSE_POSITIVE, IGNORED, OUTSIDE, TRUE_POSITIVE, Matches


@numba.njit(parallel=True, cache=True)
def _match_groups(
    pred_start: np.ndarray,
    gt_lo: np.ndarray,
    gt_hi: np.ndarray,
    pred: np.ndarray,
    gt: np.ndarray,
    gt_counted: np.ndarray,
    threshold: float,
    three_d: bool,
    status: np.ndarray,
    matched: np.ndarray,
    matched_iou: np.ndarray,
) -> None:
    for k in numba.prange(len(gt_lo)):
        lo = gt_lo[k]
        hi = gt_hi[k]
        scratch = np.empty((3, MAX_VERTICES, 2))
        taken = np.zeros(max(hi - lo, 1), dtype=np.bool_)
        for i in range(pred_start[k], pred_start[k + 1]):
            best = -1
            best_iou = -1.0
            hits_ignored = False
            for j in range(lo, hi):
                counted = gt_counted[j]
                # an iou that cannot change the outcome is not computed
                if (counted and taken[j - lo]) or (not counted and (hits_ignored or best >= 0)):
                    continue
                if three_d:
                    iou = iou_3d_pair(pred[i], gt[j], scratch)
                else:
                    iou = bev_iou_pair(
                        pred[i, 0], pred[i, 1], pred[i, 2], pred[i, 3], pred[i, 4],
                        gt[j, 0], gt[j, 1], gt[j, 2], gt[j, 3], gt[j, 4],
                        scratch,
                    )  # fmt: skip
                if iou >= threshold:
                    if counted:
                        if iou > best_iou:
                            best = j
                            best_iou = iou
                    else:
                        hits_ignored = True
            if best >= 0:
                taken[best - lo] = True
                status[i] = TRUE_POSITIVE
                matched[i] = best
                matched_iou[i] = best_iou
            elif hits_ignored:
                status[i] = IGNORED
            else:
                status[i] = FALSE_POSITIVE


def _geometry(boxes: BoxArrays, rows: np.ndarray, three_d: bool) -> np.ndarray:
    """(K, 5) x, y, length, width, yaw of `rows`; (K, 7) x, y, z, length, width, height, yaw
    for 3D IoU."""
    if not three_d:
        columns = [boxes.x, boxes.y, boxes.length, boxes.width, boxes.yaw]
    elif boxes.z is None or boxes.height is None:
        raise ValueError("3D IoU needs the boxes' z and height; load them with the boxes")
    else:
        columns = [boxes.x, boxes.y, boxes.z, boxes.length, boxes.width, boxes.height, boxes.yaw]
    return np.stack([c[rows] for c in columns], axis=1)


def match_detections(
    gt: BoxArrays,
    gt_class: np.ndarray,
    gt_counted: np.ndarray,
    pred: BoxArrays,
    pred_class: np.ndarray,
    score: np.ndarray,
    pred_inside: np.ndarray,
    iou_threshold: float,
    *,
    three_d: bool = False,
) -> Matches:
    """Match every detection, all frames and classes at once.

    gt_class, pred_class: (N,), (P,) int64 class codes shared by both sides; gt_counted: (N,)
    bool, False for ignored ground truth; score: (P,) float64; pred_inside: (P,) bool, False
    for detections centred outside the evaluated region (those that match nothing become
    OUTSIDE rather than false positives); iou_threshold in (0, 1]. three_d: match on the 3D
    IoU of boxes rotated about z (`gsf_eval.iou.iou_3d_pair`) instead of the BEV IoU; the
    boxes need z and height.
    """
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold}")
    num_pred = len(pred)
    status = np.full(num_pred, FALSE_POSITIVE, dtype=np.int8)
    gt_index = np.full(num_pred, -1, dtype=np.int64)
    iou = np.zeros(num_pred)
    if num_pred == 0:
        return Matches(status=status, gt_index=gt_index, iou=iou)

    num_classes = int(max(gt_class.max(initial=0), pred_class.max(initial=0))) + 1
    gt_group = gt.frame * num_classes + gt_class
    gt_order = np.argsort(gt_group, kind="stable")
    gt_group_sorted = gt_group[gt_order]
    pred_group = pred.frame * num_classes + pred_class
    # (group, -score, file order): the order in which detections claim boxes
    pred_order = np.lexsort((np.arange(num_pred), -score, pred_group))
    pred_group_sorted = pred.frame[pred_order] * num_classes + pred_class[pred_order]
    boundaries = np.flatnonzero(np.diff(pred_group_sorted)) + 1
    pred_start = np.concatenate([[0], boundaries, [len(pred_order)]]).astype(np.int64)
    groups = pred_group_sorted[pred_start[:-1]]
    gt_lo = np.searchsorted(gt_group_sorted, groups, side="left").astype(np.int64)
    gt_hi = np.searchsorted(gt_group_sorted, groups, side="right").astype(np.int64)

    sorted_status = np.empty(len(pred_order), dtype=np.int8)
    sorted_match = np.full(len(pred_order), -1, dtype=np.int64)
    sorted_iou = np.zeros(len(pred_order))
    _match_groups(
        pred_start,
        gt_lo,
        gt_hi,
        _geometry(pred, pred_order, three_d),
        _geometry(gt, gt_order, three_d),
        np.ascontiguousarray(gt_counted[gt_order], dtype=np.bool_),
        float(iou_threshold),
        bool(three_d),
        sorted_status,
        sorted_match,
        sorted_iou,
    )
    status[pred_order] = sorted_status
    status[(status == FALSE_POSITIVE) & ~np.asarray(pred_inside, dtype=bool)] = OUTSIDE
    hit = sorted_match >= 0
    gt_index[pred_order[hit]] = gt_order[sorted_match[hit]]
    iou[pred_order] = sorted_iou
    return Matches(status=status, gt_index=gt_index, iou=iou)
