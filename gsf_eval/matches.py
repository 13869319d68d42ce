"""What matching made of each detection: its status codes and the `Matches` it returns.

Kept apart from the matching kernel (`gsf_eval.matching`, numba) so that code reading the
outcomes, such as the report's gallery in its drawing process, need not import numba.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRUE_POSITIVE = 1
FALSE_POSITIVE = 0
IGNORED = -1  # matched an ignored ground-truth box
OUTSIDE = -2  # matched nothing, centre outside the evaluated region


@dataclass(frozen=True, eq=False)
class Matches:
    """The outcome for each of P detections, in the detections' order.

    status: (P,) int8, one of TRUE_POSITIVE, FALSE_POSITIVE, IGNORED, OUTSIDE; gt_index: (P,)
    int64 row of the matched ground-truth box, -1 unless a true positive; iou: (P,) float64
    IoU (BEV, or 3D where asked) with that box, 0 unless a true positive.
    """

    status: np.ndarray
    gt_index: np.ndarray
    iou: np.ndarray
