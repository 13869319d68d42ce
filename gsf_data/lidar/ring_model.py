"""A LiDAR's beams as learnt from one scan, applied to the next scans of the same sensor.

Finding the beams in a cloud (`ring_recovery`) searches for the sensor's optical centre and
tilt and grows the beam lines from far returns inward; that costs tens of milliseconds per
scan. The sensor does not change within a log, so the lines it found (intercept: the beam's
elevation; slope: the laser's offset in the head) and the optical centre hold for its later
scans, and each of their points only needs its nearest line: `RingModel.rings`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.lidar.beam_lines import BeamLines, band_margin, nearest_lines
from gsf_data.lidar.elevation_clusters import usable_uv
from gsf_data.lidar.sensor_frame import SensorFrame


@dataclass(frozen=True, eq=False)
class RingModel:
    """frame: the optical centre and spin axis; lines: (B,) beams in that frame; ring_of_line:
    (B,) int64 ring of each line; elevations: (R,) radians ascending, each ring's elevation;
    tolerance: the residual (tan elevation) the lines explain."""

    frame: SensorFrame
    lines: BeamLines
    ring_of_line: np.ndarray
    elevations: np.ndarray
    tolerance: float

    def rings(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, float]:
        """(N,) int16 ring of each point of a scan of the same sensor (x, y, z: (N,) metres,
        sensor frame, any order), and the confidence: the share of usable returns in the
        inner half of their band and within the tolerance of their line."""
        x, y, z = (np.asarray(a, np.float64) for a in (x, y, z))
        index, u, v, _ = usable_uv(x, y, z, self.frame)
        # in the points' own order: sorting them by elevation first costs more than it saves
        label, residual, gap, _ = nearest_lines(u, v, self.lines)
        ring = np.zeros(len(x), np.int64)
        ring[index] = self.ring_of_line[label]
        lost = np.ones(len(x), bool)
        lost[index] = False
        if lost.any():  # unusable points: the ring nearest their elevation where they have one
            fx, fy, fz = self.frame.apply(x[lost], y[lost], z[lost])
            seen = np.nan_to_num(np.arctan2(fz, np.hypot(fx, fy)))
            ring[lost] = nearest_sorted(self.elevations, seen)
        explained = (band_margin(residual, gap) < 0.5) & (np.abs(residual) <= self.tolerance)
        confidence = float(np.mean(explained)) if len(explained) else 1.0
        return ring.astype(np.int16), confidence


def nearest_sorted(sorted_values: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest entry of ascending `sorted_values` to each query."""
    if len(sorted_values) == 1:
        return np.zeros(len(query), np.int64)
    right = np.clip(np.searchsorted(sorted_values, query), 1, len(sorted_values) - 1)
    left = right - 1
    pick_left = np.abs(query - sorted_values[left]) <= np.abs(query - sorted_values[right])
    return np.where(pick_left, left, right).astype(np.int64)
