"""Bootstrap confidence intervals of AP over frames.

A ring of an AP-by-distance table may hold a few dozen objects, so an AP is a noisy number.
The evaluation's frames are resampled with replacement R times (seeded: the same seed and the
same frames give the same resamples, so two runs scored on one split are resampled alike and
their differences are paired); in each resample a frame drawn k times counts k times, its
ground truth and its detections alike, and the AP is recomputed exactly as the point estimate
is (the arithmetic of `average_precision.ap_of_counts`, in integer counts, in a numba kernel
that holds one resample's curve at a time). The interval is the percentile
interval of those APs (95 % by default): [2.5th, 97.5th percentile]. A resample without
ground truth in the ring has no AP and is left out; with none at all the interval is None.

Matches are not recomputed: a detection's match does not depend on other frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from gsf_eval.average_precision import SAMPLES, APStyle, check_style
from gsf_eval.settings import CONFIDENCE


@dataclass(frozen=True, eq=False)
class FrameResamples:
    """counts: (R, F) int32, how often each of F frames is drawn in each of R resamples."""

    counts: np.ndarray
    seed: int

    @staticmethod
    def draw(num_frames: int, resamples: int, seed: int) -> FrameResamples:
        """R resamples of `num_frames` frames with replacement, seeded."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, num_frames]))
        if num_frames == 0:
            return FrameResamples(np.zeros((resamples, 0), np.int32), seed)
        # F draws of F equally likely frames per resample, counted in one bincount
        drawn = rng.integers(0, num_frames, size=(resamples, num_frames))
        flat = (np.arange(resamples)[:, None] * num_frames + drawn).ravel()
        counts = np.bincount(flat, minlength=resamples * num_frames).reshape(resamples, -1)
        return FrameResamples(counts.astype(np.int32), seed)

    @property
    def resamples(self) -> int:
        return int(self.counts.shape[0])

    def ap_samples(
        self,
        score: np.ndarray,
        is_tp: np.ndarray,
        pred_frame: np.ndarray,
        gt_frame: np.ndarray,
        style: APStyle,
    ) -> np.ndarray:
        """(R,) float64 AP of each resample (NaN where it has no ground truth) of the
        detections with (P,) score, is_tp and frame index, against counted ground truth in
        frames (G,) gt_frame."""
        num_frames = self.counts.shape[1]
        gt_per_frame = np.bincount(gt_frame, minlength=num_frames).astype(np.int64)
        order = np.argsort(-np.asarray(score, np.float64), kind="stable")
        ranked = np.asarray(score, np.float64)[order]
        # one curve point per distinct score, as in average_precision.precision_recall
        closes = np.append(ranked[1:] != ranked[:-1], True) if len(order) else np.zeros(0, bool)
        check_style(style)
        first, n = SAMPLES.get(style, (0, 0))
        return _resampled_ap(
            self.counts,
            self.counts @ gt_per_frame,
            np.asarray(pred_frame, np.int64)[order],
            np.asarray(is_tp, bool)[order],
            closes,
            style == "all-points",
            first,
            n,
        )


@numba.njit(cache=True, parallel=True)
def _resampled_ap(
    counts: np.ndarray,
    num_gt: np.ndarray,
    frame: np.ndarray,
    is_tp: np.ndarray,
    closes: np.ndarray,
    all_points: bool,
    first: int,
    n: int,
) -> np.ndarray:
    """(R,) AP of each resample (NaN where its num_gt is 0): detections in score order, each
    weighing its frame's count in the resample; curve points where `closes` (a run of equal
    scores ends). The arithmetic of `average_precision.ap_of_counts`, one resample per
    iteration, so no (R, P) matrix is ever held."""
    resamples = counts.shape[0]
    points = int(closes.sum())
    out = np.full(resamples, np.nan)
    for r in numba.prange(resamples):
        if num_gt[r] == 0:
            continue
        tp = np.zeros(points, np.int64)
        precision = np.zeros(points)
        t = 0
        fp = 0
        k = 0
        for d in range(len(frame)):
            w = counts[r, frame[d]]
            if is_tp[d]:
                t += w
            else:
                fp += w
            if closes[d]:
                tp[k] = t
                precision[k] = t / max(t + fp, 1)
                k += 1
        # the envelope: max precision at this point's recall or beyond
        for k in range(points - 2, -1, -1):
            precision[k] = max(precision[k], precision[k + 1])
        total = 0.0
        if all_points:
            previous = 0
            for k in range(points):
                total += (tp[k] - previous) * precision[k]
                previous = tp[k]
            out[r] = total / num_gt[r]
        else:
            at = 0
            for step in range(first, n + 1):
                while at < points and n * tp[at] < step * num_gt[r]:
                    at += 1
                if at < points:
                    total += precision[at]
            out[r] = total / (n + 1 - first)
    return out


def percentile_interval(
    samples: np.ndarray | None, confidence: float = CONFIDENCE
) -> tuple[float, float] | None:
    """The central `confidence` interval of `samples`, NaNs left out; None when none is left."""
    if samples is None:
        return None
    finite = samples[np.isfinite(samples)]
    if len(finite) == 0:
        return None
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(finite, [tail, 100 - tail])
    return float(low), float(high)
