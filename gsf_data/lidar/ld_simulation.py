"""Simulating a low-density (LD) LiDAR from a high-density (HD) scan.

Three steps, as in the paper: keep a subset of the beams (rings), keep every k-th azimuth
column, then drop returns at random with a probability-of-detection map. Kept rings and
columns are renumbered (ring r of the LD scan is the r-th kept beam from the bottom; column
j is source column k * j + phase), so the LD scan's calibration describes it exactly. Random
drops use the counter-based generator keyed by (seed, log, frame, sensor) and indexed by the
source point, so the result is the same whatever the worker count or order.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numba
import numpy as np

from gsf_data.counter_rng import stream_key, uniform
from gsf_data.errors import GsfError
from gsf_data.geometry.spherical import azimuth_columns, estimate_azimuth_step
from gsf_data.lidar.beams import select_beams
from gsf_data.lidar.column_subsample import column_flags, divisibility_multiple
from gsf_data.lidar.incidence import incidence_deg
from gsf_data.lidar.pd_map import (
    DetectionProbabilityMap,
    blend,
    check_reflectance,
    locate_centre,
)
from gsf_data.lidar.ring_recovery import NotSpinningLidarError, RingRecovery, recover_rings
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration


@dataclass(frozen=True)
class LdSpec:
    """What to simulate (recorded in the derived dataset's manifest).

    Exactly one of beams / keep_beams / target_elevations_deg selects the rings. Columns:
    azimuth_subsample keeps those with azimuth_idx % k == azimuth_phase; or azimuth_step_deg
    (with azimuth_subsample 1) keeps, per ring, the native column nearest each of the target
    angles azimuth_phase_deg + j * azimuth_step_deg, so the LD step is the target whatever the
    source's (every 10th column of a 0.2 deg sensor is 2 deg, of KITTI's 0.17 deg HDL-64E
    1.79 deg). pd_map: "none", "builtin:ld" or a map file, its intensity axis reflectance:
    intensities are multiplied by intensity_scale, else by the calibration's reflectance
    factor (its units'), before the lookup; a map over a scan of unknown units is refused.
    sensor: the LiDAR to simulate (None: the only one).
    """

    beams: int | None = 13
    keep_beams: tuple[int, ...] | None = None
    target_elevations_deg: tuple[float, ...] | None = None
    azimuth_subsample: int = 10
    azimuth_phase: int = 0
    pd_map: str = "builtin:ld"
    seed: int = 0
    sensor: str | None = None
    azimuth_step_deg: float | None = None
    azimuth_phase_deg: float = 0.0
    intensity_scale: float | None = None

    def ld_step(self, source_step: float | None) -> float | None:
        """The LD scan's column width in radians, for a source step of `source_step`."""
        if self.azimuth_step_deg is not None:
            return float(np.radians(self.azimuth_step_deg))
        return None if source_step is None else source_step * self.azimuth_subsample

    def __post_init__(self) -> None:
        scale = self.intensity_scale
        if scale is not None and not (np.isfinite(scale) and scale > 0):
            raise GsfError(f"expected a factor > 0, got {scale}", field="intensity_scale")
        step = self.azimuth_step_deg
        if step is not None:
            if not (np.isfinite(step) and 0 < step <= 180):
                raise GsfError(
                    f"expected degrees in (0, 180], got {step}", field="azimuth_step_deg"
                )
            if self.azimuth_subsample != 1 or self.azimuth_phase != 0:
                raise GsfError(
                    f"a target step of {step} deg chooses the columns; expected no subsample "
                    f"(1, phase 0) beside it, got {self.azimuth_subsample}, phase "
                    f"{self.azimuth_phase}",
                    field="azimuth_subsample",
                )
            if not 0 <= self.azimuth_phase_deg < step:
                raise GsfError(
                    f"expected degrees in [0, {step}), got {self.azimuth_phase_deg}",
                    field="azimuth_phase_deg",
                )
        if self.azimuth_subsample < 1:
            raise GsfError(
                f"expected >= 1, got {self.azimuth_subsample}", field="azimuth_subsample"
            )
        if not 0 <= self.azimuth_phase < self.azimuth_subsample:
            raise GsfError(
                f"expected a value in [0, {self.azimuth_subsample}), got {self.azimuth_phase}",
                field="azimuth_phase",
            )


@dataclass(frozen=True)
class SimulatedScan:
    """scan: the LD scan; rings: how the source's rings were known ("field" or a ring
    recovery method) and its confidence; kept_elevations: (K,) radians of the LD beams."""

    scan: LidarScan
    ring_source: str
    ring_confidence: float
    kept_elevations: np.ndarray


class LdScanSimulator:
    """The LD simulation of one sensor of one log (its calibration fixes beams and columns)."""

    def __init__(
        self, spec: LdSpec, calibration: SensorCalibration, pd_map: DetectionProbabilityMap | None
    ) -> None:
        self.spec = spec
        self.calibration = calibration
        self.pd_map = pd_map
        factor = spec.intensity_scale or calibration.reflectance_factor
        if pd_map is not None and factor is None:
            raise GsfError(
                f"LiDAR {calibration.sensor!r}: its intensity units are "
                f"{calibration.intensity_units or 'unknown'} and a detection map reads "
                "reflectance; expected the factor from its intensities to reflectance in [0, 1]",
                field="intensity_scale",
            )
        self.reflectance = float(factor or 1.0)
        self._reflectance_checked = pd_map is None  # on the log's first scan with points
        # an empty beam table (what a log of empty scans may leave) says nothing either
        table = calibration.beam_elevations
        self.table = table if table is not None and len(table) else None
        self.kept = None if self.table is None else self._select(self.table)
        self.source_step: float | None = calibration.azimuth_step
        # per-log constants, so that a call only prepares what its scan changes
        step = calibration.azimuth_step
        self._width: int | None = round(2 * np.pi / step) if step else None
        self._kept_elevations = None if self.table is None else np.asarray(self.table)[self.kept]
        # the column test of _simulate (`column_subsample`)
        self._phase = np.int64(spec.azimuth_phase)
        self._multiple = divisibility_multiple(spec.azimuth_subsample)
        # _ring_lookups' cache: the (rings, kept) layout and its tables
        self._layout: tuple[int, bytes] | None = None
        self._tables: tuple[np.ndarray, np.ndarray] | None = None
        # _target_columns' cache: (width, source step) and its lookup
        self._targets: tuple[tuple[int, float], np.ndarray, int] | None = None

    def _check_reflectance(self, scan: LidarScan) -> None:
        self._reflectance_checked = True
        given = (
            f"the factor {self.spec.intensity_scale:g} given"
            if self.spec.intensity_scale
            else f"the factor of its units, {self.calibration.intensity_units}"
        )
        check_reflectance(scan.intensity * self.reflectance, self.calibration.sensor, given)

    def _select(self, elevations: np.ndarray) -> np.ndarray:
        s = self.spec
        return select_beams(
            elevations,
            num_beams=s.beams if s.keep_beams is None and s.target_elevations_deg is None else None,
            keep_beams=None if s.keep_beams is None else list(s.keep_beams),
            target_elevations_deg=None
            if s.target_elevations_deg is None
            else list(s.target_elevations_deg),
            sensor=self.calibration.sensor,
        )

    def azimuth_step(self, scan: LidarScan) -> float:
        """The source's column width (radians): from calibration, else estimated once from the
        first source scan of the log (the LD calibration is this times k)."""
        if self.source_step is None:
            self.source_step = estimate_azimuth_step(scan.x, scan.y, scan.ring)
        return self.source_step

    def __call__(self, scan: LidarScan, key: np.uint64) -> SimulatedScan:
        invalid = 0
        if scan.ring is None or scan.azimuth_idx is None:
            # ring recovery and column estimation need finite points up front
            scan, invalid = _finite_points(scan)
        if len(scan.x) == 0:
            return self._empty(scan, invalid)
        if not self._reflectance_checked:
            self._check_reflectance(scan)
        if scan.ring is not None:
            ring, source, confidence = scan.ring, "field", 1.0
            # self.kept is None exactly when self.table is
            if self.table is not None and self.kept is not None:
                table, kept = self.table, self.kept
            else:
                table = _ring_elevations(scan, int(ring.max()) + 1 if len(ring) else 0)
                kept = self._select(table)
        else:
            recovered = self._recover_rings(scan)
            ring, source, confidence = recovered.ring, recovered.method, recovered.confidence
            table = recovered.elevations
            kept = self.kept if self.kept is not None else self._select(table)
        columns = scan.azimuth_idx
        if columns is None:
            columns = azimuth_columns(scan.x, scan.y, self.azimuth_step(scan))
        step = self.calibration.azimuth_step
        if step is None and len(scan.x) > 2:
            self.azimuth_step(scan)  # the LD calibration needs the source's step
        width = self._width or (int(columns.max()) + 1 if len(columns) else 1)
        new_ring_of, ring_kept = self._ring_lookups(len(table), kept)
        kernel_columns, k, phase = columns, self.spec.azimuth_subsample, self._phase
        span, multiple = np.uint64(max(width - self.spec.azimuth_phase, 0)), self._multiple
        if self.spec.azimuth_step_deg is not None:
            # each source column to its target index (-1: not kept); then the kernel keeps
            # every column in [0, targets) (k = 1, M = ceil(2^64 / 1) mod 2^64 = 0)
            lookup, targets = self._target_columns(width, self.azimuth_step(scan))
            inside = (columns >= 0) & (columns < width)
            kernel_columns = np.where(inside, lookup[np.clip(columns, 0, width - 1)], -1)
            k, phase, span, multiple = 1, np.int64(0), np.uint64(targets), np.uint64(0)
        pd_map = self.pd_map
        # the incidence-aware map needs whole-scan normals first; the others run fused
        fused = pd_map if pd_map is not None and not pd_map.uses_incidence else None
        index, *out_columns, skipped = _simulate(
            scan.x,
            scan.y,
            scan.z,
            scan.intensity,
            ring,
            kernel_columns,
            ring_kept,
            new_ring_of,
            k,
            phase,
            span,
            multiple,
            fused is not None,
            _NO_TABLE if fused is None else fused.range_centres,
            _NO_TABLE if fused is None else fused.intensity_centres,
            _NO_TABLE_2D if fused is None else fused.probability,
            self.reflectance,
            key,
        )
        invalid += skipped
        if pd_map is not None and pd_map.uses_incidence and len(index):
            x, y, z = out_columns[:3]
            distance = np.sqrt(x.astype(np.float64) ** 2 + y**2 + z**2)
            incidence = incidence_deg(scan, ring, columns)[index]
            probability = pd_map(distance, out_columns[3] * self.reflectance, incidence)
            survive = _survivors(index, probability, key)
            out_columns = [c[survive] for c in out_columns]
            index = index[survive]
        x, y, z, intensity, new_ring, new_column = out_columns
        out = LidarScan(
            x=x,
            y=y,
            z=z,
            intensity=intensity,
            ring=new_ring,
            azimuth_idx=new_column,
            timestamp_ns=scan.timestamp_ns,
            num_invalid_dropped=scan.num_invalid_dropped + invalid,
            time_offset_ns=None if scan.time_offset_ns is None else scan.time_offset_ns[index],
        )
        known = self._kept_elevations
        elevations = known if known is not None and table is self.table else np.asarray(table)[kept]
        return SimulatedScan(out, source, confidence, elevations)

    def _recover_rings(self, scan: LidarScan) -> RingRecovery:
        """`recover_rings` of a scan without a ring field, by the calibrated beam table
        where there is one; a scan whose rings cannot be recovered is refused naming the
        LiDAR."""
        try:
            return recover_rings(scan.x, scan.y, scan.z, self.table)
        except NotSpinningLidarError as error:
            raise NotSpinningLidarError(
                f"LiDAR {self.calibration.sensor!r}: its scan has no ring field and its "
                f"rings cannot be recovered: {error.problem}"
            ) from error

    def _empty(self, scan: LidarScan, invalid: int) -> SimulatedScan:
        """The LD scan of a scan without (finite) points: empty, with its time and drop count.

        Its kept beams are the calibrated ones where calibration has a beam table; without
        one, an empty scan shows no beams (0,), and its rings count as source "field" when
        the scan has a ring field, else "empty" (as `recover_rings` says of an empty scan).
        """
        no_floats = np.zeros(0, np.float32)
        out = LidarScan(
            x=no_floats,
            y=no_floats,
            z=no_floats,
            intensity=no_floats,
            ring=np.zeros(0, np.int16),
            azimuth_idx=np.zeros(0, np.int32),
            timestamp_ns=scan.timestamp_ns,
            num_invalid_dropped=scan.num_invalid_dropped + invalid,
        )
        known = self._kept_elevations
        elevations = known if known is not None else np.zeros(0)
        return SimulatedScan(out, "field" if scan.ring is not None else "empty", 1.0, elevations)

    def _target_columns(self, width: int, source_step: float) -> tuple[np.ndarray, int]:
        """(width,) int64 target index of each native column (-1: not kept), and the number
        of targets: the column nearest each angle phase + j * step within the sweep."""
        key = (width, float(source_step))
        if self._targets is not None and self._targets[0] == key:
            return self._targets[1], self._targets[2]
        assert self.spec.azimuth_step_deg is not None
        step = np.radians(self.spec.azimuth_step_deg)
        if step < source_step * (1 - 1e-9):
            raise GsfError(
                f"a target step of {self.spec.azimuth_step_deg} deg is finer than the source's "
                f"columns ({np.degrees(source_step):.4f} deg); expected a coarser step",
                field="azimuth_step_deg",
            )
        angles = np.radians(self.spec.azimuth_phase_deg) + step * np.arange(
            int(np.floor(width * source_step / step)) + 1
        )
        nearest = np.round(angles / source_step).astype(np.int64)
        nearest = nearest[nearest < width]
        lookup = np.full(width, -1, np.int64)
        lookup[nearest] = np.arange(len(nearest))
        self._targets = (key, lookup, len(nearest))
        return lookup, len(nearest)

    def _ring_lookups(self, rings: int, kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(new ring of each source ring, ring kept), cached per beam layout.

        new_ring_of: (R,) int16, -1 for a dropped ring. ring_kept: (R + 1,) uint8 0/1, whose
        last entry (0) is where _simulate clamps rings beyond the table (and negative ones),
        so no point needs a range check.
        """
        layout = (rings, kept.tobytes())
        if self._layout != layout or self._tables is None:
            new_ring_of = np.full(rings, -1, np.int16)
            new_ring_of[kept] = np.arange(len(kept))
            ring_kept = np.zeros(rings + 1, np.uint8)
            ring_kept[:rings] = new_ring_of >= 0
            self._layout = layout
            self._tables = (new_ring_of, ring_kept)
        return self._tables


def scan_key(seed: int, log_id: str, frame_id: int, sensor: str) -> np.uint64:
    """The random stream of one LD scan."""
    return stream_key(seed, "ld-pd", log_id, frame_id, sensor)


_NO_TABLE = np.zeros(1)
_NO_TABLE_2D = np.zeros((1, 1))


def _finite_points(scan: LidarScan) -> tuple[LidarScan, int]:
    """`scan` without its NaN/inf points (every per-point list together), and how many."""
    finite = (
        np.isfinite(scan.x)
        & np.isfinite(scan.y)
        & np.isfinite(scan.z)
        & np.isfinite(scan.intensity)
    )
    invalid = int(len(finite) - finite.sum())
    if not invalid:
        return scan, 0

    def kept(values: np.ndarray | None) -> np.ndarray | None:
        return None if values is None else values[finite]

    return (
        dataclasses.replace(
            scan,
            x=scan.x[finite],
            y=scan.y[finite],
            z=scan.z[finite],
            intensity=scan.intensity[finite],
            ring=kept(scan.ring),
            azimuth_idx=kept(scan.azimuth_idx),
            time_offset_ns=kept(scan.time_offset_ns),
        ),
        invalid,
    )


@numba.njit(cache=True, nogil=True)
def _simulate(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    intensity: np.ndarray,
    ring: np.ndarray,
    columns: np.ndarray,
    ring_kept: np.ndarray,
    new_ring_of: np.ndarray,
    k: int,
    phase: np.int64,
    span: np.uint64,
    multiple: np.uint64,
    use_map: bool,
    range_centres: np.ndarray,
    intensity_centres: np.ndarray,
    probability: np.ndarray,
    reflectance: float,
    key: np.uint64,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The LD scan of the finite points on a kept ring and a kept column that (with use_map)
    survive the detection map, in scan order.

    x, y, z, intensity: (N,) float32 (metres); ring, columns: (N,) integers; ring_kept,
    new_ring_of: the tables of LdScanSimulator._ring_lookups; k, phase: the azimuth subsample
    and phase, span: width - phase (width: columns in the sweep), multiple: ceil(2^64 / k)
    mod 2^64 (`column_subsample`); reflectance: the factor from intensity to the
    map's reflectance axis. Returns (index, x, y, z, intensity, ring,
    column, invalid): the (K,) int64 source index of each LD point, its float32 columns,
    int16 renumbered ring and int32 column (source column // k), and how many non-finite
    points the whole scan has. Each survival draw is indexed by the source point, as
    `_survivors` does, so the result is the same whatever the split.

    Passes in the cheapest form of their job: a vectorized count of non-finite points; a
    vectorized column test into 0/1 bytes (`column_subsample`); a count of those, skipping
    eight-byte words of zeros (1/k of the scan is on a kept column); their indices where the
    ring is kept too, branch-free (which points of a word are kept has no pattern a branch
    predictor learns); and, only for those few, the finite test, the map, the draw and the
    stores.
    """
    n = ring.shape[0]
    invalid = 0
    for i in range(n):
        # x - x is 0 for finite x and NaN otherwise: one test covers NaN and inf
        nan_if_any = (x[i] - x[i]) + (y[i] - y[i]) + (z[i] - z[i]) + (intensity[i] - intensity[i])
        invalid += nan_if_any != 0
    on = column_flags(columns, k, phase, span, multiple)
    words = n // 8
    on_words = on[: 8 * words].view(np.uint64)
    on_column = 0
    for w in range(words):
        if on_words[w] != 0:
            for i in range(8 * w, 8 * w + 8):
                on_column += on[i]
    for i in range(8 * words, n):
        on_column += on[i]
    # negative rings wrap to huge unsigned values and clamp to the table's last entry (0)
    last_ring = np.uint64(ring_kept.shape[0] - 1)
    # one slot of slack: each point is stored before its flag says whether it stays
    index = np.empty(on_column + 1, np.int64)
    candidates = 0
    for w in range(words + 1):
        if w < words and on_words[w] == 0:
            continue
        for i in range(8 * w, min(8 * w + 8, n)):
            index[candidates] = i
            candidates += on[i] & ring_kept[min(np.uint64(np.int64(ring[i])), last_ring)]
    ox, oy = np.empty(candidates, np.float32), np.empty(candidates, np.float32)
    oz, oi = np.empty(candidates, np.float32), np.empty(candidates, np.float32)
    oring, ocolumn = np.empty(candidates, np.int16), np.empty(candidates, np.int32)
    m = 0
    for j in range(candidates):
        i = index[j]
        if (x[i] - x[i]) + (y[i] - y[i]) + (z[i] - z[i]) + (intensity[i] - intensity[i]) != 0:
            continue
        if use_map:
            # pd_map.bilinear_at in its two steps (locate, blend): called whole, it was not
            # inlined, and the per-point call costs 3x the maths
            r = np.sqrt(np.float64(x[i]) ** 2 + np.float64(y[i]) ** 2 + np.float64(z[i]) ** 2)
            a, fx = locate_centre(range_centres, r)
            b, fy = locate_centre(intensity_centres, np.float64(intensity[i]) * reflectance)
            p = blend(probability, a, fx, b, fy)
            if not uniform(key, np.uint64(i)) < p:
                continue
        index[m] = i  # m <= j: overwrites only entries already read
        ox[m], oy[m], oz[m], oi[m] = x[i], y[i], z[i], intensity[i]
        oring[m] = new_ring_of[ring[i]]
        ocolumn[m] = columns[i] // k
        m += 1
    return index[:m], ox[:m], oy[:m], oz[:m], oi[:m], oring[:m], ocolumn[:m], invalid


@numba.njit(cache=True)
def _survivors(index: np.ndarray, probability: np.ndarray, key: np.uint64) -> np.ndarray:
    """(K,) bool: point index[i] survives with probability[i]; draws indexed by source point."""
    keep = np.empty(index.shape[0], np.bool_)
    for i in range(index.shape[0]):
        keep[i] = uniform(key, np.uint64(index[i])) < probability[i]
    return keep


def _ring_elevations(scan: LidarScan, rings: int) -> np.ndarray:
    """(R,) median elevation (radians) of each ring of a scan that has a ring field."""
    from gsf_data.geometry.spherical import elevation

    elev = elevation(scan.x, scan.y, scan.z)
    medians: np.ndarray = np.array(
        [
            np.median(elev[scan.ring == r]) if np.any(scan.ring == r) else np.nan
            for r in range(rings)
        ]
    )
    return medians
