"""The nuScenes detection protocol: mAP over centre-distance thresholds, TP errors and NDS.

Computed as nuscenes-devkit (`nuscenes.eval.detection`) computes them, step for step:

- classes and ranges: gsf categories map to the challenge's classes (`classes.py`); ground
  truth and detections of a class count only within its range of the ego (car 50 m ...),
  measured in the xy plane of the global frame as the devkit does (world_from_ego; a bare
  boxes table without poses is scored in the ego frame). Ground truth with no LiDAR point in
  it is removed (`num_lidar_points == 0`), as the devkit removes boxes without points. gsf's
  `valid` flag plays no part: the devkit has no ignore flag.
- matching (`accumulate`): detections of a class in descending score (ties: the later one in
  the results first, as the devkit's sort leaves them), each taking the nearest not-yet-taken
  ground truth of its frame by xy centre distance (ties: the earlier box) when that distance is
  strictly below the threshold (0.5, 1, 2, 4 m).
- precision is interpolated at 101 recalls (numpy's `interp`, 0 beyond the highest recall);
  AP (`calc_ap`) is the mean of max(precision - 0.1, 0) above recall 0.1, over 0.9.
- TP errors (`calc_tp`) at 2 m: translation (xy centre distance), scale (1 - IoU of the sizes
  aligned) and orientation (smallest yaw difference; period pi for barriers, none for traffic
  cones), each a running mean over the matches interpolated by confidence and averaged from
  recall 0.1 to the highest recall reached; 1 for a class without a match.
- mAP averages the classes that have ground truth in the evaluated frames (the devkit's run
  with its class ranges restricted to those classes; its challenge configuration averages all
  ten). gsf datasets carry no velocities or attributes, so mAVE and mAAE are absent and NDS
  takes both errors as 1 (as the devkit does for boxes without them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from gsf_eval.ground_truth import GroundTruth
from gsf_eval.predictions import Predictions
from gsf_eval.protocols.classes import NUSCENES_CLASS_RANGE, class_codes, nuscenes_class
from gsf_eval.protocols.frame_boxes import GlobalBoxes, global_boxes, needs

NELEM = 101  # recall samples, 0 to 1
TP_METRICS = ("trans_err", "scale_err", "orient_err")
ABSENT_TP_METRICS = ("vel_err", "attr_err")


@dataclass(frozen=True)
class NuScenesConfig:
    """The devkit's DetectionConfig (detection_cvpr_2019): ranges in metres, thresholds in
    metres of xy centre distance, the TP-error threshold, the clipped recall and precision and
    the weight of mAP in NDS."""

    class_range: Mapping[str, float] = field(default_factory=lambda: dict(NUSCENES_CLASS_RANGE))
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    mean_ap_weight: float = 5.0


@dataclass(frozen=True, eq=False)
class MetricData:
    """The devkit's DetectionMetricData: (101,) recall, precision, confidence and the three
    TP errors, all as functions of the 101 sampled recalls."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    errors: dict[str, np.ndarray]

    @staticmethod
    def no_predictions() -> MetricData:
        ones = np.ones(NELEM)
        return MetricData(
            recall=np.linspace(0, 1, NELEM),
            precision=np.zeros(NELEM),
            confidence=np.zeros(NELEM),
            errors={name: ones for name in TP_METRICS},
        )

    @property
    def max_recall_ind(self) -> int:
        nonzero = np.flatnonzero(self.confidence)
        return int(nonzero[-1]) if len(nonzero) else 0


@dataclass(frozen=True)
class NuScenesClass:
    """One class: AP per threshold (keys as in `NuScenesConfig.dist_ths`), its mean, the
    three TP errors (None where undefined, e.g. traffic-cone orientation) and the counts."""

    name: str
    ap_by_threshold: dict[float, float]
    tp_errors: dict[str, float | None]
    num_gt: int
    num_pred: int

    @property
    def ap(self) -> float:
        return float(np.mean(list(self.ap_by_threshold.values())))


