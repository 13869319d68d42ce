"""A nuScenes detection results JSON: what nuscenes-devkit's evaluation and leaderboard load.

{"meta": {use_camera, use_lidar, use_radar, use_map, use_external}, "results": {sample_token:
[{sample_token, translation, size, rotation, velocity, detection_name, detection_score,
attribute_name}]}}: boxes in the global frame (world_from_ego of their frame), translation in
metres, size as (width, length, height), rotation a (w, x, y, z) quaternion. Every evaluated
frame has an entry (the devkit insists on the same samples as the ground truth), named by
`frames.source_id` (the sample token of a converted nuScenes log). Categories map to the
challenge's classes (`gsf_eval.protocols.classes`); detections of other classes are left out.
gsf predicts no velocities or attributes: velocity is written as (0, 0) and attribute_name as
"" (the devkit's "none"), so mAVE and mAAE from the devkit mean nothing for these results.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gsf_data.geometry.quaternion import matrix_to_quaternion
from gsf_eval.exports.inputs import ExportInputs
from gsf_eval.protocols.classes import nuscenes_class
from gsf_eval.protocols.frame_boxes import to_global

MAX_BOXES_PER_SAMPLE = 500  # the devkit refuses more


def nuscenes_results(
    inputs: ExportInputs, *, use_camera: bool = False
) -> tuple[dict[str, Any], list[str]]:
    """The results object and notes on what was left out."""
    pred, truth = inputs.pred, inputs.truth
    boxes = pred.boxes
    assert boxes.z is not None and boxes.height is not None and truth.world_from_ego is not None
    names = np.array([nuscenes_class(str(c)) for c in boxes.category], dtype=object)
    kept = np.flatnonzero(names != None)  # noqa: E711 - elementwise on an object array
    _, centres, rotations = to_global(boxes.take(kept), truth.world_from_ego)
    tokens = inputs.frame_names()
    results: dict[str, list[dict[str, Any]]] = {token: [] for token in tokens}
    # best first, so that a frame over the devkit's limit keeps its most confident boxes
    order = np.argsort(-pred.score[kept], kind="stable")
    dropped = 0
    for k in order:
        row = kept[k]
        token = tokens[boxes.frame[row]]
        listed = results[token]
        if len(listed) == MAX_BOXES_PER_SAMPLE:
            dropped += 1
            continue
        x, y, z, w = matrix_to_quaternion(rotations[k])
        listed.append(
            {
                "sample_token": token,
                "translation": [float(v) for v in centres[k]],
                "size": [
                    float(boxes.width[row]),
                    float(boxes.length[row]),
                    float(boxes.height[row]),
                ],
                "rotation": [float(w), float(x), float(y), float(z)],
                "velocity": [0.0, 0.0],
                "detection_name": str(names[row]),
                "detection_score": float(pred.score[row]),
                "attribute_name": "",
            }
        )
    notes = []
    unmapped = len(boxes) - len(kept)
    if unmapped:
        left = sorted({str(c) for c in boxes.category[names == None]})  # noqa: E711
        notes.append(
            f"{unmapped} detections of categories without a nuScenes class left out: {left}"
        )
    if dropped:
        notes.append(f"{dropped} detections beyond {MAX_BOXES_PER_SAMPLE} per sample left out")
    unnamed = sum(1 for v in inputs.source_id if v is None)
    if unnamed:
        notes.append(
            f"{unnamed} frames have no source sample token (not converted from nuScenes); "
            "named <log_id>_<frame_id>"
        )
    meta = {
        "use_camera": use_camera,
        "use_lidar": True,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
    }
    return {"meta": meta, "results": results}, notes
