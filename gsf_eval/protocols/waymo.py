"""The Waymo Open Dataset detection protocol: AP and APH at LEVEL_1 and LEVEL_2, by range.

Definitions (docs/evaluation.md#waymo), as Waymo's detection metrics state them:

- classes: vehicle, pedestrian, cyclist (`classes.py`), matched at IoU 0.7, 0.5 and 0.5;
  3D IoU of boxes rotated about z by default, BEV IoU when asked (`iou="bev"`).
- difficulty from the LiDAR points in the ground-truth box: LEVEL_2 with 5 points or fewer,
  LEVEL_1 with more; a box without any point is ignored at both levels. LEVEL_1 evaluation
  ignores LEVEL_2 boxes; LEVEL_2 evaluation counts both. An ignored box absorbs the detections
  that match it (neither true nor false positives), as gsf's own matching does.
- range breakdown: 0-30, 30-50 and 50+ m, the box centre's ground-plane distance from the ego
  origin, from the one matching of each level as gsf's distance rings are: a shell counts its
  ground truth, the true positives of that ground truth and the false positives centred in it.
- APH weights each true positive by its heading accuracy 1 - |dyaw| / pi, dyaw the yaw
  difference wrapped to [-pi, pi] (a box turned by pi scores 0), in precision and recall.
- recall sampling: precision and recall are taken at Waymo's standard 101 score cutoffs 0,
  0.01, ..., 1 (detections scoring at least the cutoff); AP is the area under the
  max-precision-to-the-right envelope of those points, from recall 0.

Three choices differ from Waymo's C++ and are stated here: matching is gsf's greedy
score-ordered matching run once per level (Waymo runs a Hungarian assignment at each cutoff;
the two agree unless detections compete for one box at close IoU), a range shell is cut from
that matching rather than matched again, and gaps between recall points are not filled
(Waymo's `max_recall_delta`). Scores outside [0, 1] are clipped by the
cutoffs: above 1 they pass every cutoff, below 0 none.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from gsf_data.geometry.se3 import wrap_angle
from gsf_eval.box_table import BoxArrays
from gsf_eval.ground_truth import GroundTruth
from gsf_eval.matches import FALSE_POSITIVE, TRUE_POSITIVE
from gsf_eval.matching import match_detections
from gsf_eval.predictions import Predictions
from gsf_eval.protocols.classes import (
    WAYMO_CLASSES,
    WAYMO_IOU_THRESHOLD,
    class_codes,
    waymo_class,
)
from gsf_eval.protocols.frame_boxes import needs

IoUKind = Literal["3d", "bev"]
LEVELS = ("L1", "L2")
SCORE_CUTOFFS = np.arange(101) / 100  # k / 100 exactly as the literals: a score of 0.3 reaches 0.3


@dataclass(frozen=True)
class WaymoConfig:
    """iou: "3d" or "bev"; iou_threshold per class; l2_max_points: the most LiDAR points a
    LEVEL_2 box has; range_edges: metres, the breakdown shells (the last one open)."""

    iou: IoUKind = "3d"
    iou_threshold: Mapping[str, float] = field(default_factory=lambda: dict(WAYMO_IOU_THRESHOLD))
    l2_max_points: int = 5
    range_edges: tuple[float, ...] = (0.0, 30.0, 50.0)


@dataclass(frozen=True)
class LevelMetrics:
    """AP and APH in [0, 1] (None without counted ground truth) at one level and region."""

    ap: float | None
    aph: float | None
    num_gt: int
    num_tp: int
    num_fp: int

    def to_json(self) -> dict[str, Any]:
        return {
            "ap": self.ap,
            "aph": self.aph,
            "num_gt": self.num_gt,
            "num_tp": self.num_tp,
            "num_fp": self.num_fp,
        }


@dataclass(frozen=True)
class WaymoClass:
    """One class: its metrics per level overall and per range shell (labels like "0-30")."""

    name: str
    levels: dict[str, LevelMetrics]
    by_range: dict[str, dict[str, LevelMetrics]]

    def to_json(self) -> dict[str, Any]:
        return {
            **{level: m.to_json() for level, m in self.levels.items()},
            "by_range": {
                shell: {level: m.to_json() for level, m in levels.items()}
                for shell, levels in self.by_range.items()
            },
        }


@dataclass(frozen=True)
class WaymoMetrics:
    """The protocol's results; headline: the headline category's class, None without one."""

    per_class: tuple[WaymoClass, ...]
    headline: WaymoClass | None
    headline_category: str
    config: WaymoConfig
    notes: tuple[str, ...] = ()

    name = "waymo"
    title = "Waymo"

    def headline_figures(self) -> list[tuple[str, float | None]]:
        """What a comparison shows per run: the headline class's AP and APH per level."""
        head = self.headline
        return [
            (f"{level} {key.upper()}", None if head is None else getattr(head.levels[level], key))
            for level in LEVELS
            for key in ("ap", "aph")
        ]

    def mean(self, level: str, key: str) -> float | None:
        """mAP or mAPH (key "ap" or "aph") over the classes with ground truth at `level`."""
        values = [
            float(v) for c in self.per_class if (v := getattr(c.levels[level], key)) is not None
        ]
        return float(np.mean(values)) if values else None

    def to_json(self) -> dict[str, Any]:
        head = self.headline
        empty = {"ap": None, "aph": None, "num_gt": 0, "num_tp": 0, "num_fp": 0}
        return {
            "category": self.headline_category,
            "class": None if head is None else head.name,
            **{level: head.levels[level].to_json() if head else empty for level in LEVELS},
            "by_range": {} if head is None else head.to_json()["by_range"],
            "mean": {
                level: {"ap": self.mean(level, "ap"), "aph": self.mean(level, "aph")}
                for level in LEVELS
            },
            "iou": self.config.iou,
            "iou_threshold": dict(self.config.iou_threshold),
            "l2_max_points": self.config.l2_max_points,
            "score_cutoffs": len(SCORE_CUTOFFS),
            "per_class": {c.name: c.to_json() for c in self.per_class},
            "notes": list(self.notes),
        }


