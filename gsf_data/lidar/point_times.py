"""Per-point measurement times of a LiDAR sweep, as `time_offset_ns` (ns after the scan's
timestamp), from the time fields drivers write in their own units.

Drivers disagree on the unit and the origin of a point's time: the ROS Velodyne driver writes
float seconds after the sweep's start, Ouster's uint32 ns after it, Hesai and RoboSense float64
seconds since the epoch, Livox uint64 ns since the epoch. The field's magnitude tells them
apart: within 10 (seconds, relative); 1e8 to 1e10 (epoch seconds, 1973-2286); above 1e15 (epoch
ns); anything else ns relative to the sweep. A sweep's offsets must fit int32 (+-2.1 s),
and over a full turn they must span more than a packet (some decoders write each packet's own
clock, ~1 ms, under the same names); otherwise the times are not kept (None) rather than
stored wrong.
"""

from __future__ import annotations

import numpy as np

RELATIVE_SECONDS_MAX = 10.0
EPOCH_SECONDS = (1e8, 1e10)
EPOCH_NS_MIN = 1e15
MIN_SWEEP_SPAN_NS = 10_000_000  # a full turn takes 50-200 ms; a packet ~1 ms
_INT32 = np.iinfo(np.int32)


def sweep_start_ns(times: np.ndarray) -> int | None:
    """The earliest of a sweep's (N,) per-point times as ns since the epoch, where the field
    holds times since the epoch (seconds or ns, as `time_offsets_ns` tells them), else None
    (relative times, none, or not finite)."""
    values = np.asarray(times)
    if len(values) == 0:
        return None
    as_float = values.astype(np.float64)
    if not np.isfinite(as_float).all():
        return None
    top = float(np.abs(as_float).max())
    if EPOCH_SECONDS[0] <= top <= EPOCH_SECONDS[1]:
        return round(float(as_float.min()) * 1e9)
    if top >= EPOCH_NS_MIN and float(as_float.min()) >= EPOCH_NS_MIN:
        return int(values.min()) if values.dtype.kind in "iu" else round(float(as_float.min()))
    return None


def time_offsets_ns(times: np.ndarray, scan_timestamp_ns: int) -> np.ndarray | None:
    """(N,) int32 ns after `scan_timestamp_ns` of each point, or None where the field's values
    fit no known convention or do not fit int32.

    times: (N,) the driver's per-point time field, any numeric dtype.
    """
    values = np.asarray(times)
    if len(values) == 0:
        return np.zeros(0, np.int32)
    as_float = values.astype(np.float64)
    if not np.isfinite(as_float).all():
        return None
    top = float(np.abs(as_float).max())
    if top <= RELATIVE_SECONDS_MAX:
        offsets = np.round(as_float * 1e9)
    elif EPOCH_SECONDS[0] <= top <= EPOCH_SECONDS[1]:
        # float64 epoch seconds resolve ~0.2 us: subtract in seconds before scaling
        offsets = np.round((as_float - scan_timestamp_ns / 1e9) * 1e9)
    elif top >= EPOCH_NS_MIN:
        exact = values.astype(np.int64) if values.dtype.kind in "iu" else np.round(as_float)
        offsets = np.asarray(exact - scan_timestamp_ns, dtype=np.float64)
    else:
        offsets = np.round(as_float)
    if offsets.min() < _INT32.min or offsets.max() > _INT32.max:
        return None
    return offsets.astype(np.int32)


def sweep_time_offsets(
    times: np.ndarray | None, scan_timestamp_ns: int, x: np.ndarray, y: np.ndarray
) -> np.ndarray | None:
    """`time_offsets_ns` of a sweep's (N,) time field where it times the sweep: None for no
    field, one of no known unit, or one that spans under MIN_SWEEP_SPAN_NS while the points
    (x, y: (N,) metres, sensor frame) cover more than 90 % of a turn."""
    if times is None:
        return None
    offsets = time_offsets_ns(times, scan_timestamp_ns)
    if offsets is None or len(offsets) < 2:
        return offsets
    degrees = np.floor(np.rad2deg(np.arctan2(y, x))).astype(np.int64)
    coverage = len(np.unique(degrees)) / 360.0
    span = int(offsets.max()) - int(offsets.min())
    if coverage > 0.9 and span < MIN_SWEEP_SPAN_NS:
        return None
    return offsets
