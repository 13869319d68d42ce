"""The beams of a spinning LiDAR found from the elevations of its points alone, in any order.

Every beam is a line in the (u = 1 / r, v = tan elevation) plane (`beam_lines`), seen from
the optical centre about the spin axis (`sensor_frame`). Beams are found from far to near,
in tiers of horizontal range, so that each line is known before its returns get near enough
for the lasers' offsets to move them across other beams: the farthest tier's elevation
histogram gives the first beams (peaks at 0.01 deg, split where the valley between two
falls below half the lower one); each nearer tier gives every point its nearest line, looks
for new beams among the points no line explains (beams seen only near, such as the steepest
ones that only reach the ground) and refits every line, its slope pulled towards its
neighbours' where its points span too little range to fix it. Last, twin lines are merged,
lines another line explains as well are dropped and every point takes its nearest line.

Measured on synthetic scans (16 to 128 beams, beams 0.1 deg apart, lasers up to 4 cm off
the centre, any order) and on real VLP-16, VLP-32C, XT16 and KITTI scans: at least 99 % of
the returns on the right ring. Not handled: elevation noise of 0.01 deg and more on beams
under 0.2 deg apart, lasers scattered centimetres apart at random on such beams (their lines
cross at 5-30 m, and a beam seen only where it crosses cannot be told), and motion-smeared
sweeps (nuScenes: beams below -20 deg, seen only within 5 m, smear by a degree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.lidar.beam_lines import (
    BIN_DEG,
    MIN_BEAM_POINTS,
    BeamLines,
    band_margin,
    elevation_peaks,
    fit_labelled,
    fixed_slopes,
    label_medians,
    line_sums,
    nearest_lines,
    own_margin,
    prior_weight,
    slope_prior,
    solve_lines,
)
from gsf_data.lidar.sensor_frame import SensorFrame, find_frame

# horizontal range tiers (metres), far to near; a tier with too few points joins the next
TIER_EDGES_M = (40.0, 20.0, 10.0, 5.0, 2.5, 1.25, 0.6)
MIN_RANGE_M = 0.3  # nearer points have no usable elevation (the ego's own body, the housing)
MIN_TIER_POINTS = 300
TWIN_SLOPE_M = 0.02  # a twin line's slope may stray this far from its neighbours'
REGULAR_SHARE = 0.05  # spacings of a regular fan agree within this share (`fill_gaps`)
TOLERANCE_FLOOR = np.deg2rad(0.005)  # elevation residual every line explains (float32, jitter)


@dataclass(frozen=True)
class Bands:
    """Every point's beam and how well the bands explain it.

    lines: the beams, ascending, in `frame`. label: (N,) int64 beam of every point, -1 where
    unusable (not finite, or nearer than MIN_RANGE_M horizontally). margin: (N,)
    `band_margin` (< 0.5: in the inner half of its band; inf where unusable). residual:
    (N,) |tan elevation - its line| (inf where unusable). far: (N,) bool, the farthest
    tier, whose points judge whether the cloud is banded at all; far_range_m: its nearest
    horizontal range. tolerance: the residual (tan elevation) the lines explain, four
    robust standard deviations. frame: the optical centre and spin axis.
    """

    lines: BeamLines
    label: np.ndarray
    margin: np.ndarray
    residual: np.ndarray
    far: np.ndarray
    far_range_m: float
    tolerance: float
    frame: SensorFrame


def usable_uv(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, frame: SensorFrame
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M,) indices of the usable points of an (N,)-point cloud (finite, beyond MIN_RANGE_M
    horizontally in `frame`), their (M,) u = 1 / r, (M,) v = tan(elevation) and (M,) r."""
    fx, fy, fz = frame.apply(
        np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(z, np.float64)
    )
    r = np.hypot(fx, fy)
    index = np.flatnonzero(np.isfinite(r) & np.isfinite(fz) & (r > MIN_RANGE_M))
    return index, 1.0 / r[index], fz[index] / r[index], r[index]