@dataclass(frozen=True)
class NuScenesMetrics:
    """The protocol's results; `headline` is the headline category's class (None when it has
    no nuScenes class or no ground truth). Figures are None where undefined."""

    per_class: tuple[NuScenesClass, ...]
    headline: NuScenesClass | None
    headline_category: str
    config: NuScenesConfig
    frame: str  # "global" or "ego"
    notes: tuple[str, ...] = ()

    @property
    def mean_ap(self) -> float | None:
        return float(np.mean([c.ap for c in self.per_class])) if self.per_class else None

    def tp_error(self, name: str) -> float | None:
        values = [float(e) for c in self.per_class if (e := c.tp_errors[name]) is not None]
        return float(np.mean(values)) if values else None

    @property
    def nds(self) -> float | None:
        """(weight * mAP + sum of max(1 - error, 0) over the five TP errors) / (weight + 5),
        the velocity and attribute errors taken as 1."""
        errors = [self.tp_error(name) for name in TP_METRICS]
        if self.mean_ap is None or any(e is None for e in errors):
            return None
        scores = sum(max(0.0, 1.0 - float(e)) for e in errors if e is not None)
        weight = self.config.mean_ap_weight
        return (weight * self.mean_ap + scores) / (weight + len(TP_METRICS) + 2)

    name = "nuscenes"
    title = "nuScenes"

    def headline_figures(self) -> list[tuple[str, float | None]]:
        """What a comparison shows per run: NDS and mAP."""
        return [("NDS", self.nds), ("mAP", self.mean_ap)]

    def ap_at(self, threshold: float) -> float | None:
        if not self.per_class:
            return None
        return float(np.mean([c.ap_by_threshold[threshold] for c in self.per_class]))

    def to_json(self) -> dict[str, Any]:
        head = self.headline
        return {
            "category": self.headline_category,
            "class": None if head is None else head.name,
            "ap": None if head is None else head.ap,
            "mAP": self.mean_ap,
            "NDS": self.nds,
            "mATE": self.tp_error("trans_err"),
            "mASE": self.tp_error("scale_err"),
            "mAOE": self.tp_error("orient_err"),
            "mAVE": None,
            "mAAE": None,
            "ap_by_threshold": {_key(t): self.ap_at(t) for t in self.config.dist_ths},
            "classes": [c.name for c in self.per_class],
            "frame": self.frame,
            "per_class": {
                c.name: {
                    "ap": c.ap,
                    "ap_by_threshold": {_key(t): v for t, v in c.ap_by_threshold.items()},
                    "ate": c.tp_errors["trans_err"],
                    "ase": c.tp_errors["scale_err"],
                    "aoe": c.tp_errors["orient_err"],
                    "num_gt": c.num_gt,
                    "num_pred": c.num_pred,
                }
                for c in self.per_class
            },
            "notes": list(self.notes),
        }


def _key(threshold: float) -> str:
    return f"{threshold:.1f}"


