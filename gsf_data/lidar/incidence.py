"""The angle between each LiDAR beam and the surface it hit, from the scan's range image: what
an incidence-aware detection map (`pd_map`) reads."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from gsf_data.store.lidar_scan import LidarScan


def incidence_deg(scan: LidarScan, ring: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """(N,) angle (degrees) between each beam and the surface normal, from the range image."""
    return _incidence_kernel(
        scan.x,
        scan.y,
        scan.z,
        ring.astype(np.int64),
        columns.astype(np.int64),
        int(ring.max()) + 1,
        int(columns.max()) + 1,
    )


@numba.njit(cache=True)
def _incidence_kernel(
    x: npt.NDArray[np.floating[Any]],
    y: npt.NDArray[np.floating[Any]],
    z: npt.NDArray[np.floating[Any]],
    ring: npt.NDArray[np.int64],
    column: npt.NDArray[np.int64],
    rings: int,
    columns: int,
) -> npt.NDArray[np.float64]:
    """Normals from the cross product of the horizontal and vertical neighbours in the range
    image; 0 degrees (head-on) where a neighbour is missing."""
    image = np.full((rings, columns), -1, np.int64)
    for i in range(x.shape[0]):
        image[ring[i], column[i]] = i
    out = np.zeros(x.shape[0])
    for i in range(x.shape[0]):
        r, c = ring[i], column[i]
        right = image[r, (c + 1) % columns]
        up = image[r + 1, c] if r + 1 < rings else -1
        if right < 0 or up < 0:
            continue
        ax, ay, az = x[right] - x[i], y[right] - y[i], z[right] - z[i]
        bx, by, bz = x[up] - x[i], y[up] - y[i], z[up] - z[i]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        norm_n = np.sqrt(nx * nx + ny * ny + nz * nz)
        norm_d = np.sqrt(x[i] * x[i] + y[i] * y[i] + z[i] * z[i])
        if norm_n == 0 or norm_d == 0:
            continue
        cos = abs(nx * x[i] + ny * y[i] + nz * z[i]) / (norm_n * norm_d)
        out[i] = np.degrees(np.arccos(min(cos, 1.0)))
    return out
