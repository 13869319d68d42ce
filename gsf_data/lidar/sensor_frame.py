"""Where a spinning LiDAR's optical centre and spin axis sit in the frame of its cloud.

Beam elevations are banded as seen from the optical centre, about the spin axis. Drivers
publish points in a frame at that centre, but a cloud may have been moved: the lasers of
KITTI's HDL-64E share offsets of 0.12 and 0.2 m above its origin, nuScenes' sweeps are
shifted about 0.3 m for the ego's motion during the sweep and tilted 0.02 deg. The frame that
makes the elevation histogram sharpest is searched for, and kept only where it sharpens it
clearly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from gsf_data.lidar.beam_lines import BIN_DEG

MAX_SHIFT_M = 1.0  # largest horizontal offset of the optical centre looked for
COMMON_OFFSET_M = 0.5  # largest vertical one (KITTI's HDL-64E: 0.2 m; the ground is farther)
MAX_TILT = np.deg2rad(1.0)  # largest tilt of the spin axis from the cloud's z looked for
ENTROPY_GAIN = 0.1  # nats: least sharpening for which a parameter leaves zero
SAMPLE_POINTS = 8000
ENTROPY_BIN = np.deg2rad(2 * BIN_DEG)
KERNEL = np.exp(-0.5 * np.arange(-4, 5) ** 2.0)  # a Gaussian of one bin


@dataclass(frozen=True)
class SensorFrame:
    """centre: (3,) metres, the optical centre in the cloud's frame; tilt: (2,) the spin
    axis's tilt: rotating the cloud so that z becomes z + tilt[0] x + tilt[1] y (to first
    order, radians) makes it the z axis."""

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def apply(
        self, x: np.ndarray, y: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N,) x, y, z (metres) in the frame of the optical centre and spin axis: moved by
        -centre, then rotated by asin(tilt[0]) about y and by asin(tilt[1]) about x."""
        x, y, z = x - self.centre[0], y - self.centre[1], z - self.centre[2]
        b, g = np.arcsin(self.tilt[0]), np.arcsin(self.tilt[1])
        x1, z1 = x * np.cos(b) - z * np.sin(b), x * np.sin(b) + z * np.cos(b)
        y2, z2 = y * np.cos(g) - z1 * np.sin(g), y * np.sin(g) + z1 * np.cos(g)
        return x1, y2, z2


def find_frame(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> SensorFrame:
    """The frame whose elevation histogram is sharpest (least entropy), searched on up to
    SAMPLE_POINTS of the (N,) finite points beyond 5 m horizontally (all beyond 0.3 m where
    fewer than 1000 are) and within 60 deg of the horizon, one parameter at a time on ever
    finer grids.

    Entropy rather than peak height: with the centre at the ground, the ground alone would
    collapse into one sharp peak. To first order tan(elev) = z / r changes by -dz / r for a
    vertical offset, by tan(elev) (ox x + oy y) / r^2 for a horizontal one and by
    t0 x / r + t1 y / r for the tilt. A parameter that sharpens the histogram by less than
    ENTROPY_GAIN stays zero: a millimetre off moves the elevations of returns at 0.5 m by
    0.1 deg, while sensor-frame clouds gain nothing from any.
    """
    r = np.hypot(x, y)
    # within any spinning LiDAR's fan, and not at the housing
    fan = (np.abs(z) < np.tan(np.deg2rad(60.0)) * r) & (r > 0.3)
    pick = np.flatnonzero((r > 5.0) & fan)
    if len(pick) < 1000:
        pick = np.flatnonzero(fan)
    if len(pick) < 10:
        return SensorFrame()
    pick = pick[:: max(1, len(pick) // SAMPLE_POINTS)]
    u = 1.0 / r[pick]
    columns = np.stack([z[pick] * u, x[pick] * u, y[pick] * u, u])  # v, cos, sin, u
    scale = np.array([MAX_SHIFT_M, MAX_SHIFT_M, COMMON_OFFSET_M, MAX_TILT, MAX_TILT])
    q = np.zeros(5)
    for span, steps in ((1.0, 25), (0.08, 17), (0.01, 11)):  # coarse, then finer about q
        for k in (2, 0, 1, 3, 4):
            trials = np.repeat(q[None, :], steps, axis=0)
            trials[:, k] += scale[k] * np.linspace(-span, span, steps)
            q = trials[int(np.argmin(_entropies(columns, trials)))]
    best = float(_entropies(columns, q[None, :])[0])
    for k in range(5):
        snapped = q.copy()
        snapped[k] = 0.0
        score = float(_entropies(columns, snapped[None, :])[0])
        if score < best + ENTROPY_GAIN:
            q, best = snapped, score
    return SensorFrame(q[:3].copy(), q[3:].copy())


def _entropies(columns: np.ndarray, trials: np.ndarray) -> np.ndarray:
    """(m,) entropy (nats) of the elevation histogram of the points `columns` (4, n: tangent,
    cosine and sine of azimuth, 1 / r) for each of the (m, 5) frames (ox, oy, dz, t0, t1).

    Linear binning at 0.02 deg, then a Gaussian of one bin: a hard histogram would reward
    shifts that only move points off bin edges.
    """
    v, c, s, u = (np.ascontiguousarray(a) for a in columns)
    return _entropy_kernel(
        v, c, s, u, np.ascontiguousarray(trials), ENTROPY_BIN, KERNEL / KERNEL.sum()
    )


@numba.njit(cache=True)
def _entropy_kernel(
    v: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    u: np.ndarray,
    trials: np.ndarray,
    width: float,
    kernel: np.ndarray,
) -> np.ndarray:
    m, n, half = trials.shape[0], v.shape[0], kernel.shape[0] // 2
    out = np.zeros(m)
    w = np.empty(n)
    for t in range(m):
        ox, oy, dz, t0, t1 = trials[t]
        for i in range(n):
            w[i] = v[i] * (1 + (ox * c[i] + oy * s[i]) * u[i]) - dz * u[i] + t0 * c[i] + t1 * s[i]
        low = w.min()
        bins = int((w.max() - low) / width) + 2 + 2 * half
        counts = np.zeros(bins)
        for i in range(n):
            at = (w[i] - low) / width
            k = int(at)
            counts[k + half] += 1 - (at - k)
            counts[k + half + 1] += at - k
        total = 0.0
        for b in range(bins):
            p = 0.0
            for j in range(-half, half + 1):
                if 0 <= b + j < bins:
                    p += kernel[j + half] * counts[b + j]
            p /= n
            if p > 1e-12:
                total -= p * np.log(p)
        out[t] = total
    return out