def range_labels(edges: tuple[float, ...]) -> list[str]:
    """Shell labels: "0-30", "30-50", "50+" for edges (0, 30, 50)."""
    labels = [f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(edges)]
    return [*labels, f"{edges[-1]:g}+"]


def evaluate_waymo(
    gt: GroundTruth,
    pred: Predictions,
    headline_category: str = "car",
    config: WaymoConfig | None = None,
) -> WaymoMetrics:
    """Score `pred` against `gt` by the Waymo protocol (module docstring)."""
    config = config or WaymoConfig()
    needs(gt, pred, "the Waymo protocol")
    assert gt.num_points is not None
    gt_cls = class_codes(gt.boxes.category, WAYMO_CLASSES, "waymo")
    pred_cls = class_codes(pred.boxes.category, WAYMO_CLASSES, "waymo")
    gt_range = np.hypot(gt.boxes.x, gt.boxes.y)
    pred_range = np.hypot(pred.boxes.x, pred.boxes.y)
    edges = (*config.range_edges, np.inf)
    shells = list(zip(range_labels(config.range_edges), edges[:-1], edges[1:], strict=True))
    at_level = {
        "L1": gt.num_points > config.l2_max_points,
        "L2": gt.num_points > 0,
    }
    per_class = []
    for code, name in enumerate(WAYMO_CLASSES):
        gt_rows = np.flatnonzero(gt_cls == code)
        rows = np.flatnonzero(pred_cls == code)
        if len(gt_rows) == 0 and len(rows) == 0:
            continue
        scorer = _ClassScorer(
            gt=gt.boxes.take(gt_rows),
            pred=pred.boxes.take(rows),
            score=pred.score[rows],
            threshold=config.iou_threshold[name],
            three_d=config.iou == "3d",
        )
        matched = {level: scorer.match(at_level[level][gt_rows]) for level in LEVELS}
        levels = {level: scorer.metrics(matched[level]) for level in LEVELS}
        by_range = {}
        for label, lo, hi in shells:
            shell_gt = (gt_range[gt_rows] >= lo) & (gt_range[gt_rows] < hi)
            shell_pred = (pred_range[rows] >= lo) & (pred_range[rows] < hi)
            by_range[label] = {
                level: scorer.metrics(matched[level], shell_gt, shell_pred) for level in LEVELS
            }
        per_class.append(WaymoClass(name, levels, by_range))

    wanted = waymo_class(headline_category)
    notes = []
    if len(pred) and (pred.score.min() < 0 or pred.score.max() > 1):
        notes.append(
            f"scores outside [0, 1] (from {pred.score.min():.3g} to {pred.score.max():.3g}): "
            "the 101 cutoffs clip them"
        )
    return WaymoMetrics(
        per_class=tuple(per_class),
        headline=next((c for c in per_class if c.name == wanted), None),
        headline_category=headline_category,
        config=config,
        notes=tuple(notes),
    )