def fit_bands(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, initial: BeamLines | None = None
) -> Bands:
    """Beams and every point's beam for an (N,)-point cloud in its sensor frame (metres).

    initial: lines to start from (a beam table's): then the cloud's frame is taken as it is,
    no beam is added or dropped, and any number of points will do. Without, raises
    ValueError when fewer than MIN_TIER_POINTS points are usable.
    """
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    frame = find_frame(x[finite], y[finite], z[finite]) if initial is None else SensorFrame()
    index, u, v, r = usable_uv(x, y, z, frame)
    # in order of elevation, neighbouring points search the same lines (three times faster)
    order = np.argsort(v, kind="stable")
    index, u, v, r = index[order], u[order], v[order], r[order]
    tiers = _tiers(r)
    if initial is not None:
        lines, tiers = initial, tiers or [np.arange(len(index))]
    elif not tiers:
        raise ValueError(f"{len(index)} usable points, expected at least {MIN_TIER_POINTS}")
    else:
        first, _, _ = elevation_peaks(v[tiers[0]])
        if not len(first):  # no peak of MIN_BEAM_POINTS: one band, judged by the caller
            first = np.array([float(np.median(v[tiers[0]]))])
        lines = BeamLines(first, np.zeros(len(first)))
    done = np.zeros((len(lines.intercept), 5))  # finished tiers' sums: their points stay put
    tolerance = TOLERANCE_FLOOR
    for k, tier in enumerate(tiers):
        if k and initial is None:
            lines, done = _grow(lines, done, u[tier], v[tier], tolerance)
        lines, done, sums, tolerance = _refit(lines, done, u[tier], v[tier], tolerance)
        done = done + sums
    lines, _, _, tolerance = _refit(lines, np.zeros_like(done), u, v, tolerance, rounds=1)
    if initial is None:
        lines, label, residual, gap = _prune(lines, u, v, tolerance)
    else:
        label, residual, gap, _ = nearest_lines(u, v, lines)
    full_label = np.full(len(x), -1, np.int64)
    full_label[index] = label
    margin, off = np.full(len(x), np.inf), np.full(len(x), np.inf)
    margin[index], off[index] = band_margin(residual, gap), np.abs(residual)
    far = np.zeros(len(x), bool)
    far[index[tiers[0]]] = True
    far_range = float(r[tiers[0]].min()) if len(tiers[0]) else 0.0
    return Bands(lines, full_label, margin, off, far, far_range, tolerance, frame)


def labelled_fit(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, ring: np.ndarray, frame: SensorFrame
) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """How well lines fitted through the points of each ring (any labelling, e.g. from scan
    order) explain them: (N,) `band_margin` and (N,) |residual| of every point with respect
    to its own ring's line (inf where unusable), the residual tolerance of the fit
    (`fit_labelled`), and whether the median elevations of the rings with MIN_BEAM_POINTS
    points or more ascend (a line's intercept would not do: that of a ring seen only near,
    through an ego's motion, can land anywhere)."""
    index, u, v, _ = usable_uv(x, y, z, frame)
    margin, off = np.full(len(x), np.inf), np.full(len(x), np.inf)
    if len(index) == 0:
        return margin, off, TOLERANCE_FLOOR, True
    label = np.asarray(ring, np.int64)[index]
    b = int(label.max()) + 1
    lines, tolerance = fit_labelled(u, v, label, b, TOLERANCE_FLOOR)
    margin[index] = own_margin(u, v, label, lines)
    off[index] = np.abs(v - lines.intercept[label] - lines.slope[label] * u)
    seen = np.bincount(label, minlength=b) >= MIN_BEAM_POINTS
    medians = label_medians(v, label, b)[seen]
    return margin, off, tolerance, bool(np.all(np.diff(medians) > 0))


def _tiers(r: np.ndarray) -> list[np.ndarray]:
    """Indices of the points in each range tier, far to near, each with MIN_TIER_POINTS or
    more (a small tier joins the next nearer one; a small last tier joins the one before)."""
    edges = [np.inf, *TIER_EDGES_M, MIN_RANGE_M]
    tier = np.searchsorted(-np.asarray(edges[1:]), -r, side="right")
    order = np.argsort(tier, kind="stable")
    bounds = np.searchsorted(tier[order], np.arange(len(edges)))
    tiers: list[np.ndarray] = []
    pending = np.zeros(0, np.int64)
    for k in range(len(edges) - 1):
        pending = np.concatenate([pending, order[bounds[k] : bounds[k + 1]]])
        if len(pending) >= MIN_TIER_POINTS:
            tiers.append(pending)
            pending = np.zeros(0, np.int64)
    if len(pending) and tiers:
        tiers[-1] = np.concatenate([tiers[-1], pending])
    return tiers


def _refit(
    lines: BeamLines,
    done: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    tolerance: float,
    rounds: int = 2,
) -> tuple[BeamLines, np.ndarray, np.ndarray, float]:
    """Rounds of nearest line, then line fit on the points in the inner half of their band
    (plus the finished tiers' sums `done`, (B, 5)). Returns the lines, `done` in their new
    order, these points' sums (B, 5) for the final lines and the residual tolerance: four
    robust standard deviations of the inner points' residuals, at least TOLERANCE_FLOOR."""
    for _ in range(rounds):
        label, residual, gap, _ = nearest_lines(u, v, lines)
        inner = band_margin(residual, gap) < 0.5
        sums = done + line_sums(u, v, label, inner, len(done))
        lines, order = solve_lines(lines, sums, prior_weight(tolerance / 4))
        done = done[order]
    label, residual, gap, _ = nearest_lines(u, v, lines)
    inner = band_margin(residual, gap) < 0.5
    if inner.sum() > 10:
        spread = 1.4826 * np.median(np.abs(residual[inner]))
        tolerance = max(TOLERANCE_FLOOR, 4.0 * float(spread))
    return lines, done, line_sums(u, v, label, inner, len(done)), tolerance