def evaluate_nuscenes(
    gt: GroundTruth,
    pred: Predictions,
    headline_category: str = "car",
    config: NuScenesConfig | None = None,
) -> NuScenesMetrics:
    """Score `pred` against `gt` by the nuScenes protocol (module docstring)."""
    config = config or NuScenesConfig()
    needs(gt, pred, "the nuScenes protocol")
    classes = tuple(config.class_range)
    gt_boxes = global_boxes(
        gt.boxes, gt.world_from_ego, class_codes(gt.boxes.category, classes, "nuscenes")
    )
    pred_boxes = global_boxes(
        pred.boxes, gt.world_from_ego, class_codes(pred.boxes.category, classes, "nuscenes")
    )
    limit = np.array([config.class_range[c] for c in classes] + [-np.inf])
    assert gt.num_points is not None
    gt_kept = (gt_boxes.ego_dist < limit[gt_boxes.cls]) & (gt.num_points != 0)
    pred_kept = pred_boxes.ego_dist < limit[pred_boxes.cls]
    position = _results_order(pred.boxes.frame, len(gt.frames))

    per_class = []
    for code, name in enumerate(classes):
        gt_rows = np.flatnonzero(gt_kept & (gt_boxes.cls == code))
        if len(gt_rows) == 0:
            continue
        rows = np.flatnonzero(pred_kept & (pred_boxes.cls == code))
        # the devkit's sort: descending score, equal scores the later result first
        order = rows[np.lexsort((-position[rows], -pred.score[rows]))]
        claims = Claims.of(gt_boxes.take(gt_rows), pred_boxes.take(order), pred.score[order])
        period = np.pi if name == "barrier" else 2 * np.pi
        thresholds = tuple(dict.fromkeys((*config.dist_ths, config.dist_th_tp)))
        data = {th: accumulate(claims, m, period) for th, m in claims.matches(thresholds).items()}
        aps = {
            th: calc_ap(data[th], config.min_recall, config.min_precision) for th in config.dist_ths
        }
        tp_md = data[config.dist_th_tp]
        errors: dict[str, float | None] = {
            metric: None if _undefined(name, metric) else calc_tp(tp_md, config.min_recall, metric)
            for metric in TP_METRICS
        }
        per_class.append(NuScenesClass(name, aps, errors, num_gt=len(gt_rows), num_pred=len(rows)))

    wanted = nuscenes_class(headline_category)
    headline = next((c for c in per_class if c.name == wanted), None)
    notes = [
        "mAVE and mAAE are absent (gsf datasets carry no velocities or attributes); NDS takes "
        "both errors as 1.",
        f"mAP averages the {len(per_class)} nuScenes classes with ground truth here "
        f"({', '.join(c.name for c in per_class) or 'none'}); the devkit's challenge "
        "configuration averages all ten.",
    ]
    if gt.world_from_ego is None:
        notes.append("no ego poses (a bare boxes table): ranges and distances in the ego frame.")
    return NuScenesMetrics(
        per_class=tuple(per_class),
        headline=headline,
        headline_category=headline_category,
        config=config,
        frame="ego" if gt.world_from_ego is None else "global",
        notes=tuple(notes),
    )


def _undefined(name: str, metric: str) -> bool:
    """TP errors the devkit leaves out of a class (NaN there)."""
    if name == "traffic_cone":
        return metric == "orient_err"
    return False


def _results_order(frame: np.ndarray, num_frames: int) -> np.ndarray:
    """(P,) position of each detection in the devkit's list of all results: grouped by frame
    in order of each frame's first detection, the file's order within a frame."""
    if len(frame) == 0:
        return np.zeros(0, dtype=np.int64)
    frames, first = np.unique(frame, return_index=True)
    rank = np.zeros(num_frames, dtype=np.int64)
    rank[frames] = np.argsort(np.argsort(first))
    listed = np.lexsort((np.arange(len(frame)), rank[frame]))
    position = np.empty(len(frame), dtype=np.int64)
    position[listed] = np.arange(len(frame))
    return position


@numba.njit(cache=True)
def _match_by_centre(
    pred_xy: np.ndarray,
    gt_xy: np.ndarray,
    gt_lo: np.ndarray,
    gt_hi: np.ndarray,
    thresholds: np.ndarray,
) -> np.ndarray:
    """(T, P) for detections in claiming order, the ground-truth row each takes at each of
    the T thresholds (-1: none). One pass: each distance is computed once for all of them."""
    num_th = len(thresholds)
    taken = np.zeros((num_th, len(gt_xy)), dtype=np.bool_)
    match = np.full((num_th, len(pred_xy)), -1, dtype=np.int64)
    best = np.empty(num_th, dtype=np.int64)
    best_d = np.empty(num_th)
    for i in range(len(pred_xy)):
        best[:] = -1
        best_d[:] = np.inf
        for j in range(gt_lo[i], gt_hi[i]):
            d = np.sqrt((pred_xy[i, 0] - gt_xy[j, 0]) ** 2 + (pred_xy[i, 1] - gt_xy[j, 1]) ** 2)
            for t in range(num_th):
                if not taken[t, j] and d < best_d[t]:
                    best_d[t] = d
                    best[t] = j
        for t in range(num_th):
            if best[t] >= 0 and best_d[t] < thresholds[t]:
                taken[t, best[t]] = True
                match[t, i] = best[t]
    return match