def heading_accuracy(gt_yaw: np.ndarray, pred_yaw: np.ndarray) -> np.ndarray:
    """(K,) 1 - |dyaw| / pi in [0, 1], dyaw wrapped to [-pi, pi]."""
    return np.asarray(1.0 - np.abs(wrap_angle(pred_yaw - gt_yaw)) / np.pi)


@dataclass(frozen=True, eq=False)
class _LevelMatch:
    """One level's matching: counted (N,) ground truth; status (P,) as in
    `gsf_eval.matches`; gt_index (P,) the matched box (-1: none); credit (P,) each true
    positive's heading accuracy (0 otherwise)."""

    counted: np.ndarray
    status: np.ndarray
    gt_index: np.ndarray
    credit: np.ndarray


@dataclass(frozen=True, eq=False)
class _ClassScorer:
    """One class's boxes and detections: matched once per level, scored overall and in any
    range shell from that matching."""

    gt: BoxArrays
    pred: BoxArrays
    score: np.ndarray
    threshold: float
    three_d: bool

    def match(self, counted: np.ndarray) -> _LevelMatch:
        """Match every detection with (N,) `counted` ground truth (the rest ignored)."""
        matches = match_detections(
            self.gt,
            np.zeros(len(self.gt), dtype=np.int64),
            counted,
            self.pred,
            np.zeros(len(self.pred), dtype=np.int64),
            self.score,
            np.ones(len(self.pred), dtype=bool),
            self.threshold,
            three_d=self.three_d,
        )
        tp = np.flatnonzero(matches.status == TRUE_POSITIVE)
        credit = np.zeros(len(self.pred))
        credit[tp] = heading_accuracy(self.gt.yaw[matches.gt_index[tp]], self.pred.yaw[tp])
        return _LevelMatch(counted, matches.status, matches.gt_index, credit)

    def metrics(
        self,
        m: _LevelMatch,
        gt_in: np.ndarray | None = None,
        pred_in: np.ndarray | None = None,
    ) -> LevelMetrics:
        """AP and APH overall, or in a shell holding (N,) `gt_in` boxes and (P,) `pred_in`
        detection centres: a true positive counts in its box's shell, a false positive in
        its own."""
        counted = m.counted if gt_in is None else m.counted & gt_in
        is_tp = m.status == TRUE_POSITIVE
        is_fp = m.status == FALSE_POSITIVE
        if gt_in is not None and pred_in is not None:
            is_tp &= gt_in[np.maximum(m.gt_index, 0)]
            is_fp &= pred_in
        scored = is_tp | is_fp
        num_gt = int(counted.sum())
        ap = aph = None
        if num_gt:
            bins = cutoff_bins(self.score[scored])
            ap = cutoff_ap(bins, is_tp[scored].astype(float), num_gt)
            aph = cutoff_ap(bins, m.credit[scored], num_gt)
        return LevelMetrics(
            ap=ap, aph=aph, num_gt=num_gt, num_tp=int(is_tp.sum()), num_fp=int(is_fp.sum())
        )


def cutoff_bins(score: np.ndarray) -> np.ndarray:
    """(P,) int64 how many of the 101 score cutoffs each score reaches (score >= cutoff)."""
    return np.asarray(np.searchsorted(SCORE_CUTOFFS, score, side="right"), dtype=np.int64)


def cutoff_ap(bins: np.ndarray, credit: np.ndarray, num_gt: int) -> float:
    """AP from precision and recall at the 101 score cutoffs.

    bins: (P,) `cutoff_bins` of the scored detections; credit: (P,) what each true positive
    earns (1 for AP, its heading accuracy for APH; 0 for false positives); num_gt > 0.
    """
    slots = len(SCORE_CUTOFFS) + 1
    # detections reaching cutoff k are those with bin > k: suffix sums over the bins
    earned = np.cumsum(np.bincount(bins, weights=credit, minlength=slots)[::-1])[::-1][1:]
    count = np.cumsum(np.bincount(bins, minlength=slots)[::-1])[::-1][1:]
    precision = np.where(count > 0, earned / np.maximum(count, 1), 0.0)
    recall = earned / num_gt
    # recall falls as the cutoff rises: reversed, the points run in rising recall
    recall, precision = recall[::-1], precision[::-1]
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(recall, prepend=0.0)
    return float(np.sum(steps * envelope))
