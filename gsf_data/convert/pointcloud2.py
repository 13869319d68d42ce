"""Decoding sensor_msgs/PointCloud2 payloads of any field layout into point arrays.

A message describes its own layout (fields with name, offset, datatype and count; point_step;
row_step; is_bigendian), so the decoder builds one numpy structured dtype from those fields and
views the whole payload through it: no per-point Python. Padding between fields (PCL's 16-byte
alignment), padding at the end of each row, big-endian payloads and unknown extra fields all
fall out of the dtype's explicit offsets and itemsize.

Points whose x, y, z or intensity is NaN or inf are dropped and counted while the coordinates
are gathered: one pass over the payload in numba when those fields are native float32 (the
layouts drivers and gsf's export write), numpy otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from gsf_data.convert.errors import ConversionError
from gsf_data.store import arrow as arrays

# sensor_msgs/PointField datatype constants -> numpy type codes (without byte order)
POINT_FIELD_TYPES: dict[int, str] = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}
INTENSITY_NAMES = ("intensity", "reflectivity", "reflectance", "i")
RING_NAMES = ("ring", "channel", "laser_id", "beam")
TIME_NAMES = ("time", "t", "timestamp", "time_stamp", "time_offset")
AZIMUTH_NAMES = ("azimuth_idx",)


@dataclass(frozen=True)
class PointFieldSpec:
    """One sensor_msgs/PointField: byte offset within a point, datatype code (1..8), count."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass(frozen=True)
class CloudLayout:
    """The layout half of a PointCloud2: fields, point_step and row_step bytes, byte order."""

    fields: tuple[PointFieldSpec, ...]
    height: int
    width: int
    point_step: int
    row_step: int
    is_bigendian: bool

    @staticmethod
    def of(message: object) -> CloudLayout:
        """The layout of a decoded PointCloud2 message (ROS 1 or ROS 2, any reader)."""
        fields = tuple(
            PointFieldSpec(str(f.name), int(f.offset), int(f.datatype), int(f.count))
            for f in message.fields  # type: ignore[attr-defined]
        )
        return CloudLayout(
            fields=fields,
            height=int(message.height),  # type: ignore[attr-defined]
            width=int(message.width),  # type: ignore[attr-defined]
            point_step=int(message.point_step),  # type: ignore[attr-defined]
            row_step=int(message.row_step),  # type: ignore[attr-defined]
            is_bigendian=bool(message.is_bigendian),  # type: ignore[attr-defined]
        )

    def dtype(self, where: str) -> np.dtype:
        """The structured dtype of one point (itemsize = point_step)."""
        order = ">" if self.is_bigendian else "<"
        names, formats, offsets = [], [], []
        for f in self.fields:
            code = POINT_FIELD_TYPES.get(f.datatype)
            if code is None:
                raise ConversionError(
                    f"{where}: field {f.name!r} has datatype {f.datatype}; expected a "
                    "sensor_msgs/PointField type 1..8"
                )
            size = np.dtype(code).itemsize * max(f.count, 1)
            if f.offset < 0 or f.offset + size > self.point_step:
                raise ConversionError(
                    f"{where}: field {f.name!r} spans bytes {f.offset}..{f.offset + size} but "
                    f"point_step is {self.point_step}; expected every field inside a point"
                )
            if f.name in names or f.count == 0 or not f.name:
                continue  # a repeated, empty or unnamed field carries nothing we could use
            names.append(f.name)
            formats.append(order + code if f.count == 1 else (order + code, (f.count,)))
            offsets.append(f.offset)
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.point_step}
        )


@dataclass(frozen=True, eq=False)
class DecodedCloud:
    """The finite points of one PointCloud2, in the message's frame (its header.frame_id).

    xyz: (N, 3) float32 metres (a transposed view: `xyz.T[i]` is axis i, contiguous);
    intensity: (N,) float32 or None when the cloud has no intensity-like field;
    ring: (N,) int16 beam index as the driver numbered it, or None;
    time: (N,) float64 per-point time in the driver's unit (seconds or ns offsets), or None;
    azimuth_idx: (N,) int32 azimuth column (gsf's own exports), or None;
    fields: every field name of the message;
    dropped: points left out because x, y, z or intensity was NaN or inf;
    intensity_units: how the intensity field is scaled, read off its type
    (`intensity_units_of`): "uint8", "uint16", "reflectance" or "unknown".
    """

    xyz: np.ndarray
    intensity: np.ndarray | None
    ring: np.ndarray | None
    time: np.ndarray | None
    azimuth_idx: np.ndarray | None
    fields: tuple[str, ...]
    dropped: int = 0
    intensity_units: str = "unknown"

    def __len__(self) -> int:
        return len(self.xyz)


