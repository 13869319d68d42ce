"""Boxes as the benchmark protocols measure them: in the global frame, with their class code.

The nuScenes devkit measures distances and headings in the global frame and ranges from the
ego pose's origin in it; gsf stores boxes in the ego frame with each frame's world_from_ego,
so the protocols move boxes out once, here. Without poses (a bare boxes table) the ego frame
stands in for the global one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.geometry.quaternion import quaternions_to_matrices, yaw_quaternions
from gsf_eval.box_table import BoxArrays
from gsf_eval.errors import EvaluationError
from gsf_eval.ground_truth import GroundTruth
from gsf_eval.predictions import Predictions


@dataclass(frozen=True, eq=False)
class GlobalBoxes:
    """N boxes: frame (N,) int64; cls (N,) int64 protocol class code (-1: not scored);
    xy (N, 2) float64 metres, centre in the global frame; size (N, 3) float64 metres
    (length, width, height); yaw (N,) float64 radians, heading in the global xy plane;
    ego_dist (N,) float64 metres, xy distance from the ego origin (global frame axes)."""

    frame: np.ndarray
    cls: np.ndarray
    xy: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    ego_dist: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    def take(self, rows: np.ndarray) -> GlobalBoxes:
        return GlobalBoxes(
            frame=self.frame[rows],
            cls=self.cls[rows],
            xy=self.xy[rows],
            size=self.size[rows],
            yaw=self.yaw[rows],
            ego_dist=self.ego_dist[rows],
        )


def to_global(
    boxes: BoxArrays, world_from_ego: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (ego frame, with z) through their frames' (F, 4, 4) poses: (N, 3) offsets (the
    centre less the ego position, global axes: the devkit's ego_translation), (N, 3) centres
    and (N, 3, 3) rotations (the pose's times the box's yaw about +z), global frame."""
    pose = world_from_ego[boxes.frame]
    offset = np.einsum("nij,nj->ni", pose[:, :3, :3], boxes.centres())
    rotations = pose[:, :3, :3] @ quaternions_to_matrices(yaw_quaternions(boxes.yaw))
    return offset, offset + pose[:, :3, 3], rotations


def global_boxes(
    boxes: BoxArrays, world_from_ego: np.ndarray | None, cls: np.ndarray
) -> GlobalBoxes:
    """`boxes` (ego frame, with z and height) in the global frame of (F, 4, 4) poses indexed
    by their frame; the ego frame where world_from_ego is None."""
    assert boxes.z is not None and boxes.height is not None
    size = np.stack([boxes.length, boxes.width, boxes.height], axis=1)
    if world_from_ego is None:
        xy = np.stack([boxes.x, boxes.y], axis=1)
        return GlobalBoxes(boxes.frame, cls, xy, size, boxes.yaw, np.hypot(boxes.x, boxes.y))
    offset, centres, rotations = to_global(boxes, world_from_ego)
    return GlobalBoxes(
        frame=boxes.frame,
        cls=cls,
        xy=centres[:, :2],
        size=size,
        # the box's +x axis in the global frame, seen from above (the devkit's quaternion_yaw)
        yaw=np.arctan2(rotations[:, 1, 0], rotations[:, 0, 0]),
        ego_dist=np.hypot(offset[:, 0], offset[:, 1]),
    )


def needs(gt: GroundTruth, pred: Predictions, what: str) -> None:
    """EvaluationError naming the source unless the boxes carry what the protocols read."""
    if gt.num_points is None:
        raise EvaluationError(
            f"{gt.source}: no column 'num_lidar_points'; {what} needs the LiDAR points in "
            "each ground-truth box (a gsf dataset has it; add it to a bare boxes table)"
        )
    for source, boxes in ((gt.source, gt.boxes), (pred.source, pred.boxes)):
        if boxes.z is None or boxes.height is None:
            raise EvaluationError(
                f"{source}: boxes read without z and height; {what} needs both (load the "
                "ground truth with with_protocol_columns=True)"
            )