def _grow(
    lines: BeamLines, done: np.ndarray, u: np.ndarray, v: np.ndarray, tolerance: float
) -> tuple[BeamLines, np.ndarray]:
    """Lines plus new beams among the points of a tier that no line explains (farther from
    their nearest line than the tolerance and than a quarter of the way to the next); `done`
    (B, 5) follows the new order.

    Candidates are the narrow peaks of those points' far-field elevations (with their
    neighbours' offsets; no wider than two tolerances and the blur of the offsets' spread
    across the tier), taken from the largest: each must lie two tolerances from every line
    and accepted candidate, and fit the known pattern (`_admissible`), unless it falls in
    the band of a line that explains under a third of its own points here (two beams whose
    lines cross in a farther tier's returns gave one line there, and split apart here).
    """
    label, residual, gap, _ = nearest_lines(u, v, lines)
    unexplained = (np.abs(residual) > tolerance) & (band_margin(residual, gap) > 0.5)
    if unexplained.sum() < MIN_BEAM_POINTS:
        return lines, done
    b = len(lines.intercept)
    weak = np.bincount(label, ~unexplained, b) < np.bincount(label, minlength=b) / 3
    fixed = fixed_slopes(done, prior_weight(tolerance / 4))
    lost = np.flatnonzero(unexplained)
    new, mass, width = elevation_peaks(v[lost] - slope_prior(lines, fixed, v[lost]) * u[lost])
    spread = np.percentile(np.abs(lines.slope - slope_prior(lines, fixed, lines.intercept)), 90)
    blur = float(spread * np.subtract(*np.percentile(u, [95, 5])))
    narrow = max(3 * BIN_DEG, np.rad2deg(2 * tolerance + blur))
    accepted: list[float] = []
    for k in np.argsort(-mass, kind="stable"):
        known = np.sort(np.concatenate([lines.intercept, accepted]))
        if width[k] > narrow or np.abs(known - new[k]).min() <= 2 * tolerance:
            continue
        if weak[int(np.argmin(np.abs(lines.intercept - new[k])))] or _admissible(known, new[k]):
            accepted.append(float(new[k]))
    if not accepted:
        return lines, done
    intercept = np.concatenate([lines.intercept, accepted])
    order = np.argsort(intercept, kind="stable")
    slope = np.concatenate([lines.slope, slope_prior(lines, fixed, np.array(accepted))])
    grown = BeamLines(intercept[order], slope[order])
    label, _, _, _ = nearest_lines(u, v, grown)
    keep = (order < b) | (np.bincount(label, minlength=len(order)) >= MIN_BEAM_POINTS)
    done = np.concatenate([done, np.zeros((len(accepted), 5))])[order]
    return grown.take(keep), done[keep]


def _admissible(known: np.ndarray, new: float) -> bool:
    """Whether a beam at tangent `new` fits among the known beams' ascending tangents.

    Beyond the outermost beam, it must lie at least half the outermost spacing away; between
    two beams, their gap must be at least 1.6 times the spacing on either side (a beam the
    farther tiers missed leaves a double gap) and the new beam a quarter of it from both.
    Near returns smeared by the ego's motion or off its own body are thus kept from
    splitting a regular pattern.
    """
    b = len(known)
    k = int(np.searchsorted(known, new))
    if b < 2:
        return True
    if k == 0 or k == b:
        edge, inner = (0, 1) if k == 0 else (b - 1, b - 2)
        return bool(abs(new - known[edge]) >= 0.5 * abs(known[edge] - known[inner]))
    gap = known[k] - known[k - 1]
    sides = [known[j + 1] - known[j] for j in (k - 2, k) if 0 <= j < b - 1]
    wide = gap >= 1.6 * max(sides, default=0.0)
    centred = min(new - known[k - 1], known[k] - new) >= 0.25 * gap
    return bool(wide and centred)


