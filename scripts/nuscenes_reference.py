"""Reference values for the nuScenes protocol, computed by nuscenes-devkit itself.

nuscenes-devkit pins numpy < 2, which gsf's environment does not have, so the devkit runs
here in its own environment and the cases and its results are committed together:

    python -m venv /tmp/nuscref && /tmp/nuscref/bin/pip install "numpy<2" nuscenes-devkit
    /tmp/nuscref/bin/python scripts/nuscenes_reference.py tests/data/nuscenes_reference.json

This script imports nothing of gsf. Each case is a set of frames (ego poses with a little roll
and pitch, so the global frame matters), ground truth in the ego frame (gsf's layout) with
LiDAR point counts, and detections. Boxes go to the devkit in the global frame, as its
loaders put them; the devkit's own range and point filters (`filter_eval_boxes` without the
bike-rack step, which needs the full database) are applied with its `ego_dist`; then its
`accumulate`, `calc_ap`, `calc_tp` and `DetectionMetrics` give the numbers. Cases hold far
boxes (beyond the class range), boxes without points, categories outside the challenge
(ignored), ties in score and detections near several boxes.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.common.utils import center_distance
from nuscenes.eval.detection.algo import accumulate, calc_ap, calc_tp
from nuscenes.eval.detection.constants import TP_METRICS
from nuscenes.eval.detection.data_classes import DetectionBox, DetectionConfig, DetectionMetrics
from pyquaternion import Quaternion

CATEGORIES = {
    "car": "car",
    "vehicle.car": "car",
    "truck": "truck",
    "pedestrian": "pedestrian",
    "human.pedestrian.adult": "pedestrian",
    "cyclist": "bicycle",
    "movable_object.barrier": "barrier",
    "movable_object.trafficcone": "traffic_cone",
}
IGNORED = ("animal", "static_object.bicycle_rack", "van")
RANGES = {
    "car": 50,
    "truck": 50,
    "pedestrian": 40,
    "bicycle": 40,
    "barrier": 30,
    "traffic_cone": 30,
}
FULL_RANGES = {**RANGES, "bus": 50, "trailer": 50, "construction_vehicle": 50, "motorcycle": 40}
SIZES = {
    "car": (4.5, 1.9, 1.6),
    "truck": (8.0, 2.5, 3.2),
    "pedestrian": (0.7, 0.7, 1.8),
    "bicycle": (1.8, 0.6, 1.5),
    "barrier": (2.0, 0.5, 1.0),
    "traffic_cone": (0.4, 0.4, 0.8),
}


def make_case(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    names = list(CATEGORIES) + list(IGNORED)
    frames, gt, pred = [], [], []
    for f in range(int(rng.integers(4, 9))):
        yaw = rng.uniform(-np.pi, np.pi)
        q = (
            Quaternion(axis=[0, 0, 1], angle=yaw)
            * Quaternion(axis=[1, 0, 0], angle=rng.normal(0, 0.02))
            * Quaternion(axis=[0, 1, 0], angle=rng.normal(0, 0.02))
        )
        pose = np.eye(4)
        pose[:3, :3] = q.rotation_matrix
        pose[:3, 3] = rng.uniform(-500, 500, 3) * [1, 1, 0.01]
        log = f"scene-{seed}-{f // 4}"
        frames.append({"log_id": log, "frame_id": f, "world_from_ego": pose.reshape(-1).tolist()})
        for _ in range(
            int(rng.integers(1, 14))
        ):  # a row per frame: bare tables list frames by rows
            category = names[int(rng.integers(len(names)))]
            cls = CATEGORIES.get(category, "car")
            length, width, height = np.array(SIZES[cls]) * rng.uniform(0.8, 1.2, 3)
            r, a = rng.uniform(0, 60), rng.uniform(-np.pi, np.pi)
            box = {
                "log_id": log,
                "frame_id": f,
                "category": category,
                "x": r * np.cos(a),
                "y": r * np.sin(a),
                "z": rng.normal(0.8, 0.3),
                "length": length,
                "width": width,
                "height": height,
                "yaw": rng.uniform(-np.pi, np.pi),
                "num_lidar_points": int(rng.choice([0, 1, 3, 20, 200])),
            }
            gt.append(box)
            for _ in range(int(rng.choice([0, 1, 1, 2]))):
                noisy = dict(box)
                noisy.pop("num_lidar_points")
                for key, scale in (("x", 0.8), ("y", 0.8), ("z", 0.2), ("yaw", 0.5)):
                    noisy[key] = box[key] + rng.normal(0, scale)
                for key in ("length", "width", "height"):
                    noisy[key] = box[key] * rng.uniform(0.8, 1.25)
                if rng.random() < 0.1:
                    noisy["yaw"] = box["yaw"] + np.pi
                # coarse scores make ties
                noisy["score"] = float(np.round(rng.uniform(0.05, 1.0), 1))
                pred.append(noisy)
        for _ in range(int(rng.integers(0, 5))):
            category = names[int(rng.integers(len(CATEGORIES)))]
            cls = CATEGORIES[category]
            length, width, height = SIZES[cls]
            pred.append(
                {
                    "log_id": log,
                    "frame_id": f,
                    "category": category,
                    "x": rng.uniform(-55, 55),
                    "y": rng.uniform(-55, 55),
                    "z": 0.8,
                    "length": length,
                    "width": width,
                    "height": height,
                    "yaw": rng.uniform(-np.pi, np.pi),
                    "score": float(np.round(rng.uniform(0.0, 1.0), 1)),
                }
            )
    return {"seed": seed, "frames": frames, "gt": gt, "pred": pred}


def to_devkit(case: dict, rows: list[dict], is_gt: bool) -> EvalBoxes:
    poses = {
        (f["log_id"], f["frame_id"]): np.array(f["world_from_ego"]).reshape(4, 4)
        for f in case["frames"]
    }
    boxes: dict[str, list] = defaultdict(list)
    for row in rows:
        cls = CATEGORIES.get(row["category"])
        if cls is None:
            continue
        pose = poses[(row["log_id"], row["frame_id"])]
        rotation = Quaternion(matrix=pose[:3, :3], atol=1e-9)
        centre = pose[:3, :3] @ np.array([row["x"], row["y"], row["z"]]) + pose[:3, 3]
        orientation = rotation * Quaternion(axis=[0, 0, 1], angle=row["yaw"])
        token = f"{row['log_id']}:{row['frame_id']}"
        boxes[token].append(
            DetectionBox(
                sample_token=token,
                translation=tuple(centre),
                size=(row["width"], row["length"], row["height"]),
                rotation=tuple(orientation.elements),
                velocity=(np.nan, np.nan),
                ego_translation=tuple(centre - pose[:3, 3]),
                num_pts=row["num_lidar_points"] if is_gt else -1,
                detection_name=cls,
                detection_score=-1.0 if is_gt else float(row["score"]),
            )
        )
    out = EvalBoxes()
    for token, listed in boxes.items():
        # the devkit's filter_eval_boxes: class range by ego_dist, then boxes without points
        kept = [b for b in listed if b.ego_dist < RANGES[b.detection_name]]
        out.add_boxes(token, [b for b in kept if b.num_pts != 0])
    for f in case["frames"]:
        token = f"{f['log_id']}:{f['frame_id']}"
        if token not in out.boxes:
            out.add_boxes(token, [])
    return out


def score(case: dict) -> dict:
    gt = to_devkit(case, case["gt"], True)
    pred = to_devkit(case, case["pred"], False)
    present = sorted({b.detection_name for b in gt.all})
    cfg = DetectionConfig(
        class_range=FULL_RANGES,
        dist_fcn="center_distance",
        dist_ths=[0.5, 1.0, 2.0, 4.0],
        dist_th_tp=2.0,
        min_recall=0.1,
        min_precision=0.1,
        max_boxes_per_sample=500,
        mean_ap_weight=5,
    )
    # the config insists on all ten classes; averaging over the classes present is the
    # devkit's own arithmetic once its class list is those classes
    cfg.class_names = present
    metrics = DetectionMetrics(cfg)
    for cls in present:
        data = {th: accumulate(gt, pred, cls, center_distance, th) for th in cfg.dist_ths}
        for th in cfg.dist_ths:
            metrics.add_label_ap(cls, th, calc_ap(data[th], cfg.min_recall, cfg.min_precision))
        for metric in TP_METRICS:
            # the devkit's DetectionEval.evaluate leaves these out
            undefined = {
                "traffic_cone": ("attr_err", "vel_err", "orient_err"),
                "barrier": ("attr_err", "vel_err"),
            }
            if metric in undefined.get(cls, ()):
                value = np.nan
            else:
                value = calc_tp(data[cfg.dist_th_tp], cfg.min_recall, metric)
            metrics.add_label_tp(cls, metric, value)
    errors = metrics.tp_errors
    return {
        "mAP": metrics.mean_ap,
        "NDS": metrics.nd_score,
        "mATE": errors["trans_err"],
        "mASE": errors["scale_err"],
        "mAOE": errors["orient_err"],
        "mAVE": errors["vel_err"],
        "mAAE": errors["attr_err"],
        "per_class": {
            cls: {f"{th:.1f}": metrics.get_label_ap(cls, th) for th in cfg.dist_ths}
            | {
                "ate": metrics.get_label_tp(cls, "trans_err"),
                "ase": metrics.get_label_tp(cls, "scale_err"),
                "aoe": None if cls == "traffic_cone" else metrics.get_label_tp(cls, "orient_err"),
            }
            for cls in present
        },
    }


def main() -> None:
    cases = []
    for seed in range(12):
        case = make_case(seed)
        case["devkit"] = score(case)
        cases.append(case)
    with open(sys.argv[1], "w") as f:
        json.dump(
            {"devkit": "nuscenes-devkit 1.2.0", "cases": cases},
            f,
            separators=(",", ":"),
            default=float,
        )
    print(f"wrote {len(cases)} cases to {sys.argv[1]}")


if __name__ == "__main__":
    main()
