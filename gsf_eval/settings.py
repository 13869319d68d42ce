"""What an evaluation measures: class, IoU threshold, AP style, buckets, region, depth axis."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

from gsf_eval.average_precision import AP_STYLES, APStyle
from gsf_eval.errors import EvaluationError
from gsf_eval.protocols import PROTOCOLS

# the bootstrap intervals' confidence (gsf_eval/bootstrap.py), named in metrics.json
CONFIDENCE = 0.95


@dataclass(frozen=True)
class EvalSettings:
    """One evaluation's definitions (docs/evaluation.md).

    category: the headline class (per-class results cover every class present anyway).
    iou_threshold: BEV IoU a match needs, in (0, 1]. ap_style: one of AP_STYLES.
    bucket_width: metres per distance ring. max_range: metres; ground truth at or beyond it
    is ignored and detections centred there are dropped; None: no limit, rings up to the
    farthest counted ground truth. visible_in: cameras a box must be visible in (fraction >
    min_visible in each) and a detection's centre must project into. depth_axis: camera whose
    optical axis measures depth; None: ground-plane range from the ego origin. bootstrap:
    resamples of the frames behind every AP's confidence interval (0: none); bootstrap_seed:
    their seed (`gsf_eval.bootstrap`). protocols: the benchmark protocols scored, "gsf"
    (these definitions, always first) and any of "nuscenes", "waymo" (`gsf_eval.protocols`;
    their own class ranges, thresholds and difficulty, not the region above); waymo_iou: "3d"
    or "bev", the IoU the Waymo protocol matches on.
    """

    category: str = "car"
    iou_threshold: float = 0.5
    ap_style: APStyle = "all-points"
    bucket_width: float = 5.0
    max_range: float | None = None
    visible_in: tuple[str, ...] = ()
    min_visible: float = 0.0
    depth_axis: str | None = None
    bootstrap: int = 1000
    bootstrap_seed: int = 0
    protocols: tuple[str, ...] = ("gsf",)
    waymo_iou: Literal["3d", "bev"] = "3d"

    def __post_init__(self) -> None:
        unknown = [p for p in self.protocols if p not in PROTOCOLS]
        if unknown:
            raise EvaluationError(
                f"expected protocols among {list(PROTOCOLS)}, got {unknown}", field="protocol"
            )
        # gsf's own figures are metrics.json's top level: always there, always first
        chosen = ["gsf", *(p for p in PROTOCOLS if p != "gsf" and p in self.protocols)]
        object.__setattr__(self, "protocols", tuple(chosen))
        if self.waymo_iou not in ("3d", "bev"):
            raise EvaluationError(
                f"expected '3d' or 'bev', got {self.waymo_iou!r}", field="waymo_iou"
            )
        if self.bootstrap < 0 or self.bootstrap_seed < 0:
            raise EvaluationError(
                f"expected resamples and seed >= 0, got {self.bootstrap}, {self.bootstrap_seed}",
                field="bootstrap",
            )
        if not 0.0 < self.iou_threshold <= 1.0:
            raise EvaluationError(
                f"expected a value in (0, 1], got {self.iou_threshold}", field="iou_threshold"
            )
        if self.ap_style not in AP_STYLES:
            raise EvaluationError(
                f"expected one of {AP_STYLES}, got {self.ap_style}", field="ap_style"
            )
        if not (math.isfinite(self.bucket_width) and self.bucket_width > 0):
            raise EvaluationError(
                f"expected metres > 0, got {self.bucket_width}", field="bucket_width"
            )
        if self.max_range is not None and not (
            math.isfinite(self.max_range) and self.max_range > 0
        ):
            raise EvaluationError(f"expected metres > 0, got {self.max_range}", field="max_range")
        if not 0.0 <= self.min_visible < 1.0:
            raise EvaluationError(
                f"expected a value in [0, 1), got {self.min_visible}", field="min_visible"
            )
        object.__setattr__(self, "visible_in", tuple(self.visible_in))
        if len(set(self.visible_in)) != len(self.visible_in) or not all(self.visible_in):
            raise EvaluationError(
                f"expected distinct camera names, got {list(self.visible_in)}",
                field="visible_in",
            )

    @property
    def uses_protocol_columns(self) -> bool:
        """Whether a benchmark protocol needs z, height, point counts and poses."""
        return len(self.protocols) > 1

    @property
    def uses_cameras(self) -> bool:
        """Whether camera calibration (and the boxes' z and track ids) is needed."""
        return bool(self.visible_in) or self.depth_axis is not None

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["visible_in"] = list(self.visible_in)
        data["protocols"] = list(self.protocols)
        return data
