"""KITTI-style `.bin` LiDAR scans: packed little-endian float32 records, one per point, of
fields the caller names (KITTI: x, y, z, reflectance; nuScenes: x, y, z, intensity, ring).

A `.bin` says nothing of its record, so a wrong field list would read any file whose size
happens to divide: every point's fields shifted into the next point's. `read_bin` refuses
values that do not read as a scan with the record given when they do with another record
length (`_reads_as_a_scan`), naming that length; where no length reads as a scan (a cloud of
x, y, z in no order), the given record is trusted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.store.lidar_scan import no_return

# how many records the layout check reads: enough for stable fractions, a fraction of a scan
_SAMPLE_RECORDS = 16384
# fewer points than this (no-return marks and NaN aside) tell nothing: the record is trusted
_MIN_RECORDS = 32
_RECORD_FLOATS = range(3, 17)  # the record lengths tried when the given one does not fit
# a scan in firing order: this share of consecutive points lie within _NEAR_M of each other
# (0.2-0.85 on the real KITTI, nuScenes, VLP-16/32 and XT16 scans; under 0.01 when the record
# is wrong, as every field then holds a mix of the record's fields)
_NEAR_M = 0.5
_MIN_NEAR_SHARE = 0.1
# fields that differ: a field of whole numbers (ring, 0-255 intensity) or of values in
# [0, 1] (reflectance) beside coordinates, as a share of points (0.75-1.0 on those scans
# that have one; under 0.1 when the record is wrong)
_MIN_FIELD_CONTRAST = 0.5
_KNOWN_LAYOUTS = {
    4: "KITTI's .bin: x, y, z, reflectance",
    5: "nuScenes' .pcd.bin and Lyft's .bin: x, y, z, intensity, ring",
}


def read_bin(path: Path, names: tuple[str, ...]) -> np.ndarray:
    """(N, len(names)) float32 records of the scan at `path` (a view on the file's bytes).

    Raises CorruptInputError for an empty scan, or one cut inside a record (at the byte
    where the cut record starts); ConversionError when the values read as a scan with
    another record length and not with this one.
    """
    raw = np.fromfile(path, dtype=np.uint8)
    record = 4 * len(names)
    what = f"{record}-byte records of float32 {', '.join(names)}"
    if raw.size == 0:
        raise CorruptInputError(str(path), 0, f"scan is empty; expected {what}")
    values = raw[: raw.size - raw.size % 4].view("<f4")
    whole = raw.size - raw.size % record
    if whole != raw.size or not _reads_as_a_scan(values, len(names)):
        other = _other_record(values, len(names)) if raw.size % 4 == 0 else None
        if other is not None:
            known = f" ({_KNOWN_LAYOUTS[other]})" if other in _KNOWN_LAYOUTS else ""
            raise ConversionError(
                f"{path}: its {raw.size} bytes do not read as {what} but as records of "
                f"{other} float32{known}; give the record's fields as bin_fields in the "
                "sensor file (docs/convert.md)"
            )
    if whole != raw.size:
        raise CorruptInputError(
            str(path),
            whole,
            f"file is truncated ({raw.size} bytes, not a whole number of {what}: the record "
            "starting here is cut off)",
        )
    return raw.view("<f4").reshape(-1, len(names))


def _reads_as_a_scan(values: np.ndarray, floats: int) -> bool:
    """Whether float32 `values` (V,) read as records of `floats` fields look like a LiDAR
    scan: consecutive points near each other, or fields that differ in kind (the share of
    whole numbers, or of values in [0, 1], in one field at least _MIN_FIELD_CONTRAST above
    another's). Points that are NaN or x = y = z = 0 (no-return marks: near each other under
    any record) are left out; too few points left say nothing, and read as a scan."""
    count = min(len(values) // floats, _SAMPLE_RECORDS)
    rows = values[: count * floats].reshape(count, floats).astype(np.float64)
    xyz = rows[:, :3]
    rows = rows[np.isfinite(xyz).all(axis=1) & ~no_return(xyz)]
    if len(rows) < _MIN_RECORDS:
        return True
    steps = np.linalg.norm(np.diff(rows[:, :3], axis=0), axis=1)
    if np.mean(steps < _NEAR_M) >= _MIN_NEAR_SHARE:
        return True
    with np.errstate(invalid="ignore"):
        whole = (rows == np.round(rows)) & (rows != 0) & (np.abs(rows) < 2**16)
        unit = (rows >= 0) & (rows <= 1)
    contrast = max(np.ptp(whole.mean(axis=0)), np.ptp(unit.mean(axis=0)))
    return bool(contrast >= _MIN_FIELD_CONTRAST)


def _other_record(values: np.ndarray, given: int) -> int | None:
    """The shortest record length other than `given` that divides `values` (V,) into
    enough records to tell and reads as a scan, or None."""
    for floats in _RECORD_FLOATS:
        fits = floats != given and len(values) % floats == 0
        if fits and len(values) >= _MIN_RECORDS * floats and _reads_as_a_scan(values, floats):
            return floats
    return None
