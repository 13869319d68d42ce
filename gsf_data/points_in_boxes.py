"""Which LiDAR points fall inside which 3D boxes (rotated about z), in numba.

Used for boxes' num_lidar_points wherever a cloud is written (synthesis, conversion, LD
simulation). A point on a face counts as inside (closed box), matching a direct
|local coordinate| <= half-size test.
"""

from __future__ import annotations

import numba
import numpy as np


def count_points_in_boxes(
    points: np.ndarray, centers: np.ndarray, dims: np.ndarray, yaw: np.ndarray
) -> np.ndarray:
    """(B,) int32 number of points inside each box.

    points: (N, 3) metres; centers: (B, 3) metres; dims: (B, 3) length, width, height;
    yaw: (B,) radians about +z. Points and boxes must be in the same frame.
    """
    if len(centers) == 0:
        return np.zeros(0, np.int32)
    return _count(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(centers, dtype=np.float64),
        np.ascontiguousarray(dims, dtype=np.float64),
        np.ascontiguousarray(yaw, dtype=np.float64),
    )


@numba.njit(cache=True, parallel=True)
def _count(points, centers, dims, yaw):
    n_boxes = centers.shape[0]
    counts = np.zeros(n_boxes, np.int32)
    for b in numba.prange(n_boxes):
        c, s = np.cos(yaw[b]), np.sin(yaw[b])
        hl, hw, hh = dims[b, 0] / 2, dims[b, 1] / 2, dims[b, 2] / 2
        # a box's bounding circle rejects most points with two subtractions
        radius_sq = hl * hl + hw * hw
        cx, cy, cz = centers[b, 0], centers[b, 1], centers[b, 2]
        total = 0
        for i in range(points.shape[0]):
            dx, dy = points[i, 0] - cx, points[i, 1] - cy
            if dx * dx + dy * dy > radius_sq or abs(points[i, 2] - cz) > hh:
                continue
            if abs(c * dx + s * dy) <= hl and abs(-s * dx + c * dy) <= hw:
                total += 1
        counts[b] = total
    return counts
