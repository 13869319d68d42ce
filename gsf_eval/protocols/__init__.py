"""The public benchmarks' evaluation protocols, beside gsf's own (`gsf_eval.evaluate`).

`nuscenes` computes nuscenes-devkit's detection metrics (mAP over centre-distance thresholds,
TP errors, NDS); `waymo` Waymo Open Dataset's (AP and APH at LEVEL_1 and LEVEL_2, by range).
Both read the same ground truth and detections as the gsf protocol; `classes` maps gsf
categories to each benchmark's classes. docs/evaluation.md sets the definitions side by side.
"""

PROTOCOLS = ("gsf", "nuscenes", "waymo")