def _prune(
    lines: BeamLines, u: np.ndarray, v: np.ndarray, tolerance: float
) -> tuple[BeamLines, np.ndarray, np.ndarray, np.ndarray]:
    """Lines without MIN_BEAM_POINTS points of their own dropped, twins merged (`_twin`),
    and lines whose points another line explains as well (within the tolerance) for the
    most part: a beam whose far returns split into two histogram peaks gives two lines
    crossing in its points. One line at a time, each time refitting the rest. Returns the
    lines and every point's label, residual and gap (as `nearest_lines`)."""
    while True:
        label, residual, gap, runner = nearest_lines(u, v, lines)
        b = len(lines.intercept)
        count = np.bincount(label, minlength=b)
        shared = np.bincount(label, runner <= tolerance, b) / np.maximum(count, 1)
        drop = count < MIN_BEAM_POINTS
        if drop.all():
            drop[int(np.argmax(count))] = False
        twin = _twin(lines, u, v, label, tolerance) if not drop.any() else -1
        if twin >= 0:  # of the two, the line with fewer points goes
            drop[twin if count[twin] < count[twin + 1] else twin + 1] = True
        if not drop.any():
            worst = int(np.argmax(shared))
            if b == 1 or shared[worst] <= 0.5:
                return lines, label, residual, gap
            drop[worst] = True
        lines = lines.take(~drop)
        lines, _, _, _ = _refit(lines, np.zeros((len(lines.intercept), 5)), u, v, tolerance, 1)


def fill_gaps(elevations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absent beams inside a regular fan put back: (R',) ascending elevations (radians) with
    them, and (R,) the index there of each given beam.

    A gap of two (three) times the spacing, within 15 % of the multiple, holds one (two)
    absent beams where the fan is regular around it: two spacings on each side (at an end of
    the fan, the two on its inner side) agreeing within REGULAR_SHARE of their mean. A VLP-16
    whose -1 deg laser saw nothing keeps 16 rings. A fan that is merely uneven (a VLP-32C's
    spacing steps from 0.33 to 0.67 to 1 deg; a wider gap with one spacing beside it) is
    left as found: one beam short is the lesser error than a beam invented. Beams absent
    beyond either end of the fan cannot be told and are not counted.
    """
    e = np.asarray(elevations, np.float64)
    d = np.diff(e)
    out, index = [e[:1]], [0]
    for k, gap in enumerate(d):
        if k == 0 or k == len(d) - 1:  # at an end, the two spacings on the inner side
            sides = list(d[1:3]) if k == 0 else list(d[-3:-1])
        else:
            sides = [d[j] for j in (k - 2, k - 1, k + 1, k + 2) if 0 <= j < len(d)]
        filled = 1
        if len(sides) in (2, 4) and len(d) >= 3:
            spacing = float(np.mean(sides))
            multiple = round(gap / spacing)
            regular = max(sides) - min(sides) <= REGULAR_SHARE * spacing
            if regular and multiple in (2, 3) and abs(gap / spacing - multiple) <= 0.15:
                filled = multiple
        out.append(e[k] + gap * np.arange(1, filled + 1) / filled)
        index.append(index[-1] + filled)
    return np.concatenate(out), np.asarray(index, np.int64)


def _twin(
    lines: BeamLines, u: np.ndarray, v: np.ndarray, label: np.ndarray, tolerance: float
) -> int:
    """k where lines k and k + 1 are one beam, -1 if none: the pair whose points one line
    fits best, if within half the tolerance (root mean square) with a slope within
    TWIN_SLOPE_M of its neighbours'. A beam seen at one range in a far tier (a ring on the
    ground) gets its neighbours' offset there; where that is off, its returns in a nearer
    tier miss it and start a second line."""
    b = len(lines.intercept)
    if b < 2:
        return -1
    sums = line_sums(u, v, label, np.ones(len(u), bool), b)
    pair = sums[:-1] + sums[1:]
    svv = np.bincount(label, v * v, b)
    svv = svv[:-1] + svv[1:]
    n, su, sv, suu, suv = pair.T
    prior = slope_prior(lines, fixed_slopes(sums, prior_weight(tolerance / 4)), lines.intercept)
    prior = (prior[:-1] + prior[1:]) / 2
    det = n * suu - su**2
    slope = np.where(det > 1e-12 * n**2, (n * suv - su * sv) / np.maximum(det, 1e-300), prior)
    slope = np.clip(slope, prior - TWIN_SLOPE_M, prior + TWIN_SLOPE_M)
    a = (sv - su * slope) / np.maximum(n, 1)
    sse = svv - 2 * a * sv - 2 * slope * suv + a * a * n + 2 * a * slope * su + slope**2 * suu
    rms = np.sqrt(np.maximum(sse, 0) / np.maximum(n, 1))
    k = int(np.argmin(rms))
    return k if rms[k] <= tolerance / 2 else -1
