"""The SE(3) point transform as a numba function, for per-point loops inside other kernels.

Kept apart from `se3` so that reading a dataset (boxes, poses) never imports numba: a command
such as `gsf-data info` starts in a fraction of the time numba's import takes.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def transform_point(
    a_from_b: np.ndarray, x: float, y: float, z: float
) -> tuple[float, float, float]:
    """One point (metres, frame b) in frame a, for per-point loops inside numba kernels."""
    T = a_from_b
    return (
        T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3],
        T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3],
        T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3],
    )
