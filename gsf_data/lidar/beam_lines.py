"""Beams of a spinning LiDAR as straight lines in the (1 / range, tan elevation) plane.

Each laser of a spinning head fires from its own origin, a few centimetres from the sensor's
optical centre, while drivers place every point as seen from that centre. With r the
horizontal range, u = 1 / r and v = z / r (the tangent of the elevation seen from the centre),
a laser of elevation b whose origin sits dz above the centre puts its points on the line
v = tan(b) + dz * u; an origin n out along the beam's azimuth adds -n * tan(b) * u. Range
noise moves a point along its ray, so it stays on its line. Far returns (u near 0) sit at the
intercepts whatever the offsets; near ones are moved by them: two beams 0.1 deg apart whose
lasers sit 3 cm apart cross at about 17 m.

Here: nearest lines (numba), per-line least squares, and the elevation histogram's peaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

MIN_BEAM_POINTS = 5  # a real VLP-16 scan has a beam with 18 returns; strays are isolated
BIN_DEG = 0.01  # histogram resolution: beams 0.1 deg apart are 10 bins apart
VALLEY_RATIO = 0.5  # two peaks are two beams where the density between falls below this share
SIGNIFICANCE = 3.0  # ...and by this many standard deviations of counting noise
SLOPE_SPREAD_M = 0.01  # how far a laser's offset typically strays from its neighbours'
DEFAULT_NOISE = 2e-5  # tan elevation: float32 coordinates of returns at tens of metres
MAX_SLOPE_STEP_M = 0.1  # largest offset of a laser from its neighbours' (HDL-64E's blocks: 8 cm)


@dataclass(frozen=True)
class BeamLines:
    """Beams as lines v = intercept + slope * u in the (u = 1 / r, v = z / r) plane.

    intercept: (B,) tangent of each beam's elevation, ascending. slope: (B,) metres, the
    laser's effective vertical offset from the optical centre.
    """

    intercept: np.ndarray
    slope: np.ndarray

    @property
    def elevations(self) -> np.ndarray:
        """(B,) radians, ascending."""
        angles: np.ndarray = np.arctan(self.intercept)
        return angles

    def take(self, keep: np.ndarray) -> BeamLines:
        """The lines selected by a (B,) mask or index array."""
        return BeamLines(self.intercept[keep], self.slope[keep])


def nearest_lines(
    u: np.ndarray, v: np.ndarray, lines: BeamLines
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each point's nearest line at its own u: (N,) int64 label, (N,) signed residual in v,
    (N,) distance in v from that line to the nearest other line there and (N,) distance
    from the point to the second nearest line (both inf where there is one line).

    Lines are searched outwards from the intercept nearest v, and the search stops where
    even the steepest slope cannot bring a line nearer (points sorted by v run fastest).
    """
    steepest = float(np.abs(lines.slope).max()) if len(lines.slope) else 0.0
    return _nearest_kernel(u, v, lines.intercept, lines.slope, steepest)


