"""Run the benchmark protocols an evaluation asks for, on the gsf protocol's inputs."""

from __future__ import annotations

from collections.abc import Sequence

from gsf_eval.ground_truth import GroundTruth
from gsf_eval.predictions import Predictions
from gsf_eval.protocols.nuscenes import NuScenesMetrics, evaluate_nuscenes
from gsf_eval.protocols.waymo import IoUKind, WaymoConfig, WaymoMetrics, evaluate_waymo

ProtocolMetrics = NuScenesMetrics | WaymoMetrics
"""The results of one benchmark protocol: each has name, title, headline_figures() and
to_json() (its object in metrics.json)."""


def score_protocols(
    gt: GroundTruth,
    pred: Predictions,
    protocols: Sequence[str],
    *,
    category: str,
    waymo_iou: IoUKind = "3d",
) -> dict[str, ProtocolMetrics]:
    """{name: results} for each of `protocols` other than "gsf" (scored by `evaluate`)."""
    results: dict[str, ProtocolMetrics] = {}
    for name in protocols:
        if name == "nuscenes":
            results[name] = evaluate_nuscenes(gt, pred, category)
        elif name == "waymo":
            results[name] = evaluate_waymo(gt, pred, category, WaymoConfig(iou=waymo_iou))
    return results