def decode_points(layout: CloudLayout, data: bytes | np.ndarray, where: str) -> np.ndarray:
    """(height * width,) structured array of the points in `data`, row-major.

    data: the message's `data` bytes (or a uint8 array); row padding beyond width * point_step
    is skipped. Raises ConversionError naming `where` when data is shorter than the layout says.
    """
    dtype = layout.dtype(where)
    buffer = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data
    buffer = buffer.reshape(-1) if buffer.dtype == np.uint8 else buffer.view(np.uint8).reshape(-1)
    count = layout.height * layout.width
    if count == 0:
        return np.zeros(0, dtype=dtype)
    if layout.point_step == 0:
        raise ConversionError(
            f"{where}: point_step is 0 for {layout.height} x {layout.width} points; expected "
            "the size of a point in bytes"
        )
    row_bytes = layout.width * layout.point_step
    row_step = layout.row_step if layout.height > 1 else max(layout.row_step, row_bytes)
    if row_step < row_bytes:
        raise ConversionError(
            f"{where}: row_step {layout.row_step} is less than width {layout.width} x "
            f"point_step {layout.point_step}; expected row_step >= {row_bytes}"
        )
    needed = row_step * (layout.height - 1) + row_bytes
    if len(buffer) < needed:
        raise ConversionError(
            f"{where}: data has {len(buffer)} bytes; expected at least {needed} for "
            f"{layout.height} x {layout.width} points of {layout.point_step} bytes"
        )
    if row_step == row_bytes:
        return buffer[: count * layout.point_step].view(dtype)
    rows = np.lib.stride_tricks.as_strided(
        buffer, shape=(layout.height, row_bytes), strides=(row_step, 1), writeable=False
    )
    return np.ascontiguousarray(rows).view(dtype).reshape(-1)


def first_field(names: Sequence[str], available: Sequence[str]) -> str | None:
    """The first of `names` (lower case) among the `available` field names, any case, as
    spelled there; None for none (PointCloud2 and PCD fields are found alike)."""
    lower = {a.lower(): a for a in available}
    return next((lower[n] for n in names if n in lower), None)


def decode_cloud(message: object, where: str) -> DecodedCloud:
    """The points of a decoded PointCloud2 message (ROS 1 or ROS 2 spelling, any reader).

    where: the file and topic, for error messages. Requires fields x, y, z; intensity, ring and
    per-point time are taken when a field of a known name exists (e.g. "intensity" or
    "reflectivity"; "ring"; "time" or "t").
    """
    layout = CloudLayout.of(message)
    points = decode_points(layout, message.data, where)  # type: ignore[attr-defined]
    names = points.dtype.names or ()
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise ConversionError(f"{where}: PointCloud2 has fields {list(names)}; expected x, y and z")
    intensity_name = first_field(INTENSITY_NAMES, names)
    ring_name = first_field(RING_NAMES, names)
    time_name = first_field(TIME_NAMES, names)
    azimuth_name = first_field(AZIMUTH_NAMES, names)
    for name in (*"xyz", intensity_name, ring_name, time_name, azimuth_name):
        # one value a point: a field of count 3 named "x" is not a coordinate gsf can read
        if name is not None and points.dtype[name].shape != ():
            raise ConversionError(
                f"{where}: PointCloud2 field {name!r} has count {points.dtype[name].shape[0]}; "
                "expected 1"
            )
    # (4, N) underneath (x, y, z, intensity), so each is one contiguous array for the scan and
    # the tables, in Arrow's pool (filled once per sweep: no fresh pages to fault in each time)
    n = len(points)
    columns = arrays.empty((4, n), np.float32)
    sources = _float32_fields(points, [*"xyz", *([intensity_name] if intensity_name else [])])
    if not intensity_name:
        sources.append(sources[0])  # not read: with_intensity is False
    ring = _native_int(points, ring_name)
    azimuth = _native_int(points, azimuth_name)
    # the gathered integer fields' ranges come out of the gather; the others are checked here
    if ring is None:
        _check_indices(points, ring_name, np.int16, where)
    if azimuth is None:
        _check_indices(points, azimuth_name, np.int32, where)
    ring_out = arrays.empty(n if ring is not None else 1, np.int16)
    azimuth_out = arrays.empty(n if azimuth is not None else 1, np.int32)
    x, y, z, intensity = sources
    kept, ring_lo, ring_hi, azimuth_lo, azimuth_hi = _gather_valid(
        x,
        y,
        z,
        intensity,
        _NO_RING if ring is None else ring,
        _NO_AZIMUTH if azimuth is None else azimuth,
        intensity_name is not None,
        ring is not None,
        azimuth is not None,
        columns,
        ring_out,
        azimuth_out,
    )
    if ring is not None and not _holds(np.int16, ring_lo, ring_hi):
        _check_indices(points, ring_name, np.int16, where)
    if azimuth is not None and not _holds(np.int32, azimuth_lo, azimuth_hi):
        _check_indices(points, azimuth_name, np.int32, where)
    # the fields not gathered (time; ring or azimuth of other types) are selected by this mask
    keep = None if kept == n else _valid(sources, intensity_name is not None)
    gathered: dict[str | None, np.ndarray] = {}
    if ring is not None:
        gathered[ring_name] = ring_out[:kept]
    if azimuth is not None:
        gathered[azimuth_name] = azimuth_out[:kept]
    count = kept

    def other(name: str | None, dtype: type) -> np.ndarray | None:
        if name is None:
            return None
        if name in gathered:
            return gathered[name]
        values = points[name] if keep is None else points[name][keep]
        return values.astype(dtype)

    return DecodedCloud(
        xyz=columns[:3, :count].T,
        intensity=None if intensity_name is None else columns[3, :count],
        ring=other(ring_name, np.int16),
        time=other(time_name, np.float64),
        azimuth_idx=other(azimuth_name, np.int32),
        fields=tuple(names),
        dropped=n - count,
        intensity_units=intensity_units_of(points.dtype, intensity_name),
    )


