"""Recovering the beam (ring) of each point for scans recorded without a ring field.

`recover_rings` takes the calibrated beam table where there is one. Else it finds the beams
from the points' elevations, in any order of points (`elevation_clusters`: far returns show
each beam as a narrow band of elevation, nearer ones follow each laser's own offset from the
optical centre), refuses a cloud whose elevations are not banded (`NotSpinningLidarError`),
and prefers the sensor's own scan order where that explains the bands at least as well:

- "beam_table": the beams found from the elevations each take the nearest calibrated beam
  (the table's bias removed); where none can be found, the table's beams are tracked from
  far to near returns instead.
- "scan_order": spinning sensors report points in a fixed order. Beam after beam (KITTI): a new
  beam starts where the azimuth wraps around; the wrap is looked for both behind and in front
  of the sensor, and the reading whose runs are the most uniform in elevation wins. Firing
  column after firing column (nuScenes, most ROS drivers): a new column starts where the
  elevation falls back; complete columns give each ring's elevation, and the points of every
  column take rings in elevation order, each the nearest ring above the previous one.
- "elevation_clusters": beams as lines of tan(elevation) against 1 / range, found from far to
  near (`elevation_clusters.fit_bands`).

Rings are numbered from 0 at the lowest elevation, as everywhere in gsf, from the lowest beam
that has returns: an absent beam inside a regular fan keeps its number (`fill_gaps`), one
absent beyond either end of the fan cannot be told and is not counted.

Confidence, for every method: the share of usable returns (finite, beyond 0.3 m
horizontally) that their ring explains: within the noise of the line fitted through their
ring's returns (four robust standard deviations, at least 0.005 deg) and nearer it than
halfway to the nearest other ring's line at their range. Cleanly separated rings give 1; a
share f of returns on wrong rings gives about 1 - f, and so does a share f of returns where
two rings' lines cross or that an ego's motion smeared; rings out of elevation order give 0.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from gsf_data.errors import GsfError
from gsf_data.geometry.spherical import azimuth, elevation
from gsf_data.lidar.beam_lines import BeamLines
from gsf_data.lidar.elevation_clusters import (
    MIN_RANGE_M,
    Bands,
    fill_gaps,
    fit_bands,
    labelled_fit,
    usable_uv,
)
from gsf_data.lidar.firing_order import firing_rings
from gsf_data.lidar.ring_model import RingModel, nearest_sorted
from gsf_data.lidar.sensor_frame import SensorFrame

FAR_POINT_RANGE = 15.0  # metres: beyond this a laser's height offset changes elevation little
MIN_RUN_POINTS = 50
MIN_POINTS = 1000  # usable returns below which a cloud is too small to tell its beams
MAX_GAP_SHARE = 0.1  # far returns between bands above which elevations are not banded
MAX_BAND_DEG = 0.5  # a lone band wider than this is a continuum of elevations, not a beam
TABLE_BIAS_DEG = 0.5  # largest error of a beam table's elevations looked for
# a beam found this far from its table beam (the bias removed) means the table is another
# sensor's; a correct one is within a few hundredths of a degree
TABLE_FIT_DEG = 0.5
MIN_TABLE_SHARE = 0.8  # share of returns a table's beams must explain where none are found
RELIABLE_RANGE_M = 10.0  # scan order and clusters are compared on returns beyond this
SCAN_ORDER_SLACK = 0.01  # confidence scan order may lose to clusters and still be preferred
ASK_TABLE = "give the sensor's beam table"


class NotSpinningLidarError(GsfError):
    """Points whose elevations do not show a spinning LiDAR's beams (a solid-state or MEMS
    scan, uniformly spread directions) or too few points to tell; the message says what was
    measured and what was expected."""


class TooFewReturnsError(NotSpinningLidarError):
    """A cloud with too few usable returns to tell whether it shows beams (a partial scan):
    another scan of the same sensor may tell."""


class BeamTableMismatchError(GsfError):
    """A beam table whose beams are not the scan's (another sensor's table); `detail` names
    the beam that does not fit."""

    def __init__(self, detail: str) -> None:
        super().__init__(
            f"the beam table does not fit the scan: {detail}; expected every beam within "
            f"{TABLE_FIT_DEG} deg of one (is it this sensor's table?)"
        )
        self.detail = detail


@dataclass(frozen=True)
class RingRecovery:
    """ring: (N,) int16 per point, 0 = lowest beam; elevations: (R,) radians ascending, each
    ring's elevation (beam table, elevation clusters: the beam's far-field elevation about
    the optical centre; scan order: the median elevation of its returns as seen from the
    cloud's origin); method: "beam_table", "scan_order", "elevation_clusters" or "empty";
    confidence: in [0, 1], as the module says. beam_spacing_deg: the smallest spacing
    between neighbouring rings (nan for fewer than two); missing_rings: rings numbered
    inside the fan that have no returns (`fill_gaps`); model: the beams found (beam table,
    elevation clusters), which give the same sensor's later scans their rings fast
    (`RingModel.rings`), None for scan order."""

    ring: np.ndarray
    elevations: np.ndarray
    method: str
    confidence: float
    beam_spacing_deg: float = float("nan")
    missing_rings: tuple[int, ...] = ()
    model: RingModel | None = None

    @property
    def num_rings(self) -> int:
        return len(self.elevations)

    def summary(self) -> str:
        """One line, e.g. "16 rings (elevation_clusters, confidence 0.99)"."""
        line = f"{self.num_rings} rings ({self.method}, confidence {self.confidence:.2f})"
        if self.missing_rings:
            line += f", without returns: ring {', '.join(map(str, self.missing_rings))}"
        return line


def recover_rings(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, beam_elevations: np.ndarray | None = None
) -> RingRecovery:
    """Rings for an (N,)-point scan in its sensor frame, in any order of points.

    x, y, z: (N,) metres, sensor frame. beam_elevations: (B,) radians from calibration (any
    order; ring 0 is the lowest), or None. Raises NotSpinningLidarError, without a beam
    table, for a cloud whose elevations are not banded or with under MIN_POINTS usable
    returns.
    """
    if len(x) == 0:
        return RingRecovery(np.zeros(0, np.int16), np.zeros(0), "empty", 1.0)
    if beam_elevations is not None and len(beam_elevations):
        return from_beam_table(x, y, z, np.asarray(beam_elevations, np.float64))
    clusters, bands = _clusters(x, y, z)
    # judged on the returns the lasers' offsets and an ego's motion move least
    reliable = np.hypot(x, y) >= min(RELIABLE_RANGE_M, bands.far_range_m)
    explained = (bands.margin < 0.5) & (bands.residual <= bands.tolerance)
    best, best_score = None, -1.0
    for found in (from_scan_order(x, y, z), from_firing_order(x, y, z)):
        if found is None or found.num_rings < 2:
            continue
        ours = _explained(x, y, z, found.ring, bands.frame, bands.tolerance)
        score = _share(ours, reliable)
        if score > best_score:
            best, best_score = _with_confidence(found, _share(ours)), score
    # the sensor's own order is the stronger evidence where it explains the bands as well
    if best is not None and best_score >= _share(explained, reliable) - SCAN_ORDER_SLACK:
        return best
    return clusters


def from_elevation_clusters(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> RingRecovery:
    """Rings from the bands of elevation alone, for points in any order (see the module).

    Raises NotSpinningLidarError where the cloud does not show a spinning LiDAR's beams.
    """
    return _clusters(x, y, z)[0]


def _clusters(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[RingRecovery, Bands]:
    """`from_elevation_clusters` and the bands it read."""
    x, y, z = (np.asarray(a, np.float64) for a in (x, y, z))
    usable = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (np.hypot(x, y) > MIN_RANGE_M)
    if usable.sum() < MIN_POINTS:
        raise TooFewReturnsError(
            f"{usable.sum()} usable returns (finite, beyond {MIN_RANGE_M} m): too few to tell "
            f"a spinning LiDAR's beams apart, expected at least {MIN_POINTS}; {ASK_TABLE}"
        )
    bands = fit_bands(x, y, z)
    _check_banded(bands)
    elevations, new_index = fill_gaps(bands.lines.elevations)
    label = bands.label
    ring = np.where(label >= 0, new_index[np.maximum(label, 0)], 0)
    lost = label < 0
    if lost.any():  # unusable points: the ring nearest their elevation where they have one
        fx, fy, fz = bands.frame.apply(x[lost], y[lost], z[lost])
        seen = np.nan_to_num(np.arctan2(fz, np.hypot(fx, fy)))
        ring[lost] = nearest_sorted(elevations, seen)
    missing = np.setdiff1d(np.arange(len(elevations)), new_index)
    explained = (bands.margin < 0.5) & (bands.residual <= bands.tolerance)
    recovery = RingRecovery(
        ring.astype(np.int16),
        elevations,
        "elevation_clusters",
        float(np.mean(explained[~lost])),
        _spacing_deg(elevations),
        tuple(int(k) for k in missing),
        RingModel(bands.frame, bands.lines, new_index, elevations, bands.tolerance),
    )
    return recovery, bands


def _check_banded(bands: Bands) -> None:
    """Raise NotSpinningLidarError unless the far returns lie in narrow, separated bands."""
    far = bands.margin[bands.far]
    if len(bands.lines.intercept) < 2:
        width = float(np.rad2deg(bands.tolerance))
        if width > MAX_BAND_DEG:
            raise NotSpinningLidarError(
                f"elevations are not banded: the returns form one continuous band of "
                f"elevations (four robust standard deviations: {width:.1f} deg), expected "
                f"beams separated by empty elevation bands as a spinning LiDAR's are; "
                f"{ASK_TABLE}"
            )
        return
    share = float(np.mean(far >= 0.5))
    if share > MAX_GAP_SHARE:
        raise NotSpinningLidarError(
            f"elevations are not banded: {share:.0%} of the returns beyond "
            f"{bands.far_range_m:.0f} m lie in gaps between bands, expected under "
            f"{MAX_GAP_SHARE:.0%} (beams separated by empty elevation bands as a spinning "
            f"LiDAR's are); {ASK_TABLE}"
        )


def from_beam_table(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, beam_elevations: np.ndarray
) -> RingRecovery:
    """Rings from a calibrated beam table (radians, any order; ring 0 the lowest beam).

    The beams found from the elevations (`fit_bands`) each take the nearest calibrated beam,
    the table's elevation bias (within TABLE_BIAS_DEG) removed first: a beam table alone
    cannot say which of two beams 0.1 deg apart a near return is on, their lines can. Where
    the cloud is too small or not banded enough to find beams, the table's beams are tracked
    from far to near returns instead (`fit_bands` with `initial`), after fitting a common
    height offset and elevation bias on the far ones. Beams of one elevation cannot be told
    apart: their returns go to one of them.

    Raises BeamTableMismatchError where a beam found in the cloud lies more than
    TABLE_FIT_DEG from its table beam (the table is another sensor's), and
    NotSpinningLidarError where no beams are found and the table's explain under
    MIN_TABLE_SHARE of the returns (a cloud that is not a spinning LiDAR's).
    """
    table = np.sort(np.asarray(beam_elevations, np.float64))
    x, y, z = (np.asarray(a, np.float64) for a in (x, y, z))
    try:
        bands = fit_bands(x, y, z)
        _check_banded(bands)
        found = bands.lines.elevations
        bias = _table_bias(found, table)
        to_table = nearest_sorted(table, found - bias)
        tracked = False
    except (ValueError, NotSpinningLidarError):
        _, u, v, horizontal = usable_uv(x, y, z, SensorFrame())
        dz, bias = _common_offset_and_bias(u, v, horizontal, table)
        start = BeamLines(np.tan(table + bias), np.full(len(table), dz))
        bands = fit_bands(x, y, z, initial=start)
        to_table = np.arange(len(table))
        tracked = True
    if not tracked:
        seen = np.bincount(bands.label[bands.label >= 0], minlength=len(found))
        _check_table_fit(found - bias, table, to_table, seen)
    ring = np.where(bands.label >= 0, to_table[np.maximum(bands.label, 0)], 0)
    lost = bands.label < 0
    if lost.any():  # unusable points: the beam nearest their elevation where they have one
        ring[lost] = nearest_sorted(
            table, np.nan_to_num(elevation(x[lost], y[lost], z[lost]) - bias)
        )
    explained = (bands.margin < 0.5) & (bands.residual <= bands.tolerance)
    confidence = float(np.mean(explained[~lost])) if (~lost).any() else 1.0
    if tracked and confidence < MIN_TABLE_SHARE and (~lost).sum() < MIN_POINTS:
        raise TooFewReturnsError(
            f"{(~lost).sum()} usable returns, of which the beam table's {len(table)} beams "
            f"explain {confidence:.0%}: too few to tell, expected at least {MIN_POINTS}"
        )
    if tracked and confidence < MIN_TABLE_SHARE:
        raise NotSpinningLidarError(
            f"elevations are not banded, and the beam table's {len(table)} beams explain "
            f"{confidence:.0%} of the returns; expected at least {MIN_TABLE_SHARE:.0%} (a "
            "spinning LiDAR's scan with the table of its own beams)"
        )
    model = RingModel(bands.frame, bands.lines, to_table, table, bands.tolerance)
    return RingRecovery(
        ring.astype(np.int16), table, "beam_table", confidence, _spacing_deg(table), (), model
    )


def _check_table_fit(
    found: np.ndarray, table: np.ndarray, to_table: np.ndarray, returns: np.ndarray
) -> None:
    """Raise BeamTableMismatchError unless every beam found (F,) radians, the table's bias
    removed, with at least MIN_RUN_POINTS returns (returns: (F,) counts) lies within
    TABLE_FIT_DEG of its table beam table[to_table] ((B,) ascending)."""
    off = np.rad2deg(np.abs(found - table[to_table]))
    off[returns < MIN_RUN_POINTS] = 0.0  # a beam of a few returns: its line is loose
    worst = int(np.argmax(off)) if len(off) else 0
    if len(off) and off[worst] > TABLE_FIT_DEG:
        raise BeamTableMismatchError(
            f"of the {len(found)} beams the scan shows, the one at "
            f"{np.rad2deg(found[worst]):.2f} deg is {off[worst]:.2f} deg from the nearest of "
            f"the table's {len(table)} ({np.rad2deg(table[to_table[worst]]):.2f} deg)"
        )


def _table_bias(found: np.ndarray, table: np.ndarray) -> float:
    """The bias (radians, within TABLE_BIAS_DEG) of found beam elevations (F,) against an
    ascending table (B,): least mean distance to the nearest table beam, each distance capped
    at half a degree so that beams the table lacks count alike wherever they fall; the
    smallest bias of equal ones (a uniform fan matches itself one spacing off, but for its
    ends)."""
    trials = np.deg2rad(np.arange(-TABLE_BIAS_DEG, TABLE_BIAS_DEG + 1e-9, 0.002))
    trials = trials[np.argsort(np.abs(trials), kind="stable")]
    cap = np.deg2rad(0.5)
    cost = [
        np.minimum(np.abs(found - b - table[nearest_sorted(table, found - b)]), cap).mean()
        for b in trials
    ]
    return float(trials[int(np.argmin(cost))])


def _common_offset_and_bias(
    u: np.ndarray, v: np.ndarray, horizontal: np.ndarray, table: np.ndarray
) -> tuple[float, float]:
    """The lasers' common height offset (metres) and the table's elevation bias (radians),
    least squares on the returns beyond FAR_POINT_RANGE after two rounds of nearest beam,
    with elev ~ atan(v - dz u) - bias ~ atan(v) - dz u - bias for small offsets."""
    far = horizontal > FAR_POINT_RANGE
    dz, bias = 0.0, 0.0
    if far.sum() <= 100:
        return dz, bias
    for _ in range(2):
        raw = np.arctan(v[far] - dz * u[far]) - bias
        residual = raw - table[nearest_sorted(table, raw)]
        design = np.column_stack([-u[far], -np.ones(far.sum())])
        (ddz, dbias), *_ = np.linalg.lstsq(design, residual, rcond=None)
        dz, bias = dz + ddz, bias + dbias
    return float(dz), float(bias)


def ring_confidence(x: np.ndarray, y: np.ndarray, z: np.ndarray, ring: np.ndarray) -> float:
    """The module's confidence of any labelling `ring` (N,) of an (N,)-point cloud in its
    sensor frame (a recording's own ring field, say), the noise tolerance estimated from
    the labelling itself: 1 for rings that explain the bands, about 1 - f for a share f of
    returns on wrong rings, 0 for rings out of elevation order."""
    return _share(_explained(x, y, z, ring, SensorFrame(), None))


def _explained(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    ring: np.ndarray,
    frame: SensorFrame,
    tolerance: float | None,
) -> np.ndarray:
    """(N,) float: 1 for a usable return in the inner half of its ring's band and within
    `tolerance` (of tan elevation; None: the fit's own, `fit_labelled`) of its ring's
    line, 0 for another usable one, nan for an unusable one; all 0 where the rings do not
    ascend in elevation."""
    margin, off, fitted, ascending = labelled_fit(x, y, z, ring, frame)
    usable = np.isfinite(margin)
    ok = (margin < 0.5) & (off <= (fitted if tolerance is None else tolerance)) & ascending
    return np.where(usable, ok.astype(np.float64), np.nan)


def _share(explained: np.ndarray, select: np.ndarray | None = None) -> float:
    """The share of explained returns among the usable ones (of `select`, where given)."""
    pick = ~np.isnan(explained) if select is None else ~np.isnan(explained) & select
    return float(np.mean(explained[pick])) if pick.any() else 1.0


def _with_confidence(found: RingRecovery, confidence: float) -> RingRecovery:
    return RingRecovery(
        found.ring,
        found.elevations,
        found.method,
        confidence,
        _spacing_deg(found.elevations),
        found.missing_rings,
    )


def _spacing_deg(elevations: np.ndarray) -> float:
    """The smallest spacing (degrees) between neighbouring elevations, nan for under two."""
    return float(np.rad2deg(np.diff(elevations).min())) if len(elevations) > 1 else float("nan")


def from_scan_order(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> RingRecovery | None:
    """Rings from runs between azimuth wraps, or None if the order does not look like beams."""
    elev = elevation(x, y, z)
    best: tuple[float, np.ndarray] | None = None
    for seam in (np.pi, 0.0):  # wrap behind the sensor (atan2's cut), or in front of it
        az = np.mod(azimuth(x, y) - seam + np.pi, 2 * np.pi) - np.pi
        step = np.diff(az)
        direction = 1.0 if np.median(step) >= 0 else -1.0
        starts = np.flatnonzero(direction * step < -np.pi) + 1
        bounds = np.concatenate([[0], starts, [len(az)]])
        lengths = np.diff(bounds)
        if len(lengths) < 2 or np.median(lengths) < MIN_RUN_POINTS:
            continue
        run = np.repeat(np.arange(len(lengths)), lengths)
        spread = np.median(np.abs(elev - _run_medians(elev, run, len(lengths))[run]))
        if best is None or spread < best[0]:
            best = (float(spread), run)
    if best is None:
        return None
    run = best[1]
    medians = _run_medians(elev, run, run[-1] + 1)
    # fragments (a few points left over at a wrap) join the run nearest in elevation
    sizes = np.bincount(run)
    major = np.flatnonzero(sizes >= MIN_RUN_POINTS)
    if len(major) < 2:
        return None
    order = major[np.argsort(medians[major], kind="stable")]
    ring_elevations = medians[order]
    rank = np.empty(len(medians), np.int64)
    rank[order] = np.arange(len(order))
    minor = np.flatnonzero(sizes < MIN_RUN_POINTS)
    rank[minor] = nearest_sorted(ring_elevations, medians[minor])
    ring = rank[run]
    return RingRecovery(
        ring.astype(np.int16),
        ring_elevations,
        "scan_order",
        ring_confidence(x, y, z, ring),
    )


def from_firing_order(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> RingRecovery | None:
    """Rings from firing columns (elevation rising through a column, then falling back), or
    None if the scan is not ordered that way."""
    elev = elevation(x, y, z)
    if len(elev) < 2 * MIN_RUN_POINTS:
        return None
    direction = 1.0 if np.median(np.diff(elev)) >= 0 else -1.0
    signed = direction * elev
    # near returns wobble in elevation (each laser's own height offset); a new column is a
    # fall back by a good part of the whole field of view
    span = np.percentile(elev, 99) - np.percentile(elev, 1)
    starts = np.flatnonzero(np.diff(signed) < -0.25 * span) + 1
    bounds = np.concatenate([[0], starts, [len(elev)]])
    lengths = np.diff(bounds)
    if not 8 <= np.median(lengths) <= 256 or len(lengths) < 100:
        return None
    # the most common column length is the number of beams (a stray return makes a rare longer one)
    counts = np.bincount(lengths)
    counts[:8] = 0
    beams = int(np.argmax(counts))
    complete = np.flatnonzero(lengths == beams)
    if len(complete) < 10:
        return None
    index = bounds[complete][:, None] + np.arange(beams)[None, :]
    table = np.median(signed[index], axis=0)  # ascending along the column
    ring_in_order = firing_rings(signed, table)
    if direction > 0:
        ring, ring_elevations = ring_in_order, table
    else:  # columns fire from the top beam down: ring 0 is the last in each column
        ring, ring_elevations = beams - 1 - ring_in_order, -table[::-1]
    return RingRecovery(
        ring.astype(np.int16),
        ring_elevations,
        "scan_order",
        ring_confidence(x, y, z, ring),
    )


def _run_medians(values: np.ndarray, label: np.ndarray, count: int) -> np.ndarray:
    """(count,) median of `values` per integer label (NaN for an empty label)."""
    order = np.argsort(label, kind="stable")
    bounds = np.searchsorted(label[order], np.arange(count + 1))
    sorted_values = values[order]
    return np.array(
        [np.median(sorted_values[a:b]) if b > a else np.nan for a, b in itertools.pairwise(bounds)]
    )
