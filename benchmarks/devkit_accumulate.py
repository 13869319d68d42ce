"""nuscenes-devkit's own accumulate on boxes that bench_eval.py hands it (run in the devkit's
environment, .venv-nuscenes: the devkit pins numpy < 2, so it cannot share gsf's process).

Reads an .npz of global-frame boxes (gt_* and pred_* arrays: frame, x, y, z, length, width,
height, yaw; gt_points, pred_score), builds the devkit's EvalBoxes, applies its range and point
filters and times `accumulate` at its four thresholds with `calc_ap` and `calc_tp` for one
class, "car". Prints one JSON line: seconds (building the boxes, and the metric itself) and
the figures, for the caller to compare with gsf's.
Run: .venv-nuscenes/bin/python benchmarks/devkit_accumulate.py BOXES.npz
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.common.utils import center_distance
from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
from nuscenes.eval.detection.data_classes import DetectionBox
from pyquaternion import Quaternion

RANGE = 50.0  # the devkit's range for car


def boxes(data: dict, side: str) -> EvalBoxes:
    out = EvalBoxes()
    listed: dict[str, list] = {}
    frame = data[f"{side}_frame"]
    for i in range(len(frame)):
        token = str(int(frame[i]))
        box = DetectionBox(
            sample_token=token,
            translation=(
                float(data[f"{side}_x"][i]),
                float(data[f"{side}_y"][i]),
                float(data[f"{side}_z"][i]),
            ),
            size=(
                float(data[f"{side}_width"][i]),
                float(data[f"{side}_length"][i]),
                float(data[f"{side}_height"][i]),
            ),
            rotation=tuple(
                Quaternion(axis=[0, 0, 1], angle=float(data[f"{side}_yaw"][i])).elements
            ),
            velocity=(np.nan, np.nan),
            ego_translation=(float(data[f"{side}_x"][i]), float(data[f"{side}_y"][i]), 0.0),
            num_pts=int(data["gt_points"][i]) if side == "gt" else -1,
            detection_name="car",
            detection_score=-1.0 if side == "gt" else float(data["pred_score"][i]),
        )
        if box.ego_dist < RANGE and box.num_pts != 0:
            listed.setdefault(token, []).append(box)
    # samples in order of their first box: the devkit breaks ties in score by that order
    order = dict.fromkeys(str(int(f)) for f in np.concatenate([frame, data["gt_frame"]]))
    for token in order:
        out.add_boxes(token, listed.get(token, []))
    return out


def main() -> None:
    data = dict(np.load(sys.argv[1]))
    start = time.perf_counter()
    gt, pred = boxes(data, "gt"), boxes(data, "pred")
    built = time.perf_counter() - start
    start = time.perf_counter()
    aps = {}
    for th in (0.5, 1.0, 2.0, 4.0):
        md = accumulate(gt, pred, "car", center_distance, th)
        aps[str(th)] = calc_ap(md, 0.1, 0.1)
        if th == 2.0:
            errors = {m: calc_tp(md, 0.1, m) for m in ("trans_err", "scale_err", "orient_err")}
    metric = time.perf_counter() - start
    print(json.dumps({"build_s": built, "metric_s": metric, "ap": aps, "errors": errors}))


if __name__ == "__main__":
    main()