def intensity_units_of(dtype: np.dtype, name: str | None) -> str:
    """A PointCloud2 intensity's units by its field type: an 8-bit field is 0-255 ("uint8"),
    a 16-bit one "uint16"; a float named "reflectance" is reflectance; any other float is
    "unknown" (drivers disagree: Velodyne's ROS driver sends 0-255 as float, others [0, 1])."""
    if name is None:
        return "unknown"
    kind = dtype[name]
    if kind == np.uint8:
        return "uint8"
    if kind == np.uint16:
        return "uint16"
    return "reflectance" if name == "reflectance" else "unknown"


# stand-ins for an absent ring or azimuth field, so the gather compiles for few argument types
_NO_RING = np.zeros(1, np.int16)
_NO_AZIMUTH = np.zeros(1, np.int32)


def _float32_fields(points: np.ndarray, names: Sequence[str]) -> list[np.ndarray]:
    """The fields as native float32 arrays: their strided views when all are (the common
    layouts), else cast copies of all (float64, big-endian or integer fields), so the gather
    is compiled for two kinds of arguments only. A float64 beyond float32's range becomes inf
    here and is dropped, as it could not be stored."""
    fields = [points[name] for name in names]
    if all(f.dtype == np.float32 and f.dtype.isnative for f in fields):
        return fields
    with np.errstate(over="ignore"):  # beyond float32: inf, dropped and counted
        return [f.astype(np.float32) for f in fields]


def _check_indices(points: np.ndarray, name: str | None, dtype: type, where: str) -> None:
    """Raise ConversionError unless every value of the field `name` (a ring or azimuth
    index) is a whole number that `dtype` (int16, int32) holds, so the cast to it is exact:
    a ring of 40000, a NaN or 2.5 would become another beam's number."""
    if name is None or len(points) == 0:
        return
    values = points[name]
    info = np.iinfo(dtype)
    if values.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(values) | (values != np.round(values))
        bad |= (values < info.min) | (values > info.max)
    elif values.dtype.kind in "iu":
        low, high = int(values.min()), int(values.max())
        if info.min <= low and high <= info.max:
            return
        bad = (values < info.min) | (values > info.max)
    else:
        return
    if bad.any():
        first = values[np.flatnonzero(bad)[0]]
        raise ConversionError(
            f"{where}: PointCloud2 field {name!r} holds {first!r} ({int(bad.sum())} such "
            f"points); expected whole numbers within {np.dtype(dtype).name} "
            f"({info.min}..{info.max})"
        )


def _holds(dtype: type, low: int, high: int) -> bool:
    """Whether `dtype` holds every integer in [low, high] (True for an empty range)."""
    info = np.iinfo(dtype)
    return low > high or (info.min <= low and high <= info.max)


