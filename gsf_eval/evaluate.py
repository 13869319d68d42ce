"""An evaluation from end to end: region, matching, AP overall and by distance, depth error.

`evaluate` scores Predictions against GroundTruth under EvalSettings; `evaluate_run` reads
both from a run directory first. The definitions are in docs/evaluation.md; every step is
vectorised and matching runs in one numba kernel, so a 9,000-frame test set takes well under
a second.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from gsf_data.store.dataset import Dataset
from gsf_eval.average_precision import APStyle, average_precision, precision_recall
from gsf_eval.bootstrap import FrameResamples, percentile_interval
from gsf_eval.buckets import MAX_BUCKETS, DistanceBuckets
from gsf_eval.camera_geometry import CameraModel
from gsf_eval.depth_error import box_depth, ground_range, mean_absolute_error
from gsf_eval.errors import EvaluationError
from gsf_eval.ground_truth import GroundTruth, in_frames, load_ground_truth
from gsf_eval.matches import FALSE_POSITIVE, IGNORED, OUTSIDE, TRUE_POSITIVE
from gsf_eval.matching import match_detections
from gsf_eval.metrics import BucketMetrics, ClassMetrics, Evaluation
from gsf_eval.outcomes import BoxOutcomes
from gsf_eval.predictions import Predictions, load_predictions
from gsf_eval.run_dir import RunInfo, read_run
from gsf_eval.settings import EvalSettings
from gsf_eval.visibility import (
    camera_fractions,
    dataset_visibility,
    read_visibility_table,
    visible_in_all,
)


def evaluate_run(
    run_dir: Path | str,
    settings: EvalSettings | None = None,
    *,
    gt: Path | str | GroundTruth | None = None,
    split: str | None = None,
    visibility: Path | str | None = None,
) -> tuple[Evaluation, RunInfo]:
    """Evaluate RUN_DIR/predictions.parquet.

    gt: a dataset or bare boxes Parquet (or ground truth already loaded) instead of the
    dataset in run.json; split: instead of run.json's; visibility: a visibility table
    instead of the dataset's component.
    """
    run = read_run(run_dir)
    scored = split if split is not None else run.split
    if isinstance(gt, GroundTruth):
        truth = gt
    else:
        source = gt if gt is not None else run.dataset
        if source is None:
            raise EvaluationError(
                f"{run.path / 'run.json'}: no 'dataset' to take ground truth from (or no "
                "run.json); expected run.json to name the dataset, or ground truth given "
                "instead",
                field="gt",
            )
        truth = load_ground_truth(
            source,
            scored,
            with_camera_columns=settings is not None and settings.uses_cameras,
            with_protocol_columns=settings is not None and settings.uses_protocol_columns,
        )
    if truth.dataset is None and split is not None:
        raise EvaluationError(
            f"ground truth {truth.source} is a bare boxes table, which has no splits to pick "
            f"{split!r} from; expected no split (the frames scored are then those the "
            "predictions cover), or a gsf dataset as ground truth to score one of its splits",
            field="split",
        )
    predictions = load_predictions(run.predictions, truth.frames, truth.source)
    notes: list[str] = []
    if truth.dataset is None:
        truth, predictions, note = _predicted_frames(truth, predictions)
        notes += [] if note is None else [note]
    if settings is not None:
        _check_category(settings.category, truth, predictions)
    table = None
    if visibility is not None:
        table = (read_visibility_table(visibility), str(visibility))
    evaluation = evaluate(truth, predictions, settings or EvalSettings(), visibility=table)
    selection = None if gt is not None else run.selection_warning(scored)
    notes += [] if selection is None else [selection]
    if notes:
        evaluation = dataclasses.replace(evaluation, warnings=(*notes, *evaluation.warnings))
    return evaluation, run


def _check_category(category: str, truth: GroundTruth, pred: Predictions) -> None:
    """EvaluationError listing the ground truth's classes when the headline class is in
    neither it nor the detections (a typo, not a class this split happens to lack: `evaluate`
    itself only warns, for a class with no counted ground truth)."""
    if len(truth) == 0:
        return
    present = np.unique(truth.boxes.category.astype(str))
    if category in present or bool(np.any(pred.boxes.category == category)):
        return
    raise EvaluationError(
        f"no class {category!r} in the ground truth ({truth.source}) nor in the detections; "
        f"expected one of the ground truth's classes {[str(c) for c in present]}",
        field="category",
    )


def _predicted_frames(
    truth: GroundTruth, pred: Predictions
) -> tuple[GroundTruth, Predictions, str | None]:
    """A bare table's ground truth cut to the frames the detections are in (a bare table has
    no splits, so its other frames are no more evaluated than training frames would be), the
    detections renumbered to match, and the warning owed when frames were left out."""
    covered = np.unique(pred.boxes.frame)
    if len(covered) == len(truth.frames):
        return truth, pred, None
    renumber = np.full(len(truth.frames), -1, dtype=np.int64)
    renumber[covered] = np.arange(len(covered))
    boxes = dataclasses.replace(pred.boxes, frame=renumber[pred.boxes.frame])
    note = (
        f"{truth.source}: a bare boxes table has no splits: scoring the {len(covered)} frames "
        f"the predictions cover, not its {len(truth.frames) - len(covered)} other frames (a "
        "frame with no detection at all is not scored; give the dataset as ground truth to "
        "score a whole split)"
    )
    return in_frames(truth, covered), dataclasses.replace(pred, boxes=boxes), note


def evaluate(
    gt: GroundTruth,
    pred: Predictions,
    settings: EvalSettings | None = None,
    *,
    visibility: tuple[pa.Table, str] | None = None,
) -> Evaluation:
    """Score `pred` against `gt`.

    visibility: (table, where) to use instead of the dataset's visibility component, the table
    in either layout of `gsf_eval.visibility`.
    """
    settings = settings or EvalSettings()
    warnings: list[str] = []
    classes, gt_class, pred_class = _class_codes(gt.boxes.category, pred.boxes.category)
    gt_range = ground_range(gt.boxes)
    pred_range = ground_range(pred.boxes)

    gt_inside, pred_inside = _region(gt, pred, settings, gt_range, pred_range, visibility)
    counted = gt.valid & gt_inside

    matches = match_detections(
        gt.boxes,
        gt_class,
        counted,
        pred.boxes,
        pred_class,
        pred.score,
        pred_inside,
        settings.iou_threshold,
    )

    buckets = _buckets(settings, float(gt_range[counted].max(initial=0.0)))

    depth_camera = None
    if settings.depth_axis is not None:
        depth_camera = CameraModel.of(_dataset(gt, "--depth-axis"), gt.frames, settings.depth_axis)
    context = _Context(
        gt_class=gt_class,
        counted=counted,
        gt_bucket=buckets.assign(gt_range),
        gt_depth=box_depth(gt.boxes, gt.frames, depth_camera),
        pred_class=pred_class,
        pred_bucket=buckets.assign(pred_range),
        pred_depth=box_depth(pred.boxes, gt.frames, depth_camera),
        score=pred.score,
        status=matches.status,
        gt_index=matches.gt_index,
        buckets=buckets,
        ap_style=settings.ap_style,
        gt_frame=gt.boxes.frame,
        pred_frame=pred.boxes.frame,
        resamples=(
            FrameResamples.draw(len(gt.frames), settings.bootstrap, settings.bootstrap_seed)
            if settings.bootstrap > 0
            else None
        ),
    )
    per_class = tuple(_class_metrics(context, code, name) for code, name in enumerate(classes))
    by_name = {m.category: m for m in per_class}
    headline = by_name.get(settings.category)
    if headline is None:
        headline = _class_metrics(context, -1, settings.category)

    if len(pred) == 0:
        warnings.append(f"{pred.source}: no detections; every AP is 0")
    elif headline.num_pred == 0:
        warnings.append(
            f"{pred.source}: no detections of class {settings.category!r}; its AP is 0 "
            f"(classes detected: {sorted(set(pred.boxes.category.tolist()))})"
        )
    if headline.num_gt == 0:
        warnings.append(
            f"{gt.source}: no counted ground truth of class {settings.category!r} in the "
            "evaluated region; its AP is undefined (null)"
        )
    return Evaluation(
        settings=settings,
        headline=headline,
        per_class=per_class,
        num_frames=len(gt.frames),
        ground_truth=gt.source,
        predictions=pred.source,
        warnings=tuple(warnings),
        frames_digest=gt.frames.digest(),
        protocols=_protocols(gt, pred, settings),
        outcomes=BoxOutcomes.of(
            gt.frames, gt.boxes, counted, pred.boxes, pred.score, matches, gt.dataset
        ),
    )


def _buckets(settings: EvalSettings, farthest: float) -> DistanceBuckets:
    """The distance rings: up to the maximum range, else past the farthest counted ground
    truth (`farthest` metres); at most MAX_BUCKETS of them."""
    width = settings.bucket_width
    if settings.max_range is not None:
        top = settings.max_range
        reach = f"the maximum range, {top:g} m"
    else:
        top = (math.floor(farthest / width) + 1) * width
        reach = f"the farthest counted ground truth, {farthest:g} m"
    count = math.ceil(top / width - 1e-9)
    if count > MAX_BUCKETS:
        raise EvaluationError(
            f"{width:g} m makes {count} distance rings out to {reach}; expected at most "
            f"{MAX_BUCKETS} rings: a width of at least {top / MAX_BUCKETS:.3g} m (or a smaller "
            "maximum range)",
            field="bucket_width",
        )
    return DistanceBuckets.covering(width, top)


def _protocols(gt: GroundTruth, pred: Predictions, settings: EvalSettings) -> dict[str, Any]:
    """The benchmark protocols' results (none unless asked: their modules load only then)."""
    if not settings.uses_protocol_columns:
        return {}
    from gsf_eval.protocols.select import score_protocols

    return dict(
        score_protocols(
            gt, pred, settings.protocols, category=settings.category, waymo_iou=settings.waymo_iou
        )
    )


