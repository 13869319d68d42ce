"""What became of every box in an evaluation, and `eval/matches.parquet`, which records it.

Ground truth is "found" (a true positive matched it), "missed" (counted, nothing matched it)
or "ignored" (invalid or outside the region); detections are "true_positive",
"false_positive" or "dropped" (matched ignored ground truth, or centred outside the region
matching nothing). The names are `gsf_data.render.styles`' roles, so `gsf-data render
--predictions RUN` draws a scored run from the file without importing gsf_eval.

matches.parquet: one row per ground-truth box and per detection: log_id, frame_id, kind
("ground_truth" | "detection"), index (a ground-truth box's position among its frame's boxes
in the dataset; a detection's row in predictions.parquet) and status. Its schema metadata
holds the sha256 of the predictions.parquet it scored (PREDICTIONS_SHA256), so that a run
predicted again is not drawn with another prediction file's statuses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from gsf_data.store import arrow
from gsf_data.store.dataset import Dataset
from gsf_eval.box_table import BoxArrays
from gsf_eval.frame_index import FrameIndex
from gsf_eval.matches import FALSE_POSITIVE, TRUE_POSITIVE, Matches

# matches.parquet's schema metadata key: hex sha256 of the predictions.parquet it scored
PREDICTIONS_SHA256 = b"gsf.predictions_sha256"
GT_STATUS = ("found", "missed", "ignored")
PRED_STATUS = ("true_positive", "false_positive", "dropped")
KINDS = ("ground_truth", "detection")


@dataclass(frozen=True, eq=False)
class BoxOutcomes:
    """frames: the evaluated frames; gt (N,) boxes with gt_status (N,) int8 codes into
    GT_STATUS; pred (P,) detections (file order) with pred_status (P,) int8 codes into
    PRED_STATUS and score (P,); dataset: the ground truth's dataset, None for a bare table (the
    reader that already holds its frame keys, for the gallery)."""

    frames: FrameIndex
    gt: BoxArrays
    gt_status: np.ndarray
    pred: BoxArrays
    pred_status: np.ndarray
    score: np.ndarray
    dataset: Dataset | None = None

    @property
    def gt_frame(self) -> np.ndarray:
        return self.gt.frame

    @property
    def pred_frame(self) -> np.ndarray:
        return self.pred.frame

    @staticmethod
    def of(
        frames: FrameIndex,
        gt: BoxArrays,
        counted: np.ndarray,
        pred: BoxArrays,
        score: np.ndarray,
        matches: Matches,
        dataset: Dataset | None = None,
    ) -> BoxOutcomes:
        """From the matching of every detection and the (N,) counted ground truth."""
        found = np.zeros(len(gt), dtype=bool)
        found[matches.gt_index[matches.status == TRUE_POSITIVE]] = True
        gt_status = np.where(counted, np.where(found, 0, 1), 2).astype(np.int8)
        pred_status = np.full(len(pred), 2, dtype=np.int8)
        pred_status[matches.status == TRUE_POSITIVE] = 0
        pred_status[matches.status == FALSE_POSITIVE] = 1
        return BoxOutcomes(frames, gt, gt_status, pred, pred_status, score, dataset)

    def per_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(F,) missed ground truth and (F,) false positives of each frame."""
        size = len(self.frames)
        misses = np.bincount(self.gt_frame[self.gt_status == 1], minlength=size)
        false = np.bincount(self.pred_frame[self.pred_status == 1], minlength=size)
        return misses, false

    def in_frames(self, frames: Sequence[int]) -> BoxOutcomes:
        """The outcomes of the boxes in `frames` (positions in `self.frames`, which is
        kept whole so positions stay valid), without the dataset: what a picture of those
        frames needs, a few kilobytes to send to another process rather than every box."""
        gt = np.isin(self.gt_frame, frames)
        pred = np.isin(self.pred_frame, frames)
        return BoxOutcomes(
            self.frames,
            self.gt.take(gt),
            self.gt_status[gt],
            self.pred.take(pred),
            self.pred_status[pred],
            self.score[pred],
        )

    def gt_index_in_frame(self) -> np.ndarray:
        """(N,) each ground-truth box's position among its frame's boxes (rows keep the
        dataset's order within a frame)."""
        order = np.argsort(self.gt_frame, kind="stable")
        starts = np.searchsorted(self.gt_frame[order], self.gt_frame[order], side="left")
        index = np.empty(len(order), dtype=np.int64)
        index[order] = np.arange(len(order)) - starts
        return index

    def table(self) -> pa.Table:
        """The matches.parquet rows: ground truth first, then detections."""
        frames = np.concatenate([self.gt_frame, self.pred_frame])
        log_codes = self.frames.log_code[frames]
        log_id = pa.DictionaryArray.from_arrays(
            arrow.numeric(log_codes.astype(np.int32), pa.int32()), arrow.strings(self.frames.logs)
        )
        kind = np.concatenate(
            [np.zeros(len(self.gt_frame), np.int8), np.ones(len(self.pred_frame), np.int8)]
        )
        status = np.concatenate([self.gt_status, self.pred_status + len(GT_STATUS)])
        index = np.concatenate([self.gt_index_in_frame(), np.arange(len(self.pred_frame))])

        def labelled(codes: np.ndarray, labels: list[str]) -> pa.DictionaryArray:
            values = arrow.numeric(codes.astype(np.int8), pa.int8())
            return pa.DictionaryArray.from_arrays(values, arrow.strings(labels))

        # built from buffers (gsf_data.store.arrow): pa.table and pa.array load pandas
        return pa.Table.from_arrays(
            [
                log_id.cast(pa.string()),
                arrow.numeric(self.frames.frame_id[frames].astype(np.int64), pa.int64()),
                labelled(kind, list(KINDS)),
                arrow.numeric(index.astype(np.int64), pa.int64()),
                labelled(status, [*GT_STATUS, *PRED_STATUS]),
            ],
            names=["log_id", "frame_id", "kind", "index", "status"],
        )
