"""Simulating a low-density (LD) LiDAR from a high-density (HD) scan.

Three steps, as in the paper: keep a subset of the beams (rings), keep every k-th azimuth
column, then drop returns at random with a probability-of-detection map. Kept rings and
columns are renumbered (ring r of the LD scan is the r-th kept beam from the bottom; column
j is source column k * j + phase), so the LD scan's calibration describes it exactly. Random
drops use the counter-based generator keyed by (seed, log, frame, sensor) and indexed by the
source point, so the result is the same whatever the worker count or order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from gsf_data.counter_rng import stream_key, uniform
from gsf_data.frame import LidarScan, SensorCalibration
from gsf_data.lidar.beams import select_beams
from gsf_data.lidar.geometry import azimuth_columns, estimate_azimuth_step
from gsf_data.lidar.pd_map import DetectionProbabilityMap, bilinear_at
from gsf_data.lidar.ring_recovery import RingRecovery, recover_rings


@dataclass(frozen=True)
class LdSpec:
    """What to simulate (recorded in the derived dataset's manifest).

    Exactly one of beams / keep_beams / target_elevations_deg selects the rings.
    azimuth_subsample: keep columns with azimuth_idx % k == azimuth_phase. pd_map: "none",
    "builtin:ld" or a map file. sensor: the LiDAR to simulate (None: the only one).
    """

    beams: int | None = 13
    keep_beams: tuple[int, ...] | None = None
    target_elevations_deg: tuple[float, ...] | None = None
    azimuth_subsample: int = 10
    azimuth_phase: int = 0
    pd_map: str = "builtin:ld"
    seed: int = 0
    sensor: str | None = None

    def __post_init__(self) -> None:
        if self.azimuth_subsample < 1:
            raise ValueError(f"--azimuth-subsample must be >= 1, got {self.azimuth_subsample}")
        if not 0 <= self.azimuth_phase < self.azimuth_subsample:
            raise ValueError(
                f"--azimuth-phase must be in [0, {self.azimuth_subsample}), got "
                f"{self.azimuth_phase}"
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
        self.table = calibration.beam_elevations
        self.kept = None if self.table is None else self._select(self.table)
        self.source_step: float | None = calibration.azimuth_step
        self._layout: tuple | None = None
        self._tables: tuple[np.ndarray, np.ndarray, np.ndarray] = ()  # type: ignore[assignment]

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
            finite = (
                np.isfinite(scan.x)
                & np.isfinite(scan.y)
                & np.isfinite(scan.z)
                & np.isfinite(scan.intensity)
            )
            invalid = int(len(finite) - finite.sum())
            if invalid:
                scan = LidarScan(
                    scan.x[finite],
                    scan.y[finite],
                    scan.z[finite],
                    scan.intensity[finite],
                    None if scan.ring is None else scan.ring[finite],
                    None if scan.azimuth_idx is None else scan.azimuth_idx[finite],
                    scan.timestamp_ns,
                    scan.num_invalid_dropped,
                )
        if scan.ring is not None:
            ring, source, confidence = scan.ring, "field", 1.0
            table, kept = self.table, self.kept
            if table is None:
                table = _ring_elevations(scan, int(ring.max()) + 1 if len(ring) else 0)
                kept = self._select(table)
        else:
            recovered: RingRecovery = recover_rings(scan.x, scan.y, scan.z, self.table)
            ring, source, confidence = recovered.ring, recovered.method, recovered.confidence
            table = recovered.elevations
            kept = self.kept if self.table is not None else self._select(table)
        columns = scan.azimuth_idx
        if columns is None:
            columns = azimuth_columns(scan.x, scan.y, self.azimuth_step(scan))
        k = self.spec.azimuth_subsample
        step = self.calibration.azimuth_step
        if step is None and len(scan.x) > 2:
            self.azimuth_step(scan)  # the LD calibration needs the source's step
        width = round(2 * np.pi / step) if step else (int(columns.max()) + 1 if len(columns) else 1)
        new_ring_of, ring_kept, column_kept = self._lookups(len(table), kept, width)
        pd_map = self.pd_map
        # the incidence-aware map needs whole-scan normals first; the others run fused
        fused = pd_map if pd_map is not None and not pd_map.uses_incidence else None
        index, skipped = _subsample(
            scan.x,
            scan.y,
            scan.z,
            scan.intensity,
            ring,
            columns,
            ring_kept,
            column_kept,
            fused is not None,
            _NO_TABLE if fused is None else fused.range_centres,
            _NO_TABLE if fused is None else fused.intensity_centres,
            _NO_TABLE_2D if fused is None else fused.probability,
            key,
        )
        invalid += skipped
        if pd_map is not None and pd_map.uses_incidence and len(index):
            distance = np.sqrt(
                scan.x[index].astype(np.float64) ** 2 + scan.y[index] ** 2 + scan.z[index] ** 2
            )
            incidence = _incidence_deg(scan, ring, columns)[index]
            probability = pd_map(distance, scan.intensity[index], incidence)
            index = index[_survivors(index, probability, key)]
        x, y, z, intensity, new_ring, new_column = _gather(
            index, scan.x, scan.y, scan.z, scan.intensity, ring, columns, new_ring_of, k
        )
        out = LidarScan(
            x=x,
            y=y,
            z=z,
            intensity=intensity,
            ring=new_ring,
            azimuth_idx=new_column,
            timestamp_ns=scan.timestamp_ns,
            num_invalid_dropped=scan.num_invalid_dropped + invalid,
        )
        return SimulatedScan(out, source, confidence, np.asarray(table)[kept])

    def _lookups(
        self, rings: int, kept: np.ndarray, columns: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(new ring of each source ring or -1, ring kept, column kept), cached per layout.

        Rings beyond the table and columns beyond the sweep are never kept (checked per point).
        """
        layout = (rings, tuple(int(r) for r in kept), columns)
        if self._layout != layout:
            new_ring_of = np.full(rings, -1, np.int64)
            new_ring_of[kept] = np.arange(len(kept))
            column_kept = np.zeros(columns, np.bool_)
            column_kept[self.spec.azimuth_phase :: self.spec.azimuth_subsample] = True
            self._layout = layout
            self._tables = (new_ring_of, new_ring_of >= 0, column_kept)
        return self._tables


def scan_key(seed: int, log_id: str, frame_id: int, sensor: str) -> np.uint64:
    """The random stream of one LD scan."""
    return stream_key(seed, "ld-pd", log_id, frame_id, sensor)


_NO_TABLE = np.zeros(1)
_NO_TABLE_2D = np.zeros((1, 1))


@numba.njit(cache=True)
def _subsample(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    intensity: np.ndarray,
    ring: np.ndarray,
    columns: np.ndarray,
    ring_kept: np.ndarray,
    column_kept: np.ndarray,
    use_map: bool,
    range_centres: np.ndarray,
    intensity_centres: np.ndarray,
    probability: np.ndarray,
    key: np.uint64,
) -> tuple[np.ndarray, int]:
    """(K,) int64 indices, in scan order, of the finite points on a kept ring and a kept column
    that (with use_map) survive the detection map, and how many non-finite points were seen.

    One pass over the scan; the map is evaluated only for the few points that are kept, and
    each survival draw is indexed by the source point, as `_survivors` does.
    """
    n = ring.shape[0]
    keep = np.empty(n, np.int64)
    count = 0
    invalid = 0
    for i in range(n):
        # x - x is 0 for finite x and NaN otherwise: one test covers NaN and inf
        if (x[i] - x[i]) + (y[i] - y[i]) + (z[i] - z[i]) + (intensity[i] - intensity[i]) != 0:
            invalid += 1
            continue
        r_i, c_i = ring[i], columns[i]
        if not (
            0 <= r_i < ring_kept.shape[0]
            and ring_kept[r_i]
            and 0 <= c_i < column_kept.shape[0]
            and column_kept[c_i]
        ):
            continue
        if use_map:
            r = np.sqrt(np.float64(x[i]) ** 2 + np.float64(y[i]) ** 2 + np.float64(z[i]) ** 2)
            p = bilinear_at(range_centres, intensity_centres, probability, r, intensity[i])
            if not uniform(key, np.uint64(i)) < p:
                continue
        keep[count] = i
        count += 1
    return keep[:count], invalid


@numba.njit(cache=True)
def _gather(index, x, y, z, intensity, ring, columns, new_ring_of, k):
    """The LD scan's columns for the kept source points `index`, rings and columns renumbered."""
    n = index.shape[0]
    ox, oy, oz = np.empty(n, np.float32), np.empty(n, np.float32), np.empty(n, np.float32)
    oi = np.empty(n, np.float32)
    oring, ocolumn = np.empty(n, np.int16), np.empty(n, np.int32)
    for j in range(n):
        i = index[j]
        ox[j], oy[j], oz[j], oi[j] = x[i], y[i], z[i], intensity[i]
        oring[j] = new_ring_of[ring[i]]
        ocolumn[j] = columns[i] // k
    return ox, oy, oz, oi, oring, ocolumn


@numba.njit(cache=True)
def _survivors(index: np.ndarray, probability: np.ndarray, key: np.uint64) -> np.ndarray:
    """(K,) bool: point index[i] survives with probability[i]; draws indexed by source point."""
    keep = np.empty(index.shape[0], np.bool_)
    for i in range(index.shape[0]):
        keep[i] = uniform(key, np.uint64(index[i])) < probability[i]
    return keep


def _ring_elevations(scan: LidarScan, rings: int) -> np.ndarray:
    """(R,) median elevation (radians) of each ring of a scan that has a ring field."""
    from gsf_data.lidar.geometry import elevation

    elev = elevation(scan.x, scan.y, scan.z)
    return np.array(
        [
            np.median(elev[scan.ring == r]) if np.any(scan.ring == r) else np.nan
            for r in range(rings)
        ]
    )


def _incidence_deg(scan: LidarScan, ring: np.ndarray, columns: np.ndarray) -> np.ndarray:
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
def _incidence_kernel(x, y, z, ring, column, rings, columns):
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
