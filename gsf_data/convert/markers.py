"""3D labels as visualization_msgs/MarkerArray cubes, in both directions.

A cube marker is one box: pose.position its geometric centre, pose.orientation its heading
(only the yaw is kept: gsf boxes rotate about z), scale (x, y, z) = (length, width, height),
`ns` the category and `text` the track id (the export writes them so; other producers'
markers get track ids "<ns>/<id>").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gsf_data.convert.tf_tree import quaternion_to_matrix

CUBE, DELETEALL = 1, 3


@dataclass(frozen=True, eq=False)
class MarkerBoxes:
    """Boxes of one MarkerArray in one marker frame.

    frame: the markers' header.frame_id; stamp_ns: their stamp; centers: (N, 3) metres and
    rotations: (N, 3, 3) in that frame; dims: (N, 3) length, width, height metres;
    category, track_id: (N,) str; score: (N,) float (marker colour alpha).
    """

    frame: str
    stamp_ns: int
    centers: np.ndarray
    rotations: np.ndarray
    dims: np.ndarray
    category: np.ndarray
    track_id: np.ndarray
    score: np.ndarray


def boxes_from_marker_array(message: Any, stamp_ns: int) -> MarkerBoxes:
    """The cube markers of a decoded MarkerArray (other marker types are ignored)."""
    from gsf_data.convert.messages import frame_id

    cubes = [m for m in message.markers if int(m.type) == CUBE and int(m.action) != DELETEALL]
    frame = frame_id(cubes[0]) if cubes else ""
    centers = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in cubes])
    quats = [
        [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w]
        for m in cubes
    ]
    rotations = np.array(
        [quaternion_to_matrix(np.array(q)) if any(q) else np.eye(3) for q in quats]
    )
    return MarkerBoxes(
        frame=frame,
        stamp_ns=stamp_ns,
        centers=centers.reshape(-1, 3),
        rotations=rotations.reshape(-1, 3, 3),
        dims=np.array([[m.scale.x, m.scale.y, m.scale.z] for m in cubes]).reshape(-1, 3),
        category=np.array([str(m.ns) or "unknown" for m in cubes], dtype=object),
        track_id=np.array([str(m.text) or f"{m.ns}/{m.id}" for m in cubes], dtype=object),
        score=np.array([float(m.color.a) for m in cubes]),
    )