@dataclass(frozen=True, eq=False)
class Claims:
    """One class's boxes laid out for matching at any threshold.

    gt: its ground truth grouped by frame (the dataset's order within a frame); pred: its
    detections in claiming order, score (P,) theirs; gt_lo, gt_hi: (P,) the ground-truth rows
    of each detection's frame.
    """

    gt: GlobalBoxes
    pred: GlobalBoxes
    score: np.ndarray
    gt_lo: np.ndarray
    gt_hi: np.ndarray

    def matches(self, thresholds: tuple[float, ...]) -> dict[float, np.ndarray]:
        """{threshold: (P,) the ground-truth row each detection takes (-1: none)}."""
        found = _match_by_centre(
            self.pred.xy, self.gt.xy, self.gt_lo, self.gt_hi, np.asarray(thresholds, float)
        )
        return {th: found[k] for k, th in enumerate(thresholds)}

    @staticmethod
    def of(gt: GlobalBoxes, pred: GlobalBoxes, score: np.ndarray) -> Claims:
        """gt in the dataset's row order; pred (P,) in claiming order with (P,) scores."""
        grouped = gt.take(np.argsort(gt.frame, kind="stable"))
        return Claims(
            gt=grouped,
            pred=pred,
            score=score,
            gt_lo=np.searchsorted(grouped.frame, pred.frame, side="left"),
            gt_hi=np.searchsorted(grouped.frame, pred.frame, side="right"),
        )


def accumulate(claims: Claims, match: np.ndarray, period: float) -> MetricData:
    """The devkit's `accumulate` for one class, from `Claims.matches` at one threshold."""
    gt_sorted, pred, score = claims.gt, claims.pred, claims.score
    is_tp = match >= 0
    if not is_tp.any():
        return MetricData.no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    precision = tp / (fp + tp)
    recall = tp / float(len(gt_sorted))
    samples = np.linspace(0, 1, NELEM)
    precision = np.interp(samples, recall, precision, right=0)
    confidence = np.interp(samples, recall, score, right=0)

    matched = gt_sorted.take(match[is_tp])
    mine = pred.take(np.flatnonzero(is_tp))
    raw = {
        "trans_err": np.linalg.norm(mine.xy - matched.xy, axis=1),
        "scale_err": 1.0 - _aligned_iou(matched.size, mine.size),
        "orient_err": np.abs(_angle_diff(matched.yaw, mine.yaw, period)),
    }
    match_conf = score[is_tp]
    errors = {}
    for name, values in raw.items():
        running = np.cumsum(values) / np.arange(1, len(values) + 1)
        # interpolated by confidence, ascending for numpy
        errors[name] = np.interp(confidence[::-1], match_conf[::-1], running[::-1])[::-1]
    return MetricData(samples, precision, confidence, errors)


def calc_ap(md: MetricData, min_recall: float, min_precision: float) -> float:
    """Mean of the precision above min_recall, less min_precision and clipped at 0, rescaled."""
    precision = md.precision[round(100 * min_recall) + 1 :] - min_precision
    precision[precision < 0] = 0
    return float(np.mean(precision)) / (1.0 - min_precision)


def calc_tp(md: MetricData, min_recall: float, metric: str) -> float:
    """Mean TP error from just above min_recall to the highest recall reached (1 if below)."""
    first = round(100 * min_recall) + 1
    last = md.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(md.errors[metric][first : last + 1]))


def _aligned_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) IoU of (K, 3) sizes placed with one centre and one orientation."""
    inter = np.prod(np.minimum(a, b), axis=1)
    return np.asarray(inter / (np.prod(a, axis=1) + np.prod(b, axis=1) - inter))


def _angle_diff(x: np.ndarray, y: np.ndarray, period: float) -> np.ndarray:
    """Signed smallest difference x - y under `period`, in (-pi, pi]."""
    diff = (x - y + period / 2) % period - period / 2
    return np.asarray(np.where(diff > np.pi, diff - 2 * np.pi, diff))