def _region(
    gt: GroundTruth,
    pred: Predictions,
    settings: EvalSettings,
    gt_range: np.ndarray,
    pred_range: np.ndarray,
    visibility: tuple[pa.Table, str] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool ground truth inside the evaluated region, (P,) bool detections centred
    inside it (`--max-range`, `--visible-in`; all True without one)."""
    gt_inside = np.ones(len(gt), dtype=bool)
    pred_inside = np.ones(len(pred), dtype=bool)
    if settings.max_range is not None:
        gt_inside &= gt_range < settings.max_range
        pred_inside &= pred_range < settings.max_range
    if settings.visible_in:
        dataset = _dataset(gt, "--visible-in")
        if visibility is not None:
            table, where = camera_fractions(visibility[0], visibility[1]), visibility[1]
        else:
            table, where = dataset_visibility(dataset)
        gt_inside &= visible_in_all(gt, table, settings.visible_in, settings.min_visible, where)
        centres = pred.boxes.centres()
        log_code = gt.frames.log_code[pred.boxes.frame]
        for camera in settings.visible_in:
            pred_inside &= CameraModel.of(dataset, gt.frames, camera).in_view(centres, log_code)
    return gt_inside, pred_inside


@dataclass(frozen=True, eq=False)
class _Context:
    """Per-box arrays that every class's metrics are cut from.

    gt_*: (N,) per ground-truth box, pred_*, score, status, gt_index: (P,) per detection;
    buckets -1 beyond the last ring; depths in metres.
    """

    gt_class: np.ndarray
    counted: np.ndarray
    gt_bucket: np.ndarray
    gt_depth: np.ndarray
    pred_class: np.ndarray
    pred_bucket: np.ndarray
    pred_depth: np.ndarray
    score: np.ndarray
    status: np.ndarray
    gt_index: np.ndarray
    buckets: DistanceBuckets
    ap_style: APStyle
    gt_frame: np.ndarray
    pred_frame: np.ndarray
    resamples: FrameResamples | None

    def ap_samples(
        self, score: np.ndarray, is_tp: np.ndarray, pred_rows: np.ndarray, gt_rows: np.ndarray
    ) -> np.ndarray | None:
        """Bootstrap APs of detections (score, is_tp of rows `pred_rows`) against the ground
        truth rows `gt_rows` (bool mask or indices); None without bootstrap."""
        if self.resamples is None:
            return None
        return self.resamples.ap_samples(
            score, is_tp, self.pred_frame[pred_rows], self.gt_frame[gt_rows], self.ap_style
        )


def _class_metrics(c: _Context, code: int, name: str) -> ClassMetrics:
    mine = c.gt_class == code
    counted = mine & c.counted
    num_gt = int(counted.sum())
    rows = np.flatnonzero(c.pred_class == code)
    status = c.status[rows]
    scored = rows[(status == TRUE_POSITIVE) | (status == FALSE_POSITIVE)]
    is_tp = c.status[scored] == TRUE_POSITIVE
    matched_gt = c.gt_index[scored]
    score = c.score[scored]
    tp_rows = scored[is_tp]
    depth_errors = np.abs(c.gt_depth[matched_gt[is_tp]] - c.pred_depth[tp_rows])

    # a true positive counts in its ground truth's ring, a false positive in its own (read
    # only where matched: with no ground truth at all there is no ring to look up)
    bucket = c.pred_bucket[scored].copy()
    bucket[is_tp] = c.gt_bucket[matched_gt[is_tp]]
    gt_per_bucket = np.bincount(c.gt_bucket[counted & (c.gt_bucket >= 0)], minlength=len(c.buckets))
    tp_bucket = bucket[is_tp]
    rings = []
    for b in range(len(c.buckets)):
        inside = bucket == b
        in_ring_tp = tp_bucket == b
        samples = c.ap_samples(
            score[inside], is_tp[inside], scored[inside], counted & (c.gt_bucket == b)
        )
        rings.append(
            BucketMetrics(
                min_m=c.buckets.edges[b],
                max_m=c.buckets.edges[b + 1],
                ap=average_precision(
                    precision_recall(score[inside], is_tp[inside], int(gt_per_bucket[b])),
                    c.ap_style,
                ),
                num_gt=int(gt_per_bucket[b]),
                num_tp=int(in_ring_tp.sum()),
                num_fp=int((inside & ~is_tp).sum()),
                mean_depth_error_m=(
                    float(depth_errors[in_ring_tp].mean()) if in_ring_tp.any() else None
                ),
                ap_interval=percentile_interval(samples),
            )
        )
    curve = precision_recall(score, is_tp, num_gt)
    samples = c.ap_samples(score, is_tp, scored, counted)
    return ClassMetrics(
        category=name,
        ap=average_precision(curve, c.ap_style),
        mean_depth_error_m=mean_absolute_error(
            c.gt_depth[matched_gt[is_tp]], c.pred_depth[tp_rows]
        ),
        num_gt=num_gt,
        num_gt_ignored=int((mine & ~c.counted).sum()),
        num_pred=len(rows),
        num_tp=int(is_tp.sum()),
        num_fp=int((~is_tp).sum()),
        num_pred_ignored=int((status == IGNORED).sum()),
        num_pred_outside=int((status == OUTSIDE).sum()),
        ap_by_distance=tuple(rings),
        curve=curve,
        ap_interval=percentile_interval(samples),
        ap_samples=samples,
    )


def _class_codes(
    gt_category: np.ndarray, pred_category: np.ndarray
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Class names in sorted order and (N,), (P,) int64 codes into them."""
    # fixed-width strings: numpy sorts them in C (an object array compares Python strings)
    every = np.concatenate([gt_category, pred_category]).astype(str)
    names, codes = np.unique(every, return_inverse=True)
    codes = codes.astype(np.int64).reshape(-1)
    return [str(n) for n in names], codes[: len(gt_category)], codes[len(gt_category) :]


def _dataset(gt: GroundTruth, option: str) -> Dataset:
    if gt.dataset is None:
        raise EvaluationError(
            f"{option}: ground truth {gt.source} is a bare table; expected a gsf dataset "
            "(its camera calibration is needed)"
        )
    return gt.dataset
