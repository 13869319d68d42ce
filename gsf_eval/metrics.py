"""The results of an evaluation, and their JSON form (`metrics.json`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from gsf_eval.average_precision import PrecisionRecall
from gsf_eval.settings import CONFIDENCE, EvalSettings

if TYPE_CHECKING:  # the protocols' modules load only when a protocol is scored, outcomes
    # (pyarrow.compute, the dataset reader) where the matching ran
    from gsf_eval.outcomes import BoxOutcomes
    from gsf_eval.protocols.select import ProtocolMetrics


@dataclass(frozen=True)
class BucketMetrics:
    """One distance ring [min_m, max_m) of one class.

    ap: in [0, 1], None without counted ground truth in the ring; num_gt: counted ground truth
    in the ring; num_tp: true positives whose ground truth is in it; num_fp: false positives
    centred in it; mean_depth_error_m: over those true positives (None without any);
    ap_interval: the bootstrap confidence interval of ap (`gsf_eval.bootstrap`), None when not
    computed or undefined.
    """

    min_m: float
    max_m: float
    ap: float | None
    num_gt: int
    num_tp: int
    num_fp: int
    mean_depth_error_m: float | None
    ap_interval: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "min_m": self.min_m,
            "max_m": self.max_m,
            "ap": self.ap,
            "ap_interval": None if self.ap_interval is None else list(self.ap_interval),
            "num_gt": self.num_gt,
            "num_tp": self.num_tp,
            "num_fp": self.num_fp,
            "mean_depth_error_m": self.mean_depth_error_m,
        }


@dataclass(frozen=True)
class ClassMetrics:
    """Every figure of one class.

    ap: in [0, 1], None without counted ground truth. num_gt: counted ground truth;
    num_gt_ignored: invalid or outside the region. num_pred: detections of the class;
    num_tp + num_fp + num_pred_ignored + num_pred_outside = num_pred, where ignored ones
    matched ignored ground truth and outside ones were centred outside the region.
    curve: the precision-recall curve behind ap. ap_interval: its bootstrap confidence
    interval; ap_samples: (R,) the AP of each bootstrap resample (NaN without ground truth),
    None when not computed.
    """

    category: str
    ap: float | None
    mean_depth_error_m: float | None
    num_gt: int
    num_gt_ignored: int
    num_pred: int
    num_tp: int
    num_fp: int
    num_pred_ignored: int
    num_pred_outside: int
    ap_by_distance: tuple[BucketMetrics, ...]
    curve: PrecisionRecall = field(compare=False, repr=False)
    ap_interval: tuple[float, float] | None = None
    ap_samples: np.ndarray | None = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "category": self.category,
            "ap": self.ap,
            "ap_interval": None if self.ap_interval is None else list(self.ap_interval),
            "mean_depth_error_m": self.mean_depth_error_m,
            "num_gt": self.num_gt,
            "num_gt_ignored": self.num_gt_ignored,
            "num_pred": self.num_pred,
            "num_tp": self.num_tp,
            "num_fp": self.num_fp,
            "num_pred_ignored": self.num_pred_ignored,
            "num_pred_outside": self.num_pred_outside,
            "ap_by_distance": [b.to_json() for b in self.ap_by_distance],
        }


@dataclass(frozen=True)
class Evaluation:
    """An evaluation: the headline class's metrics, every class's, and what was measured.

    per_class: every class present in the ground truth or the detections, by name order.
    ground_truth, predictions: where they came from; num_frames: frames evaluated;
    frames_digest: sha256 of their keys in order (runs with one digest resample alike).
    warnings: things a reader must know (no detections, no ground truth of the class ...).
    protocols: the benchmark protocols' results by name ("nuscenes", "waymo"), each also an
    object of metrics.json under its name. outcomes: what became of every box (matches.parquet,
    the report's gallery).
    """

    settings: EvalSettings
    headline: ClassMetrics
    per_class: tuple[ClassMetrics, ...]
    num_frames: int
    ground_truth: str
    predictions: str
    warnings: tuple[str, ...] = ()
    frames_digest: str = ""  # of the evaluated frame keys, in order: resamples pair across runs
    protocols: Mapping[str, ProtocolMetrics] = field(default_factory=dict)
    outcomes: BoxOutcomes | None = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        """The metrics.json object; AP and depth error null where undefined."""
        head = self.headline.to_json()
        data: dict[str, Any] = {
            "ap": head.pop("ap"),
            "mean_depth_error_m": head.pop("mean_depth_error_m"),
            "num_gt": head.pop("num_gt"),
            "num_pred": head.pop("num_pred"),
            "num_tp": head.pop("num_tp"),
            "iou_threshold": self.settings.iou_threshold,
            "ap_style": self.settings.ap_style,
            "ap_by_distance": head.pop("ap_by_distance"),
            **head,
            "per_class": {m.category: _class_json(m) for m in self.per_class},
            "num_frames": self.num_frames,
            "settings": self.settings.to_json(),
            "ground_truth": self.ground_truth,
            "predictions": self.predictions,
            "warnings": list(self.warnings),
        }
        if self.headline.ap_samples is not None:
            # the resampled APs themselves, so that runs scored on the same frames with the
            # same seed can be compared resample by resample (paired differences)
            data["bootstrap"] = {
                "resamples": len(self.headline.ap_samples),
                "seed": self.settings.bootstrap_seed,
                "confidence": CONFIDENCE,
                "num_frames": self.num_frames,
                "frames_digest": self.frames_digest,
                "ap_samples": [float(v) for v in self.headline.ap_samples],
            }
        for name, result in self.protocols.items():
            data[name] = result.to_json()
        finite: dict[str, Any] = _finite(data)
        return finite


def _class_json(metrics: ClassMetrics) -> dict[str, Any]:
    data = metrics.to_json()
    del data["category"]
    return data


def _finite(value: Any) -> Any:
    """JSON has no NaN: any non-finite float becomes null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