@numba.njit(cache=True)
def _nearest_kernel(
    u: np.ndarray, v: np.ndarray, intercept: np.ndarray, slope: np.ndarray, steepest: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n, b = u.shape[0], intercept.shape[0]
    label = np.zeros(n, np.int64)
    residual = np.zeros(n)
    gap = np.full(n, np.inf)
    runner = np.full(n, np.inf)
    if b == 0:
        return label, residual, gap, runner
    for i in range(n):
        reach = steepest * u[i]
        best, second, k = np.inf, np.inf, 0
        start = np.searchsorted(intercept, v[i])
        for direction in (-1, 1):
            j = start if direction > 0 else start - 1
            while 0 <= j < b and abs(v[i] - intercept[j]) - reach <= second:
                d = abs(v[i] - intercept[j] - slope[j] * u[i])
                if d < best:
                    best, second, k = d, best, j
                elif d < second:
                    second = d
                j += direction
        own = intercept[k] + slope[k] * u[i]
        label[i], residual[i], runner[i] = k, v[i] - own, second
        other = np.inf
        for direction in (-1, 1):
            j = k + direction
            while 0 <= j < b and abs(intercept[j] - intercept[k]) - 2 * reach <= other:
                other = min(other, abs(intercept[j] + slope[j] * u[i] - own))
                j += direction
        gap[i] = other
    return label, residual, gap, runner


def band_margin(residual: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """(N,) |residual| over half the gap to the nearest other line (0 where there is none):
    below 0.5, a point lies in the inner half of its band."""
    half = np.where(np.isfinite(gap), np.maximum(gap / 2, 1e-12), 1.0)
    margin: np.ndarray = np.where(np.isfinite(gap), np.abs(residual) / half, 0.0)
    return margin


def line_sums(
    u: np.ndarray, v: np.ndarray, label: np.ndarray, use: np.ndarray, b: int
) -> np.ndarray:
    """(b, 5) per line: count, sum of u, of v, of u^2 and of u * v over the points `use`."""
    return _sums_kernel(u, v, label, use, b)


@numba.njit(cache=True)
def _sums_kernel(
    u: np.ndarray, v: np.ndarray, label: np.ndarray, use: np.ndarray, b: int
) -> np.ndarray:
    sums = np.zeros((b, 5))
    for i in range(u.shape[0]):
        if use[i]:
            k = label[i]
            sums[k, 0] += 1.0
            sums[k, 1] += u[i]
            sums[k, 2] += v[i]
            sums[k, 3] += u[i] * u[i]
            sums[k, 4] += u[i] * v[i]
    return sums


def label_medians(values: np.ndarray, label: np.ndarray, b: int) -> np.ndarray:
    """(b,) median of `values` (N,) per label 0..b-1 (the lower middle of an even count;
    nan for a label without values), of every k-th value where there are over 50,000."""
    step = max(1, len(values) // 50_000)
    values, label = values[::step], label[::step]
    order = np.lexsort((values, label))
    bounds = np.searchsorted(label[order], np.arange(b + 1))
    count = np.diff(bounds)
    middle = values[order][np.minimum(bounds[:-1] + (count - 1) // 2, len(values) - 1)]
    medians: np.ndarray = np.where(count > 0, middle, np.nan)
    return medians


def prior_weight(noise: float) -> float:
    """The pseudo-weight (points * u^2) of the slope prior for residuals of standard
    deviation `noise` (tan elevation): a slope fitted from points spanning less range than
    this in sum of squares is more noise than offset. Exact coordinates fix a slope from
    any spread of ranges; those of a motion-compensated sweep need a wide one."""
    return max((noise / SLOPE_SPREAD_M) ** 2, 1e-10)


def fixed_slopes(sums: np.ndarray, weight: float) -> np.ndarray:
    """(b,) bool: lines whose points, by their (b, 5) sums, span enough range to fix a
    slope against a prior of `weight` (`prior_weight`)."""
    n, su, _, suu, _ = sums.T
    fixed: np.ndarray = suu - su**2 / np.maximum(n, 1) > 100 * weight
    return fixed


def slope_prior(lines: BeamLines, fixed: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The slope expected of beams at tangents `at` (any shape): the running median (over
    five) of the fixed lines' slopes, interpolated in elevation. Neighbouring lasers sit at
    similar heights (a stack behind one lens, HDL-64E's two blocks), so a beam whose returns
    lie at one range (a ring on flat ground) borrows its neighbours' offset."""
    if not fixed.any():
        return np.zeros(np.shape(at))
    order = np.argsort(lines.intercept[fixed], kind="stable")
    known, slope = lines.intercept[fixed][order], lines.slope[fixed][order]
    pad = np.pad(slope, 2, mode="edge")
    smooth = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
    prior: np.ndarray = np.interp(at, known, smooth)
    return prior


def solve_lines(lines: BeamLines, sums: np.ndarray, weight: float) -> tuple[BeamLines, np.ndarray]:
    """Each line's least-squares fit from its (b, 5) sums, the slope pulled towards
    `slope_prior` with `weight` (`prior_weight`) and kept within MAX_SLOPE_STEP_M of it
    (the intercept then fitted for that slope); lines without points keep theirs. Returns
    the lines sorted by intercept and that order (b,)."""
    n, su, sv, suu, suv = sums.T
    prior = slope_prior(lines, fixed_slopes(sums, weight), lines.intercept)
    a22, b2 = suu + weight, suv + weight * prior
    ok = n > 0
    det = np.where(ok, n * a22 - su**2, 1.0)
    slope = np.where(ok, (n * b2 - su * sv) / det, lines.slope)
    # a laser sits centimetres from its neighbours: a steeper line joins two beams' returns
    slope = np.clip(slope, prior - MAX_SLOPE_STEP_M, prior + MAX_SLOPE_STEP_M)
    intercept = np.where(ok, (sv - su * slope) / np.maximum(n, 1), lines.intercept)
    order = np.argsort(intercept, kind="stable")
    return BeamLines(intercept[order], slope[order]), order


def fit_labelled(
    u: np.ndarray, v: np.ndarray, label: np.ndarray, b: int, floor: float
) -> tuple[BeamLines, float]:
    """(b,) lines in label order (intercepts need not ascend) through the points of each
    label 0..b-1, and the residual tolerance they explain: from flat lines at each label's
    median, rounds of least squares on the points in the inner half of their own line's
    band and within the tolerance, four robust standard deviations of those residuals (at
    least `floor`), so that a share of returns on wrong labels hardly moves the lines. A
    label without points gets a flat line at the median tangent of all."""
    start = label_medians(v, label, b)
    lines = BeamLines(np.nan_to_num(start, nan=float(np.median(v))), np.zeros(b))
    use, tolerance = own_margin(u, v, label, lines) < 0.5, np.inf
    for _ in range(4):
        weight = prior_weight(DEFAULT_NOISE if np.isinf(tolerance) else tolerance / 4)
        solved, order = solve_lines(lines, line_sums(u, v, label, use, b), weight)
        back = np.empty(b, np.int64)
        back[order] = np.arange(b)
        lines = solved.take(back)
        off = np.abs(v - lines.intercept[label] - lines.slope[label] * u)
        inner = own_margin(u, v, label, lines) < 0.5
        if inner.any():
            tolerance = max(floor, 4 * 1.4826 * float(np.median(off[inner])))
        use = inner & (off <= tolerance)
    return lines, float(tolerance)


def own_margin(u: np.ndarray, v: np.ndarray, label: np.ndarray, lines: BeamLines) -> np.ndarray:
    """(N,) `band_margin` of every point with respect to its own line `label` (lines in
    label order): |residual| over half the distance to the nearest other line at its u."""
    order = np.argsort(lines.intercept, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    ranked = lines.take(order)
    steepest = float(np.abs(lines.slope).max()) if len(lines.slope) else 0.0
    gap = _gap_kernel(u, ranked.intercept, ranked.slope, steepest, rank[label])
    residual = v - lines.intercept[label] - lines.slope[label] * u
    return band_margin(residual, gap)


@numba.njit(cache=True)
def _gap_kernel(
    u: np.ndarray, intercept: np.ndarray, slope: np.ndarray, steepest: float, own: np.ndarray
) -> np.ndarray:
    """(N,) distance in v, at each point's u, from its line `own` (index into the ascending
    `intercept`) to the nearest other line (inf: one line)."""
    n, b = u.shape[0], intercept.shape[0]
    gap = np.full(n, np.inf)
    for i in range(n):
        k, reach = own[i], 2 * steepest * u[i]
        at = intercept[k] + slope[k] * u[i]
        for direction in (-1, 1):
            j = k + direction
            while 0 <= j < b and abs(intercept[j] - intercept[k]) - reach <= gap[i]:
                gap[i] = min(gap[i], abs(intercept[j] + slope[j] * u[i] - at))
                j += direction
    return gap


def elevation_peaks(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elevation peaks of points with tangents `v`: (P,) ascending tangents, (P,) number of
    points in each peak's basin and (P,) width (degrees) of its core, the bins above half
    its height. Peaks with fewer than MIN_BEAM_POINTS points are left out."""
    if len(v) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    angle = np.rad2deg(np.arctan(v))
    low = float(angle.min())
    bins = np.floor((angle - low) / BIN_DEG).astype(np.int64) + 2
    counts = np.bincount(bins, minlength=int(bins.max()) + 3).astype(np.float64)
    smooth = np.convolve(counts, [0.25, 0.5, 0.25], mode="same")
    owner = _basins(smooth)
    size = len(owner)
    alive = np.flatnonzero(owner == np.arange(size))
    mass = np.bincount(owner[owner >= 0], counts[owner >= 0], size)[alive]
    alive, mass = alive[mass >= MIN_BEAM_POINTS], mass[mass >= MIN_BEAM_POINTS]
    # each peak's centre: the count-weighted mean of its core
    core = (owner >= 0) & (smooth >= 0.5 * smooth[np.maximum(owner, 0)])
    weight = np.bincount(owner[core], counts[core], size)[alive]
    centre = np.bincount(owner[core], counts[core] * np.arange(size)[core], size)[alive]
    width = np.bincount(owner[core], minlength=size)[alive] * BIN_DEG
    at = centre / np.maximum(weight, 1e-12)
    tangent: np.ndarray = np.tan(np.deg2rad(low + (at - 2 + 0.5) * BIN_DEG))
    return tangent, mass, width


@numba.njit(cache=True)
def _basins(smooth: np.ndarray) -> np.ndarray:
    """(n,) the peak bin owning each histogram bin (-1: empty). Bins are flooded from the
    highest down; where two basins meet, the lower peak survives only if the saddle is below
    VALLEY_RATIO times its height and lower by SIGNIFICANCE times the counting noise of the
    two (1-2-1 smoothed Poisson counts: a standard deviation of 0.61 sqrt(count))."""
    n = smooth.shape[0]
    parent = np.full(n, -1, np.int64)
    for i in np.argsort(-smooth):
        if smooth[i] <= 0:
            break
        left = _root(parent, i - 1) if i > 0 and parent[i - 1] >= 0 else -1
        right = _root(parent, i + 1) if i + 1 < n and parent[i + 1] >= 0 else -1
        if left < 0 and right < 0:
            parent[i] = i
        elif right < 0 or left == right:
            parent[i] = left
        elif left < 0:
            parent[i] = right
        else:
            high, low = (left, right) if smooth[left] >= smooth[right] else (right, left)
            parent[i] = high
            peak, saddle = smooth[low], smooth[i]
            noise = 0.61 * np.sqrt(peak + saddle)
            if saddle > VALLEY_RATIO * peak or peak - saddle < SIGNIFICANCE * noise:
                parent[low] = high
    for i in range(n):
        if parent[i] >= 0:
            parent[i] = _root(parent, i)
    return parent


@numba.njit(cache=True)
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        i = parent[i]
    return i