def _native_int(points: np.ndarray, name: str | None) -> np.ndarray | None:
    """The field's (N,) strided view if it is a single native-order integer, else None."""
    if name is None:
        return None
    values = points[name]
    if values.ndim != 1 or values.dtype.kind not in "iu" or not values.dtype.isnative:
        return None
    return values


def _valid(columns: Sequence[np.ndarray], with_intensity: bool) -> np.ndarray:
    """(N,) bool: x, y, z (and intensity) all finite, and x, y, z not all 0 (no return): the
    points `_gather_valid` keeps."""
    used = columns if with_intensity else columns[:3]
    finite: np.ndarray = np.logical_and.reduce([np.isfinite(v) for v in used])
    finite &= (columns[0] != 0) | (columns[1] != 0) | (columns[2] != 0)
    return finite


@numba.njit(cache=True, nogil=True)
def _gather_valid(
    x: npt.NDArray[np.float32],
    y: npt.NDArray[np.float32],
    z: npt.NDArray[np.float32],
    intensity: npt.NDArray[np.float32],
    ring: npt.NDArray[np.integer[Any]],
    azimuth: npt.NDArray[np.integer[Any]],
    with_intensity: bool,
    with_ring: bool,
    with_azimuth: bool,
    out: npt.NDArray[np.float32],
    ring_out: npt.NDArray[np.int16],
    azimuth_out: npt.NDArray[np.int32],
) -> tuple[int, int, int, int, int]:  # pragma: no cover (numba)
    """Copy the points whose x, y, z (and intensity) are finite and that are not the
    no-return marker (x = y = z = 0, `lidar_scan.no_return`), in order, from the payload's
    strided fields into out[0:4, :kept] (float32) and ring_out / azimuth_out[:kept] (cast to
    int16 / int32 as numpy's astype casts); returns kept and the lowest and highest ring and
    azimuth of all points (empty ranges, low > high, for absent fields), so the casts' range
    is checked without another pass over the strided fields."""
    kept = 0
    ring_lo, ring_hi = np.int64(np.iinfo(np.int64).max), np.int64(np.iinfo(np.int64).min)
    azimuth_lo, azimuth_hi = ring_lo, ring_hi
    for i in range(x.shape[0]):
        if with_ring:
            r = np.int64(ring[i])
            ring_lo, ring_hi = min(ring_lo, r), max(ring_hi, r)
        if with_azimuth:
            q = np.int64(azimuth[i])
            azimuth_lo, azimuth_hi = min(azimuth_lo, q), max(azimuth_hi, q)
        a, b, c = x[i], y[i], z[i]
        d = intensity[i] if with_intensity else np.float32(0.0)
        finite = np.isfinite(a) and np.isfinite(b) and np.isfinite(c) and np.isfinite(d)
        if finite and not (a == 0 and b == 0 and c == 0):
            out[0, kept] = a
            out[1, kept] = b
            out[2, kept] = c
            out[3, kept] = d
            if with_ring:
                ring_out[kept] = np.int16(ring[i])
            if with_azimuth:
                azimuth_out[kept] = np.int32(azimuth[i])
            kept += 1
    return kept, ring_lo, ring_hi, azimuth_lo, azimuth_hi


def encode_points(
    columns: dict[str, np.ndarray], *, big_endian: bool = False, point_step: int | None = None
) -> tuple[list[PointFieldSpec], int, bytes]:
    """Pack (N,) columns into PointCloud2 bytes: (fields, point_step, data).

    columns: name -> (N,) array of a PointField-representable dtype, packed in order without
    padding unless point_step (bytes, >= the packed size) asks for trailing padding.
    """
    codes = {v: k for k, v in POINT_FIELD_TYPES.items()}
    order = ">" if big_endian else "<"
    fields, names, formats, offsets, offset = [], [], [], [], 0
    for name, values in columns.items():
        code = np.dtype(values.dtype).newbyteorder("=").str[1:]
        if code not in codes:
            raise ValueError(f"encode_points: column {name!r} has dtype {values.dtype}")
        fields.append(PointFieldSpec(name, offset, codes[code], 1))
        names.append(name)
        formats.append(order + code)
        offsets.append(offset)
        offset += np.dtype(code).itemsize
    step = offset if point_step is None else point_step
    if step < offset:
        raise ValueError(f"encode_points: point_step {step} < packed size {offset}")
    n = len(next(iter(columns.values()))) if columns else 0
    packed = np.zeros(
        n,
        dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step}),
    )
    for name, values in columns.items():
        packed[name] = values
    return fields, step, packed.tobytes()
